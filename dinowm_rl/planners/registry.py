"""Planner registry: ``name -> factory(env, **planner_cfg)`` returning a TorchRL MPC planner.

A planner maps a ``DinoWMEnv`` state tensordict to an ``"action"`` (the first action token of
its plan), the interface of ``torchrl.modules.MPCPlannerBase``.
"""
from __future__ import annotations

from torchrl.modules import CEMPlanner

from dinowm_rl.errors import ConfigError
from dinowm_rl.registry import Registry

PLANNERS: Registry = Registry("planner")


def _positive_int(key: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"planner.{key} must be a positive integer, got {value!r}")
    return value


def _cem_args(horizon, num_candidates, top_k, optim_steps) -> dict:
    horizon, num_candidates = _positive_int("horizon", horizon), _positive_int("num_candidates", num_candidates)
    top_k, optim_steps = _positive_int("top_k", top_k), _positive_int("optim_steps", optim_steps)
    if not 2 <= top_k <= num_candidates:
        # top_k=1 makes the elite std NaN inside CEMPlanner.
        raise ConfigError(f"planner.top_k must be in [2, planner.num_candidates={num_candidates}], got {top_k}")
    return dict(planning_horizon=horizon, optim_steps=optim_steps, num_candidates=num_candidates, top_k=top_k)


@PLANNERS.register("cem")
def make_cem(env, horizon: int = 5, num_candidates: int = 300, top_k: int = 30, optim_steps: int = 30, **_):
    """TorchRL's own ``CEMPlanner``, unmodified: mean 0 / std 1 start, elites' mean/std update."""
    return CEMPlanner(env, **_cem_args(horizon, num_candidates, top_k, optim_steps))


@PLANNERS.register("cem_plan")
def make_cem_plan(env, horizon: int = 5, num_candidates: int = 300, top_k: int = 30, optim_steps: int = 30, **_):
    """The same CEM keeping its whole mean plan, for ``eval.actions_per_plan > 1``."""
    from dinowm_rl.planners.cem import PlanCEMPlanner

    return PlanCEMPlanner(env, **_cem_args(horizon, num_candidates, top_k, optim_steps))


def make_planner(name: str, env, **options):
    """Build the planner registered as ``name`` for ``env``."""
    return PLANNERS.get(name)(env, **options)
