"""Planner registry: ``name -> PlannerEntry`` (options dataclass + builder).

Each entry's config dataclass is the one source of truth for its options and their ranges, so
:func:`planner_config` checks a config's ``planner.*`` keys before any work starts, without an
env; :func:`make_planner` then builds the planner for a ``DinoWMEnv``. Every planner maps a state
tensordict to an ``"action"`` (the first action of its plan), the interface of
``torchrl.modules.MPCPlannerBase``; entries with ``returns_plan`` are
:class:`~dinowm_rl.planners.base.SequencePlanner`\\ s and also give whole plans.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Callable

from torchrl.modules import CEMPlanner, MPCPlannerBase

from dinowm_rl.config import POSITIVE, Checked, check_that
from dinowm_rl.errors import ConfigError
from dinowm_rl.planners.cem import PlanCEMPlanner
from dinowm_rl.registry import Registry


@dataclass(frozen=True)
class CEMConfig(Checked):
    """Options of torchrl's ``CEMPlanner`` (``planner=cem``); checked on construction.

    Examples:
        >>> CEMConfig(top_k=10).top_k
        10
        >>> CEMConfig(top_k=1)
        Traceback (most recent call last):
        ...
        dinowm_rl.errors.ConfigError: config key 'planner.top_k' must be in [2, planner.num_candidates=300], got 1.
    """

    _prefix = "planner"
    horizon: int = field(default=5, metadata=POSITIVE)  # action tokens per plan
    num_candidates: int = field(default=300, metadata=check_that(lambda v: v >= 2, ">= 2"))  # samples per iteration
    top_k: int = 30  # elites refitting mean/std, in [2, num_candidates]: one elite makes the std NaN
    optim_steps: int = field(default=30, metadata=POSITIVE)  # CEM iterations (paper: 30 PushT, 10 PointMaze/Wall)

    def check(self) -> None:
        if not 2 <= self.top_k <= self.num_candidates:
            raise ConfigError(f"config key 'planner.top_k' must be in [2, planner.num_candidates={self.num_candidates}], "
                              f"got {self.top_k}.")


@dataclass(frozen=True)
class PlanCEMConfig(CEMConfig):
    """Options of our CEM (``planner=cem_plan``): torchrl's, plus warm starting."""

    warm_start: bool = False  # start each plan's mean from the previous plan, shifted by the executed actions
    # the first iteration's std in normalised action units (torchrl's CEMPlanner: 1)
    init_std: float = field(default=1.0, metadata=POSITIVE)


@dataclass(frozen=True)
class PlannerEntry:
    """A registered planner: its options and how to build it."""

    config: type  # the options dataclass: field names are the ``planner.*`` keys
    build: Callable[[Any, Any], MPCPlannerBase]  # (env, validated config) -> planner
    returns_plan: bool  # a SequencePlanner: whole plans (last_plan, plan_actions), warm starts
    #: plans in the real simulator (:class:`~dinowm_rl.simulator_env.SimulatorModelEnv`) instead of
    #: the learned model: an ORACLE that uses simulator state, never a result of the method
    plans_in_simulator: bool = False


def _torchrl_cem(env, c: CEMConfig) -> CEMPlanner:
    """TorchRL's own ``CEMPlanner``, unmodified."""
    return CEMPlanner(env, c.horizon, c.optim_steps, c.num_candidates, c.top_k)


def _plan_cem(env, c: PlanCEMConfig) -> PlanCEMPlanner:
    """The same CEM as a SequencePlanner: whole plans, optional warm start."""
    return PlanCEMPlanner(env, c.horizon, c.optim_steps, c.num_candidates, c.top_k, warm_start=c.warm_start,
                          init_std=c.init_std)


PLANNERS: Registry[PlannerEntry] = Registry("planner")
PLANNERS.add("cem", PlannerEntry(CEMConfig, _torchrl_cem, returns_plan=False))
PLANNERS.add("cem_plan", PlannerEntry(PlanCEMConfig, _plan_cem, returns_plan=True))
# TorchRL's CEMPlanner with cem's options, planning in the real simulator (uses simulator state)
PLANNERS.add("oracle", PlannerEntry(CEMConfig, _torchrl_cem, returns_plan=False, plans_in_simulator=True))
# Each further planner is one file exposing a PlannerEntry named ENTRY, registered here lazily.
PLANNERS.add_lazy("icem", "dinowm_rl.planners.icem:ENTRY")
PLANNERS.add_lazy("mppi", "dinowm_rl.planners.mppi:ENTRY")
PLANNERS.add_lazy("gd", "dinowm_rl.planners.gd:ENTRY")


def planner_config(name: str, options: Mapping[str, Any]):
    """The validated options dataclass of planner ``name``; needs no env.

    Raises :class:`~dinowm_rl.errors.ConfigError` naming ``planner.<key>`` for an unknown key
    (listing the known ones) or a value out of range; an unknown ``name`` lists the known planners.

    Examples:
        >>> planner_config("cem_plan", {"horizon": 3, "warm_start": True})
        PlanCEMConfig(horizon=3, num_candidates=300, top_k=30, optim_steps=30, warm_start=True, init_std=1.0)
        >>> planner_config("cem", {"warm_start": True})
        Traceback (most recent call last):
        ...
        dinowm_rl.errors.ConfigError: unknown option planner.warm_start for planner=cem; known: planner.horizon, ...
    """
    config = PLANNERS.get(name).config
    known = [f.name for f in dataclasses.fields(config)]
    unknown = [key for key in options if key not in known]
    if unknown:
        raise ConfigError(
            f"unknown option planner.{unknown[0]} for planner={name}; known: "
            + ", ".join(f"planner.{key}" for key in known)
        )
    return config(**options)


def make_planner(name: str, env, options: Mapping[str, Any] | None = None) -> MPCPlannerBase:
    """Build planner ``name`` for ``env`` from ``options`` (a dict, or its validated config).

    Examples:
        >>> import torch
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> type(make_planner("cem", env, {"num_candidates": 8, "top_k": 2})).__name__
        'CEMPlanner'
    """
    entry = PLANNERS.get(name)
    if type(options) is entry.config:
        config = options
    else:  # another planner's config is checked key by key, like a dict
        as_dict = dataclasses.asdict(options) if dataclasses.is_dataclass(options) else options
        config = planner_config(name, as_dict or {})
    return entry.build(env, config)
