"""MPPI (model predictive path integral control) as a :class:`~dinowm_rl.planners.base.SequencePlanner`.

Each iteration samples ``num_candidates`` sequences ``mean + std * noise``, projects them into the
action spec, scores them in the model env and moves the mean to their average weighted by
``softmax(returns / temperature)`` (Williams et al. 2017). The weights are computed stably: the
best return is subtracted before exponentiating, non-finite returns get weight zero, and a row
whose returns are all unusable falls back to uniform weights, so returns of any size (1e6 and
more) give finite plans. With ``temperature_scale="reward"`` the temperature is in reward units:
small values approach the argmax, large ones the plain average. With ``"spread"`` it is a fraction
of each row's spread of weighted returns (best minus worst of the samples that get weight), so the
weights do not change when the rewards are shifted or scaled: the worst weighted sample gets
``exp(-1 / temperature)`` of the best one's weight, however small the costs have become (with
every sample weighted, ``top_k=None``, the worst sample sets the spread: use a lower temperature,
or weight the elites as the presets do). Optionally (``update_std``) the std is refitted as the
weighted std, clamped below by ``min_std``; ``top_k`` restricts the weights to the best samples
(1 is the argmax, which needs no std of its own). The defaults (``spread``, 0.3, a refitted std)
were chosen on the tuning states and episodes of docs/evaluation.md section 7o.

Randomness: one noise tensor ``(num_candidates, horizon, A)`` per iteration (from ``generator``,
or torch's global generator), shared by every batch row (episode), so ``E`` episodes planned
together get exactly the plans they would get one by one with the same seed.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import NestedKey, TensorDictBase

from dinowm_rl.config import POSITIVE, Checked, one_of
from dinowm_rl.errors import ConfigError
from dinowm_rl.planners.base import SequencePlanner
from dinowm_rl.planners.registry import PlannerEntry

TEMPERATURE_SCALES = ("reward", "spread")  # the temperature's unit: reward units, or x the weighted returns' spread


def mppi_weights(returns: torch.Tensor, temperature: float, dim: int = -1, top_k: int | None = None,
                 relative: bool = False) -> torch.Tensor:
    """``softmax(returns / temperature)`` along ``dim`` (``/ (temperature * spread)`` if ``relative``), finite for any input.

    NaN returns and ``-inf`` get weight 0, ``+inf`` counts as the largest finite value, only the
    ``top_k`` best returns (if given) get weight; a slice with no usable return is uniform.
    ``relative``: the temperature multiplies each slice's spread (best minus worst of the returns
    that get weight), so shifting or scaling the returns leaves the weights as they are; a slice
    whose weighted returns are all equal is uniform over them.

    Examples:
        >>> mppi_weights(torch.tensor([1e6, 1e6 - 1.0, -1e6]), temperature=1.0)
        tensor([0.7311, 0.2689, 0.0000])
        >>> mppi_weights(torch.tensor([float("nan"), float("inf"), 0.0]), temperature=0.1)
        tensor([0., 1., 0.])
        >>> mppi_weights(torch.tensor([3.0, 2.0, 1.0]), temperature=1e9, top_k=2)
        tensor([0.5000, 0.5000, 0.0000])
        >>> mppi_weights(torch.tensor([3e-6, 2e-6, 1e-6]), temperature=1.0, relative=True)
        tensor([0.5065, 0.3072, 0.1863])
    """
    big = torch.finfo(returns.dtype).max
    usable = ~torch.isnan(returns) & (returns > -torch.inf)
    r = torch.where(usable, returns.clamp(max=big), -torch.inf)
    if top_k is not None and top_k < r.shape[dim]:
        kth = r.topk(top_k, dim=dim).values.narrow(dim, top_k - 1, 1)
        r = torch.where(r >= kth, r, -torch.inf)
    best = r.amax(dim=dim, keepdim=True)
    scale = temperature
    if relative:  # temperature x (best - worst weighted return), finite and > 0
        worst = torch.where(r > -torch.inf, r, torch.inf).amin(dim=dim, keepdim=True)
        spread = torch.nan_to_num(best - worst, nan=1.0, posinf=big, neginf=1.0)
        scale = temperature * spread.clamp_min(torch.finfo(returns.dtype).tiny)
    logits = (r - torch.where(torch.isfinite(best), best, 0.0)) / scale  # <= 0 where usable
    weights = torch.softmax(logits, dim=dim)
    bad = ~torch.isfinite(weights).all(dim=dim, keepdim=True)  # no usable return in the slice
    return torch.where(bad, torch.full_like(weights, 1.0 / r.shape[dim]), weights)


class MPPIPlanner(SequencePlanner):
    """MPPI over action sequences (see the module docstring); the plan is the final mean.

    Args:
        env: the model env to plan in (any env whose summed reward encodes the goal).
        planning_horizon: actions per plan.
        optim_steps: MPPI iterations per plan.
        num_candidates: sequences sampled per iteration.
        temperature: softmax temperature of the returns, > 0 (reward units, or a fraction of the
            weighted returns' spread with ``temperature_scale="spread"``).
        temperature_scale: ``"reward"`` or ``"spread"`` (see the module docstring).
        noise_std: std of the sampling noise (the initial std with ``update_std``).
        update_std: refit the std to the weighted samples after each iteration.
        min_std: lower bound of the refitted std.
        top_k: only the best ``top_k`` samples get weight (``None``: all).
        warm_start: start the mean from the previous plan, shifted (MPPI's usual receding horizon).
        generator: source of the noise (default: torch's global generator).

    Examples:
        >>> import torch
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> planner = MPPIPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=16, temperature=0.1)
        >>> planner(env.reset().expand(2))["action"].shape, planner.last_plan.shape
        (torch.Size([2, 10]), torch.Size([2, 3, 10]))
    """

    def __init__(
        self,
        env,
        planning_horizon: int,
        optim_steps: int,
        num_candidates: int,
        temperature: float = 0.3,
        temperature_scale: str = "spread",
        noise_std: float = 1.0,
        update_std: bool = True,
        min_std: float = 0.01,
        top_k: int | None = None,
        warm_start: bool = True,
        generator: torch.Generator | None = None,
        reward_key: NestedKey = ("next", "reward"),
        action_key: NestedKey = "action",
    ):
        super().__init__(env, planning_horizon, warm_start=warm_start, reward_key=reward_key, action_key=action_key)
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        if temperature_scale not in TEMPERATURE_SCALES:
            raise ValueError(f"temperature_scale must be one of {TEMPERATURE_SCALES}, got {temperature_scale!r}")
        if top_k is not None and not 1 <= top_k <= num_candidates:
            raise ValueError(f"top_k must be None or in [1, num_candidates={num_candidates}], got {top_k}")
        self.optim_steps, self.num_candidates, self.temperature = optim_steps, num_candidates, temperature
        self.temperature_scale = temperature_scale
        self.noise_std, self.update_std, self.min_std, self.top_k = noise_std, update_std, min_std, top_k
        self.generator = generator

    def plan(self, state: TensorDictBase) -> torch.Tensor:
        batch = state.batch_size
        k_dim = len(batch)  # candidates axis of (*B, N, T, A)
        mean = self.initial_plan(state).unsqueeze(k_dim)  # (*B, 1, T, A)
        std = torch.full_like(mean, self.noise_std)
        shape = (self.num_candidates, self.planning_horizon, *self.action_spec.shape)
        for _ in range(self.optim_steps):
            noise = torch.randn(shape, generator=self.generator, device=mean.device, dtype=mean.dtype)
            actions = self.action_spec.project(mean + std * noise)  # (*B, N, T, A)
            weights = mppi_weights(self.score(state, actions), self.temperature, dim=k_dim, top_k=self.top_k,
                                   relative=self.temperature_scale == "spread")
            weights = weights[..., None, None]  # (*B, N, 1, 1)
            mean = (weights * actions).sum(dim=k_dim, keepdim=True)
            if self.update_std:
                var = (weights * (actions - mean).pow(2)).sum(dim=k_dim, keepdim=True)
                std = var.clamp_min(0).sqrt().clamp_min(self.min_std)
        return mean.squeeze(k_dim)


@dataclass(frozen=True)
class MPPIConfig(Checked):
    """Options of :class:`MPPIPlanner` (``planner=mppi``); checked on construction.

    Examples:
        >>> MPPIConfig(temperature=0.5).temperature
        0.5
        >>> MPPIConfig(temperature=0)
        Traceback (most recent call last):
        ...
        dinowm_rl.errors.ConfigError: config key 'planner.temperature' must be > 0, got 0.
    """

    _prefix = "planner"
    horizon: int = field(default=5, metadata=POSITIVE)  # action tokens per plan
    num_candidates: int = field(default=300, metadata=POSITIVE)  # samples per iteration
    optim_steps: int = field(default=30, metadata=POSITIVE)  # MPPI iterations per plan
    temperature: float = field(default=0.3, metadata=POSITIVE)  # softmax temperature (units: temperature_scale)
    temperature_scale: str = field(default="spread", metadata=one_of(*TEMPERATURE_SCALES))  # x the weighted returns' spread, or reward units
    noise_std: float = field(default=1.0, metadata=POSITIVE)  # sampling std (initial std with update_std)
    update_std: bool = True  # refit the std to the weighted samples each iteration
    min_std: float = field(default=0.01, metadata=POSITIVE)  # lower bound of the refitted std
    top_k: int | None = None  # weight only the best top_k samples, in [1, num_candidates]; null: all
    warm_start: bool = True  # start from the previous plan, shifted by the executed actions

    def check(self) -> None:
        if self.top_k is not None and not 1 <= self.top_k <= self.num_candidates:
            raise ConfigError(f"config key 'planner.top_k' must be null or in [1, planner.num_candidates="
                              f"{self.num_candidates}], got {self.top_k}.")


def build(env, c: MPPIConfig) -> MPPIPlanner:
    """``planner=mppi`` for ``env``."""
    return MPPIPlanner(env, c.horizon, c.optim_steps, c.num_candidates, temperature=c.temperature,
                       temperature_scale=c.temperature_scale,
                       noise_std=c.noise_std, update_std=c.update_std, min_std=c.min_std, top_k=c.top_k,
                       warm_start=c.warm_start)


ENTRY = PlannerEntry(MPPIConfig, build, returns_plan=True)
