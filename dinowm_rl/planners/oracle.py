"""ORACLE upper bound: CEM planned in the REAL simulator, from the simulator's true state.

**This planner reads and writes simulator state** (``GoalEnv.set_state`` / ``get_state``) and
scores candidates with the env's own success distances to the goal *state*. It sees neither the
world model nor images, so its success rate is an upper bound on what a planner could do in
the real dynamics with this search budget, never a result of the method; report it as
"oracle (simulator state)".

It plans in raw env actions, so it needs no action normaliser and no model: a candidate is a
``(horizon_tokens, frameskip, a)`` array of raw actions, rolled out by a
:class:`~dinowm_rl.envs.rollouts.RolloutPool` (``set_state`` to the start, then the env's control
steps, nothing rendered; in ``pool`` worker processes when ``pool > 1``) and
scored by :func:`state_cost` on its final state (``cost="final"``) or summed over the state after
every token (``cost="horizon_sum"``, as ``eval.planning_cost`` for the model's planners).
:func:`run_oracle_episode` runs it as MPC (replanning after every executed token) on a real env
and returns the final state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from dinowm_rl.config import NON_NEGATIVE, POSITIVE, Checked, check_that, one_of
from dinowm_rl.envs.base import GoalEnv, to_numpy
from dinowm_rl.envs.rollouts import RolloutPool
from dinowm_rl.errors import ConfigError


def success_scales(env: GoalEnv) -> dict[str, float]:
    """The success thresholds of ``env``'s ``score`` distances (``env.success_thresholds()``);
    distances without one get scale 1.

    Examples:
        >>> from dinowm_rl.envs import make_env
        >>> success_scales(make_env("point", render_size=8, success_threshold=0.1))
        {'pos_dist': 0.1}
    """
    return dict(env.success_thresholds())


def state_cost(env: GoalEnv, goal_state, state, scales: Mapping[str, float] | None = None) -> np.ndarray:
    """``sum_k dist_k / scales[k]`` over the ``*_dist`` entries of ``env.score(goal_state, state)``.

    ``state`` is ``(state_dim,)`` or a batch ``(..., state_dim)``; the cost has the batch shape.
    A distance missing from ``scales`` (or all, when ``scales`` is None) is divided by 1. With
    the success thresholds as scales (:func:`success_scales`), cost < 1 implies success for
    single-distance envs, and each term < 1 is each distance's own success test. NaN distances
    (a broken simulation) cost ``inf``.

    Examples:
        >>> from dinowm_rl.envs import make_env
        >>> env = make_env("pusht", render_size=8)
        >>> goal = np.array([100, 100, 250, 250, 0.0, 0, 0])
        >>> float(state_cost(env, goal, goal + [20, 0, 0, 0, math.pi / 9, 0, 0], success_scales(env)))
        2.0
    """
    scales = dict(scales or {})
    verdict = env.score(goal_state, state)
    cost = 0.0
    for key, value in verdict.items():
        if key.endswith("_dist"):
            cost = cost + np.asarray(value, dtype=np.float64) / float(scales.get(key, 1.0))
    return np.nan_to_num(np.asarray(cost, dtype=np.float64), nan=np.inf)


@dataclass(frozen=True)
class OracleConfig(Checked):
    """Options of the simulator-state CEM oracle; checked on construction.

    Examples:
        >>> OracleConfig(top_k=1)
        Traceback (most recent call last):
        ...
        dinowm_rl.errors.ConfigError: config key 'oracle.top_k' must be in [2, oracle.num_candidates=100], got 1.
    """

    _prefix = "oracle"
    horizon: int = field(default=5, metadata=POSITIVE)  # action tokens per plan (fewer when the budget ends sooner)
    num_candidates: int = field(default=100, metadata=check_that(lambda v: v >= 2, ">= 2"))  # samples per iteration
    top_k: int = 10  # elites refitting mean/std, in [2, num_candidates]
    optim_steps: int = field(default=5, metadata=POSITIVE)  # CEM iterations per plan
    std_init: float = field(default=0.5, metadata=POSITIVE)  # initial std, as a fraction of the env's action_max
    min_std: float = field(default=0.0, metadata=NON_NEGATIVE)  # std floor, as a fraction of action_max
    warm_start: bool = True  # start each MPC plan's mean from the previous plan, shifted by one token
    scales: dict | None = None  # divisors of the env's *_dist distances; None: the env's success thresholds
    pool: int = field(default=1, metadata=POSITIVE)  # processes rolling candidates out (1: this one; see RolloutPool)
    seed: int | None = None  # CEM sampling seed; None draws from OS entropy
    cost: str = field(default="final", metadata=one_of("final", "horizon_sum"))  # final state | every token's state
    horizon_to_budget: bool = True  # plans never look past the budget: horizon = min(horizon, tokens left)

    def check(self) -> None:
        if not 2 <= self.top_k <= self.num_candidates:
            raise ConfigError(f"config key 'oracle.top_k' must be in [2, oracle.num_candidates={self.num_candidates}], "
                              f"got {self.top_k}.")


class SimulatorCEM:
    """ORACLE: CEM over raw action sequences rolled out in copies of the real simulator.

    **Uses simulator state**: an upper bound for comparison, not a result of the method.

    Args:
        make_env: factory of real :class:`~dinowm_rl.envs.base.GoalEnv`\\ s (once here and once in
            each of ``cfg.pool`` worker processes, lazily; picklable when ``cfg.pool > 1``); they
            are only ``set_state`` and stepped, never rendered.
        cfg: :class:`OracleConfig`.
        rollout_pool: a :class:`~dinowm_rl.envs.rollouts.RolloutPool` to use (and leave open) instead
            of making one: worker processes then start once for many episodes.

    Examples:
        >>> from dinowm_rl.envs import make_env
        >>> oracle = SimulatorCEM(lambda: make_env("point", render_size=8), OracleConfig(num_candidates=32, seed=0))
        >>> plan = oracle.plan_raw(np.array([0.0, 0.0]), np.array([0.3, -0.2]), horizon_tokens=2, frameskip=3)
        >>> plan.shape, bool(np.abs(plan).max() <= 0.1)
        ((2, 3, 2), True)
        >>> bool(oracle.last_cost < 1.0)  # reached within the plan: the point moves 0.6 at most
        True
    """

    def __init__(self, make_env: Callable[[], GoalEnv], cfg: OracleConfig | None = None,
                 rollout_pool: RolloutPool | None = None):
        self.make_env = make_env
        self.cfg = cfg if cfg is not None else OracleConfig()
        self.rng = np.random.default_rng(self.cfg.seed)
        self._pool, self._owns_pool = rollout_pool, rollout_pool is None
        self.last_cost = math.inf  # cost of the returned plan's final state
        self.rollouts = 0  # candidate sequences simulated so far

    @property
    def pool(self) -> RolloutPool:
        """The env copies rolling candidates out: the one passed in, else ``cfg.pool`` made lazily."""
        if self._pool is None:
            self._pool = RolloutPool(self.make_env, self.cfg.pool)
        return self._pool

    def scales(self) -> dict[str, float]:
        """The distance divisors: the env's success thresholds, overridden by ``cfg.scales``."""
        return {**success_scales(self.pool.env), **(self.cfg.scales or {})}

    # -- simulation --------------------------------------------------------------------------
    def rollout_states(self, start_state, actions: np.ndarray) -> np.ndarray:
        """States ``(N, T, state_dim)`` after each token of candidates ``(N, T, frameskip, a)``
        (a ``(N, steps, a)`` array counts as one token of ``steps`` actions)."""
        actions = np.asarray(actions, dtype=np.float64)
        tokens = actions if actions.ndim == 4 else actions[:, None]
        self.rollouts += len(tokens)
        return self.pool.states(to_numpy(start_state), tokens)

    def rollout_final_states(self, start_state, actions: np.ndarray) -> np.ndarray:
        """Final states ``(N, state_dim)`` of candidates ``(N, T, frameskip, a)`` (or ``(N, steps, a)``)."""
        return self.rollout_states(start_state, actions)[:, -1]

    def costs(self, start_state, goal_state, actions: np.ndarray) -> np.ndarray:
        """``(N,)``: :func:`state_cost` of each candidate's final state (``cfg.cost="final"``), or
        summed over its state after every token (``"horizon_sum"``)."""
        states = self.rollout_states(start_state, actions)  # (N, T, state_dim)
        if self.cfg.cost == "final":
            states = states[:, -1:]
        return state_cost(self.pool.env, to_numpy(goal_state), states, self.scales()).sum(axis=1)

    # -- planning ----------------------------------------------------------------------------
    def plan_raw(self, start_state, goal_state, horizon_tokens: int, frameskip: int,
                 init: np.ndarray | None = None) -> np.ndarray:
        """The best raw action sequence ``(horizon_tokens, frameskip, a)`` found from ``start_state``
        ``(state_dim,)`` towards ``goal_state``; its cost is kept in :attr:`last_cost`.

        ``init`` (same shape) is the initial CEM mean, and is itself a candidate (so the returned
        plan never costs more than ``init``); zeros otherwise. The result is the lowest-cost
        candidate simulated over all iterations (the simulator is deterministic: no re-scoring).
        """
        cfg, env = self.cfg, self.pool.env
        bound, a_dim = env.action_max, env.action_dim
        shape = (horizon_tokens, frameskip, a_dim)
        mean = np.zeros(shape) if init is None else np.clip(np.asarray(init, dtype=np.float64), -bound, bound)
        std = np.full(shape, cfg.std_init * bound)
        best, best_cost = mean.copy(), float(self.costs(start_state, goal_state, mean[None])[0])
        for _ in range(cfg.optim_steps):
            samples = np.clip(mean + std * self.rng.standard_normal((cfg.num_candidates, *shape)), -bound, bound)
            costs = self.costs(start_state, goal_state, samples)
            order = np.argsort(costs, kind="stable")
            if costs[order[0]] < best_cost:
                best, best_cost = samples[order[0]].copy(), float(costs[order[0]])
            elites = samples[order[: cfg.top_k]]
            mean, std = elites.mean(0), np.maximum(elites.std(0), cfg.min_std * bound)
        self.last_cost = best_cost
        return best

    def close(self) -> None:
        """Close the env copies this oracle made (a pool passed in stays open for its owner)."""
        if self._owns_pool and self._pool is not None:
            self._pool.close()
            self._pool = None


def run_oracle_episode(make_env: Callable[[], GoalEnv], start_state, goal_state, budget_tokens: int,
                       frameskip: int, cfg: OracleConfig | None = None, return_costs: bool = False,
                       rollout_pool: RolloutPool | None = None):
    """ORACLE MPC episode (simulator state): from ``start_state`` towards ``goal_state``, plan with
    :class:`SimulatorCEM`, execute the first token (``frameskip`` raw actions) on a real env from
    ``make_env``, replan from the new true state, for ``budget_tokens`` tokens.

    Returns the final state ``(state_dim,)`` float64 (judge it with ``env.score(goal, final)``),
    and with ``return_costs`` also the planned cost of each plan, a list. With
    ``cfg.horizon_to_budget`` plans never look beyond the budget: the horizon shrinks to the
    tokens left. ``rollout_pool``: a pool kept across episodes (worker processes start once); ``None``:
    the oracle makes its own ``cfg.pool``.

    Examples:
        >>> from dinowm_rl.envs import make_env
        >>> cfg = OracleConfig(horizon=3, num_candidates=32, seed=0)
        >>> final = run_oracle_episode(lambda: make_env("point", render_size=8), np.zeros(2), np.array([0.5, 0.0]),
        ...                            budget_tokens=3, frameskip=2, cfg=cfg)
        >>> make_env("point", render_size=8).score(np.array([0.5, 0.0]), final)["success"]
        True
    """
    cfg = cfg if cfg is not None else OracleConfig()
    oracle = SimulatorCEM(make_env, cfg, rollout_pool=rollout_pool)
    env = make_env()  # the "real" episode: continuous physics, no set_state after the start
    try:
        env.set_state(to_numpy(start_state))
        goal = to_numpy(goal_state)
        plan, costs = None, []
        for executed in range(budget_tokens):
            horizon = min(cfg.horizon, budget_tokens - executed) if cfg.horizon_to_budget else cfg.horizon
            init = None
            if cfg.warm_start and plan is not None:  # the previous plan minus its executed token, zero-padded
                init = np.zeros((horizon, frameskip, env.action_dim))
                kept = plan[1 : 1 + horizon]
                init[: len(kept)] = kept
            plan = oracle.plan_raw(env.get_state(), goal, horizon, frameskip, init=init)
            costs.append(oracle.last_cost)
            for a in plan[0]:
                env._apply_action(np.clip(a, -env.action_max, env.action_max))
        final = env.get_state().astype(np.float64)
    finally:
        oracle.close()
        env.close()
    return (final, costs) if return_costs else final
