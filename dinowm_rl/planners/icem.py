"""iCEM, the improved cross-entropy method, as a :class:`~dinowm_rl.planners.base.SequencePlanner`.

Pinneri et al. 2020, "Sample-efficient Cross-Entropy Method for Real-time Planning". On top of
CEM (:mod:`dinowm_rl.planners.cem`) it

* samples **coloured noise**: along the time axis the noise has power spectrum ``1/f^beta``
  (``noise_beta``; 0 is white noise as in CEM, the paper uses 2-3), drawn through an FFT and
  scaled to unit variance, so that action sequences are smooth rather than jittery;
* **keeps elites**: a fraction ``keep_elites`` of the ``top_k`` elites joins the next
  iteration's population, and the last iteration's elites, shifted by the executed actions,
  join the first iteration of the next MPC step;
* **decays the population**: iteration ``i`` samples ``max(num_candidates * population_decay**i,
  2 * top_k)`` sequences (the paper's ``gamma = 1.25`` is ``population_decay = 0.8``);
* adds the mean to the last iteration's population and returns the **best sequence evaluated**
  (not the mean), so the plan never scores worse than the mean;
* **warm starts** the mean from the previous plan, shifted (the base class's warm start).

The std starts at 1 (the prior of normalised actions, as in CEM), is refitted from the elites and
clamped below by ``min_std``; every sample is projected into the action spec.

Randomness: each iteration draws one noise tensor ``(N_i, horizon, A)`` (from ``generator``, or
torch's global generator) shared by every batch row (episode). The draws do not depend on the
batch shape, the planner's state or the scores, so planning ``E`` episodes together gives each
episode exactly the plan it would get alone with the same seed (episodes planned together use
common random numbers; their searches are otherwise independent).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from tensordict import NestedKey, TensorDictBase

from dinowm_rl.config import NON_NEGATIVE, POSITIVE, check_that
from dinowm_rl.planners.base import SequencePlanner
from dinowm_rl.planners.registry import CEMConfig, PlannerEntry


def colored_noise(beta: float, shape: tuple[int, ...], *, generator: torch.Generator | None = None,
                  device=None, dtype=torch.float32) -> torch.Tensor:
    """Gaussian noise ``shape`` with power spectrum ``1/f^beta`` along the last axis, unit variance.

    The construction of ``colorednoise.powerlaw_psd_gaussian`` (Timmer & Koenig 1995, used by the
    iCEM paper): random Fourier coefficients scaled by ``f^(-beta/2)`` (the zero frequency gets the
    lowest nonzero one's scale), inverse real FFT, normalised to exactly unit variance (the
    package's normalisation omits the zero frequency, which matters at short horizons). The noise
    is periodic along the axis (an FFT property). ``beta == 0`` (or a last axis of length 1) is
    plain ``torch.randn``.

    Examples:
        >>> _ = torch.manual_seed(0)
        >>> x = colored_noise(2.0, (4000, 8))
        >>> x.shape, round(x.var().item(), 1)
        (torch.Size([4000, 8]), 1.0)
        >>> lag1 = lambda y: (y[:, 1:] * y[:, :-1]).mean().item()
        >>> lag1(x) > 0.5 > abs(lag1(colored_noise(0.0, (4000, 8))))  # smooth in time vs white
        True
    """
    *lead, samples = shape
    if beta == 0 or samples < 2:
        return torch.randn(shape, generator=generator, device=device, dtype=dtype)
    freqs = torch.fft.rfftfreq(samples, dtype=torch.float64)  # (F,), F = samples // 2 + 1
    freqs[0] = 1.0 / samples  # the lowest nonzero frequency: no infinite power at f = 0
    scale = freqs.pow(-beta / 2.0)
    # Exact unit variance: each frequency's E|coefficient|^2 (2 s^2), counted twice in the full
    # spectrum except the real ones (f = 0 and, for an even length, Nyquist).
    multiplicity = torch.full_like(scale, 4.0)
    multiplicity[0] = 2.0
    if samples % 2 == 0:
        multiplicity[-1] = 2.0
    sigma = (multiplicity * scale.pow(2)).sum().sqrt() / samples
    coeffs = torch.randn((*lead, 2, freqs.numel()), generator=generator, device=device, dtype=dtype)
    real, imag = coeffs.unbind(-2)
    real, imag = real * scale.to(device=device, dtype=dtype), imag * scale.to(device=device, dtype=dtype)
    imag[..., 0] = 0.0  # f = 0 is real
    real[..., 0] *= math.sqrt(2.0)
    if samples % 2 == 0:  # so is the Nyquist frequency
        imag[..., -1] = 0.0
        real[..., -1] *= math.sqrt(2.0)
    return torch.fft.irfft(torch.complex(real, imag), n=samples, dim=-1) / sigma.to(dtype=dtype)


def population_sizes(num_candidates: int, top_k: int, optim_steps: int, decay: float) -> list[int]:
    """Sequences sampled at each iteration: ``max(round(num_candidates * decay**i), 2 * top_k)``,
    never more than ``num_candidates``.

    Examples:
        >>> population_sizes(300, 30, 6, 0.8)
        [300, 240, 192, 154, 123, 98]
        >>> population_sizes(300, 30, 3, 0.1)
        [300, 60, 60]
    """
    floor = min(2 * top_k, num_candidates)
    return [max(int(round(num_candidates * decay**i)), floor) for i in range(optim_steps)]


class ICEMPlanner(SequencePlanner):
    """iCEM over action sequences (see the module docstring); the plan is the best sequence found.

    Args:
        env: the model env to plan in (any env whose summed reward encodes the goal).
        planning_horizon: actions per plan.
        optim_steps: iterations per plan.
        num_candidates: sequences sampled at the first iteration.
        top_k: elites refitting mean and std (at least 2).
        noise_beta: exponent of the coloured noise (0 white, 2-3 in the paper).
        keep_elites: fraction of the ``top_k`` elites carried to the next iteration and, shifted,
            to the next plan (0 disables both).
        population_decay: factor of the population from one iteration to the next, in ``(0, 1]``.
        min_std: lower bound of the std (no collapse to zero variance).
        warm_start: start the mean from the previous plan, shifted, and carry its elites.
        generator: source of the noise (default: torch's global generator).

    Examples:
        >>> import torch
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> planner = ICEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=16, top_k=4)
        >>> planner(env.reset().expand(2))["action"].shape, planner.last_plan.shape
        (torch.Size([2, 10]), torch.Size([2, 3, 10]))
        >>> planner.plan_actions(env.reset().expand(2), 2).shape  # warm started from the plan above
        torch.Size([2, 2, 10])
    """

    def __init__(
        self,
        env,
        planning_horizon: int,
        optim_steps: int,
        num_candidates: int,
        top_k: int,
        noise_beta: float = 2.0,
        keep_elites: float = 0.3,
        population_decay: float = 0.8,
        min_std: float = 0.01,
        warm_start: bool = True,
        generator: torch.Generator | None = None,
        reward_key: NestedKey = ("next", "reward"),
        action_key: NestedKey = "action",
    ):
        super().__init__(env, planning_horizon, warm_start=warm_start, reward_key=reward_key, action_key=action_key)
        if not 2 <= top_k <= num_candidates:
            raise ValueError(f"top_k must be in [2, num_candidates={num_candidates}], got {top_k}")
        self.optim_steps, self.num_candidates, self.top_k = optim_steps, num_candidates, top_k
        self.noise_beta, self.keep_elites, self.population_decay = noise_beta, keep_elites, population_decay
        self.min_std, self.generator = min_std, generator
        self.num_kept = int(keep_elites * top_k)  # elites carried over
        self.elites: torch.Tensor | None = None  # (*B, num_kept, T, A): the last plan's kept elites

    def reset(self) -> None:
        super().reset()
        self.elites = None

    def _noise(self, n: int, like: torch.Tensor) -> torch.Tensor:
        """``(n, T, A)`` coloured noise along T, the same for every batch row."""
        horizon, action_shape = self.planning_horizon, self.action_spec.shape
        noise = colored_noise(self.noise_beta, (n, *action_shape, horizon), generator=self.generator,
                              device=like.device, dtype=like.dtype)
        return noise.movedim(-1, 1)  # (n, T, *action_shape)

    def _previous_elites(self, state: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The last plan's elites shifted by the executed actions ``(*B, M, kept, A)``, and which rows use them."""
        batch = state.batch_size
        elites = self.elites
        if not self.warm_start or elites is None or self.last_plan is None or elites.shape[: len(batch)] != batch:
            return None
        kept = min(self.planning_horizon, elites.shape[-2] - self.executed)  # the horizon may have shrunk
        if kept <= 0:
            return None
        use = torch.ones(batch, dtype=torch.bool, device=elites.device)
        is_init = state.get("is_init", None)
        if is_init is not None:  # rows that start a new episode start cold
            use = ~is_init.reshape(batch).to(elites.device)
        return elites[..., self.executed : self.executed + kept, :], use

    def plan(self, state: TensorDictBase) -> torch.Tensor:
        batch = state.batch_size
        k_dim = len(batch)  # candidates axis of (*B, N, T, A)
        mean = self.initial_plan(state).unsqueeze(k_dim)  # (*B, 1, T, A)
        std = torch.ones_like(mean)
        previous = self._previous_elites(state)
        sizes = population_sizes(self.num_candidates, self.top_k, self.optim_steps, self.population_decay)
        best_score = torch.full((*batch, 1), -math.inf, device=mean.device, dtype=mean.dtype)
        best = mean.clone()
        elites = None
        for i, n in enumerate(sizes):
            actions = mean + std * self._noise(n, mean)  # (*B, n, T, A)
            if i == 0 and previous is not None:  # the previous plan's elites, shifted; fresh tails
                shifted, use = previous
                m, kept = shifted.shape[k_dim], shifted.shape[k_dim + 1]
                head = actions[..., :m, :kept, :]
                actions[..., :m, :kept, :] = torch.where(use.reshape(*batch, 1, 1, 1), shifted, head)
            elif i > 0 and self.num_kept:  # this plan's best elites so far
                actions[..., : self.num_kept, :, :] = elites[..., : self.num_kept, :, :]
            if i == len(sizes) - 1:  # the mean itself is a candidate
                actions[..., -1:, :, :] = mean
            actions = self.action_spec.project(actions)
            scores = torch.nan_to_num(self.score(state, actions), nan=-math.inf)  # (*B, n)
            top = scores.topk(self.top_k, dim=k_dim)  # sorted: the best first
            idx = top.indices[..., None, None].expand(*batch, self.top_k, *actions.shape[k_dim + 1 :])
            elites = actions.gather(k_dim, idx)  # (*B, K, T, A)
            better = top.values[..., :1] > best_score  # (*B, 1)
            best = torch.where(better[..., None, None], elites[..., :1, :, :], best)
            best_score = torch.where(better, top.values[..., :1], best_score)
            mean = elites.mean(dim=k_dim, keepdim=True)
            std = elites.std(dim=k_dim, keepdim=True).clamp_min(self.min_std)
        self.elites = elites[..., : self.num_kept, :, :] if self.num_kept else None
        return best.squeeze(k_dim)


@dataclass(frozen=True)
class ICEMConfig(CEMConfig):
    """Options of :class:`ICEMPlanner` (``planner=icem``): CEM's, plus iCEM's; checked on construction.

    Examples:
        >>> ICEMConfig(noise_beta=0.0).noise_beta
        0.0
        >>> ICEMConfig(keep_elites=1.5)
        Traceback (most recent call last):
        ...
        dinowm_rl.errors.ConfigError: config key 'planner.keep_elites' must be in [0, 1], got 1.5.
    """

    noise_beta: float = field(default=2.0, metadata=NON_NEGATIVE)  # coloured noise exponent: 0 white, paper 2-3
    keep_elites: float = field(default=0.3, metadata=check_that(lambda v: 0 <= v <= 1, "in [0, 1]"))  # elites kept
    population_decay: float = field(default=0.8, metadata=check_that(lambda v: 0 < v <= 1, "in (0, 1]"))
    min_std: float = field(default=0.01, metadata=POSITIVE)  # lower bound of the sampling std
    warm_start: bool = True  # start from the previous plan (and its elites), shifted by the executed actions


def build(env, c: ICEMConfig) -> ICEMPlanner:
    """``planner=icem`` for ``env``."""
    return ICEMPlanner(env, c.horizon, c.optim_steps, c.num_candidates, c.top_k, noise_beta=c.noise_beta,
                       keep_elites=c.keep_elites, population_decay=c.population_decay, min_std=c.min_std,
                       warm_start=c.warm_start)


ENTRY = PlannerEntry(ICEMConfig, build, returns_plan=True)
