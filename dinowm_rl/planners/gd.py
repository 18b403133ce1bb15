"""Gradient descent on the action sequence through the differentiable model env (``planner=gd``).

The model env's rollout is differentiable in the actions (``DinoWMEnv``'s predictor is a plain
torch module), so the summed reward of a sequence, :meth:`SequencePlanner.score`, can be
maximised by gradient ascent on the actions themselves: ``restarts`` random sequences (plus
the warm-start plan) are optimised together in one batch ``(*B, R, T, A)`` with Adam or SGD,
projected into the action box after every step, and the best one is returned.

Only the actions receive gradients (``torch.autograd.grad`` w.r.t. them): the model's
parameters never accumulate ``.grad``, and planning works under an outer ``torch.no_grad()``
(the closed loop's), which :meth:`GDPlanner.plan` overrides with ``torch.enable_grad()``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import NestedKey, TensorDictBase

from dinowm_rl.config import NON_NEGATIVE, POSITIVE, Checked, one_of
from dinowm_rl.planners.base import SequencePlanner
from dinowm_rl.planners.registry import PlannerEntry

OPTIMIZERS = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD}


class GDPlanner(SequencePlanner):
    """Gradient-based planning with random restarts; the plan is the best restart ``(*B, T, A)``.

    Each restart starts from ``N(0, 1)`` in normalised action units (CEM's prior), projected into
    the action box; with ``warm_start`` the previous plan, shifted (:meth:`initial_plan`), is
    one more restart. Every step rolls all restarts out once (forward + backward through the
    model), steps the optimiser on ``-score``, adds ``N(0, noise_std^2)`` to the actions if
    ``noise_std > 0`` and projects them into the box. The returned restart is, per batch row,
    the best-scoring sequence evaluated (the last iterate is scored once more, so
    ``optim_steps + 1`` rollouts of ``R`` sequences in all, ``optim_steps`` with gradients).
    With ``prune_every = k > 0``, every ``k`` steps only the better half of the restarts (by the
    best score each has reached; ``ceil(R / 2)``) go on, with their optimiser state, down to one:
    ``R`` restarts explore the start, and the later steps cost a fraction of theirs.

    Args:
        env: the model env to plan in (differentiable in the action, e.g. :class:`~dinowm_rl.DinoWMEnv`).
        planning_horizon: actions per plan.
        restarts: random initial sequences optimised together.
        optim_steps: gradient steps.
        lr: optimiser learning rate, in normalised action units.
        optimizer: ``"adam"`` or ``"sgd"``.
        noise_std: std of Gaussian noise added to the actions after each step (0: none).
        warm_start: add the previous plan, shifted, as one more restart.
        prune_every: halve the restarts every this many steps, keeping the best (0: never).

    Examples:
        >>> import torch
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> planner = GDPlanner(env, planning_horizon=3, restarts=4, optim_steps=2)
        >>> with torch.no_grad():  # as in the closed loop: planning turns gradients on itself
        ...     action = planner(env.reset().expand(2))["action"]
        >>> action.shape, planner.last_plan.shape, bool(planner.last_plan.abs().max() <= 1)
        (torch.Size([2, 10]), torch.Size([2, 3, 10]), True)
        >>> any(p.grad is not None for p in env.parameters())
        False
    """

    def __init__(
        self,
        env,
        planning_horizon: int,
        restarts: int = 8,
        optim_steps: int = 30,
        lr: float = 0.1,
        optimizer: str = "adam",
        noise_std: float = 0.0,
        warm_start: bool = False,
        prune_every: int = 0,
        reward_key: NestedKey = ("next", "reward"),
        action_key: NestedKey = "action",
    ):
        super().__init__(env, planning_horizon, warm_start=warm_start, reward_key=reward_key, action_key=action_key)
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {optimizer!r}")
        if prune_every < 0:
            raise ValueError(f"prune_every must be >= 0 (0: never prune), got {prune_every}")
        self.restarts, self.optim_steps, self.lr = restarts, optim_steps, lr
        self.optimizer, self.noise_std, self.prune_every = optimizer, noise_std, prune_every

    def _starts(self, state: TensorDictBase) -> torch.Tensor:
        """Initial sequences ``(*B, R (+1), T, A)``: random restarts, then the warm-start plan."""
        k_dim = len(state.batch_size)
        initial = self.initial_plan(state).unsqueeze(k_dim)  # (*B, 1, T, A)
        shape = (*initial.shape[:k_dim], self.restarts, *initial.shape[k_dim + 1:])
        starts = torch.randn(shape, device=initial.device, dtype=initial.dtype)
        if self.warm_start:
            starts = torch.cat([starts, initial], dim=k_dim)
        return self.action_spec.project(starts)

    def plan(self, state: TensorDictBase) -> torch.Tensor:
        k_dim = len(state.batch_size)
        low, high = self.action_spec.space.low, self.action_spec.space.high
        with torch.no_grad():
            actions = self._starts(state)
        low, high = low.to(actions), high.to(actions)
        actions.requires_grad_(True)
        optimiser = OPTIMIZERS[self.optimizer]([actions], lr=self.lr)
        best = actions.detach().clone()
        best_score = torch.full(actions.shape[: k_dim + 1], -torch.inf, device=actions.device, dtype=actions.dtype)

        def keep_best(score: torch.Tensor) -> None:
            score = torch.nan_to_num(score.detach(), nan=-torch.inf)
            better = score > best_score  # (*B, R)
            best_score.copy_(torch.where(better, score, best_score))
            best.copy_(torch.where(better[..., None, None], actions.detach(), best))

        for step in range(1, self.optim_steps + 1):
            with torch.enable_grad():
                score = self.score(state, actions)  # (*B, R)
                # rows are independent: the gradient of the sum is each sequence's own gradient
                (grad,) = torch.autograd.grad(score.sum(), actions)
            keep_best(score)
            actions.grad = torch.nan_to_num(-grad)  # minimise -score
            optimiser.step()
            with torch.no_grad():
                if self.noise_std > 0:
                    actions.add_(torch.randn_like(actions), alpha=self.noise_std)
                actions.copy_(torch.maximum(torch.minimum(actions, high), low))
            if self.prune_every and step % self.prune_every == 0 and step < self.optim_steps \
                    and actions.shape[k_dim] > 1:
                actions, optimiser, best, best_score = _halve(actions, optimiser, best, best_score, k_dim)
        with torch.no_grad():
            keep_best(self.score(state, actions))
        choice = best_score.argmax(dim=k_dim)  # (*B,)
        index = choice[..., None, None, None].expand(*choice.shape, 1, *best.shape[k_dim + 1:])
        return best.gather(k_dim, index).squeeze(k_dim)


def _halve(actions: torch.Tensor, optimiser: torch.optim.Optimizer, best: torch.Tensor, best_score: torch.Tensor,
           k_dim: int):
    """The better ``ceil(R / 2)`` restarts (by ``best_score``) of ``actions`` ``(*B, R, T, A)``, as a new
    leaf with a new optimiser carrying their state, and their ``best`` and ``best_score``."""
    keep = best_score.topk((actions.shape[k_dim] + 1) // 2, dim=k_dim).indices  # (*B, R')
    index = keep[..., None, None].expand(*keep.shape, *actions.shape[k_dim + 1:])
    kept = actions.detach().gather(k_dim, index).requires_grad_(True)
    new = type(optimiser)([kept], **optimiser.defaults)
    new.state[kept] = {key: value.gather(k_dim, index) if torch.is_tensor(value) and value.shape == actions.shape
                       else value for key, value in optimiser.state[actions].items()}
    return kept, new, best.gather(k_dim, index), best_score.gather(k_dim, keep)


@dataclass(frozen=True)
class GDConfig(Checked):
    """Options of :class:`GDPlanner` (``planner=gd``); checked on construction.

    Examples:
        >>> GDConfig(lr=0.05).lr
        0.05
        >>> GDConfig(optimizer="lbfgs")
        Traceback (most recent call last):
        ...
        dinowm_rl.errors.ConfigError: config key 'planner.optimizer' must be one of adam, sgd, got 'lbfgs'.
    """

    _prefix = "planner"
    horizon: int = field(default=5, metadata=POSITIVE)  # action tokens per plan
    restarts: int = field(default=8, metadata=POSITIVE)  # random initial sequences optimised in one batch
    optim_steps: int = field(default=30, metadata=POSITIVE)  # gradient steps (each one rollout + backward)
    lr: float = field(default=0.1, metadata=POSITIVE)  # optimiser learning rate, normalised action units
    optimizer: str = field(default="adam", metadata=one_of(*OPTIMIZERS))  # adam | sgd
    noise_std: float = field(default=0.0, metadata=NON_NEGATIVE)  # Gaussian noise added to the actions per step
    warm_start: bool = False  # add the previous plan, shifted by the executed actions, as one more restart
    prune_every: int = field(default=0, metadata=NON_NEGATIVE)  # halve the restarts every k steps, best kept (0: never)


def build(env, c: GDConfig) -> GDPlanner:
    """The gd planner for ``env`` from its validated config."""
    return GDPlanner(env, c.horizon, restarts=c.restarts, optim_steps=c.optim_steps, lr=c.lr,
                     optimizer=c.optimizer, noise_std=c.noise_std, warm_start=c.warm_start,
                     prune_every=c.prune_every)


ENTRY = PlannerEntry(GDConfig, build, returns_plan=True)
