"""Everything one evaluation needs, built once from the config: the model env, the planner, the
fixed episodes and the closed loop. The main recipe's ``evaluate`` stage and ``recipes/diagnose.py``
both start from :func:`prepare_evaluation`, so they plan on the same episodes with the same planner.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

import torch

from dinowm_rl import pipeline
from dinowm_rl.config import RunConfig
from dinowm_rl.data import Normalizer
from dinowm_rl.evaluation.closed_loop import MPCController, RandomActionPolicy
from dinowm_rl.evaluation.protocol import EvalEpisode, draw_eval_episodes
from dinowm_rl.evaluation.runner import run_protocol
from dinowm_rl.planners import make_planner
from dinowm_rl.planners.registry import PLANNERS
from dinowm_rl.train.distributed import World

log = logging.getLogger(__name__)


@dataclass
class EvalSetup:
    """The pieces of one evaluation (see :func:`prepare_evaluation`)."""

    settings: RunConfig
    checkpoint: Path
    members: list  # (model, payload) of every world model planned with: the checkpoint's, then the ensemble's others
    probe: object  # one real env: draws goals, scores episodes, gives the action box
    model_env: object  # the model as a TorchRL env (DinoWMEnv for model=dinowm)
    planning_env: object  # what the planner plans in: model_env, or the simulator for planner=oracle
    planner: object
    episodes: list[EvalEpisode]
    dataset: object | None
    budget_tokens: int
    actions_per_plan: int
    make_envs: Callable[[int], object]  # n -> a batch of n real envs
    world: World = field(default_factory=World)  # torchrun: the ranks sharing the episode batches

    @property
    def model(self):
        """The checkpoint's world model (the ensemble's member 0)."""
        return self.members[0][0]

    @property
    def payload(self) -> dict:
        """The checkpoint's payload: normalisers, config, encoder record."""
        return self.members[0][1]

    @property
    def horizon(self) -> int:
        return pipeline.planner_config_of(self.settings).horizon

    @property
    def uses_simulator_state(self) -> bool:
        """Whether the configured planner plans in the simulator (``planner=oracle``)."""
        return self.planning_env is not self.model_env

    def controller(self, model_env=None) -> MPCController:
        """The closed loop of the configured ``eval.mode`` around ``model_env`` (default: the model's)."""
        ev = self.settings.eval
        return MPCController(model_env if model_env is not None else self.model_env, mode=ev.mode,
                             horizon_to_budget=ev.horizon_to_budget)

    def run_planner(self, record: int = 0, imagine: bool = False) -> dict:
        """The configured planner, in the env it plans in, on every episode."""
        return self.run(self.planner, f"plan ({self.settings.planner['name']})", self.planning_env, record=record,
                        imagine=imagine)

    def run(self, policy, desc: str, model_env=None, record: int = 0, imagine: bool = False) -> dict:
        """``policy`` (a planner in ``model_env``, or the random policy) on every episode."""
        ev = self.settings.eval
        return run_protocol(self.controller(model_env), self.make_envs, self.probe, self.episodes,
                            self.budget_tokens, policy, parallel=ev.parallel, seed=ev.seed, record=record,
                            desc=desc, actions_per_plan=self.actions_per_plan,
                            progress=self.settings.progress and self.world.is_main, imagine=imagine, world=self.world)

    def random_policy(self) -> RandomActionPolicy:
        """Random tokens from the planner's prior, seeded by ``eval.seed``."""
        box = self.model_env.action_spec.space
        return RandomActionPolicy(box.low, box.high, torch.Generator().manual_seed(self.settings.eval.seed))

    def simulator_env(self):
        """ORACLE (simulator state): a fresh :func:`simulator_env` for this checkpoint."""
        return simulator_env(self.settings, self.payload)

    def planner_in(self, model_env):
        """A fresh planner of the configured name and options, planning in ``model_env``."""
        return make_planner(self.settings.planner["name"], model_env, pipeline.planner_options(self.settings))


def simulator_env(settings: RunConfig, payload: dict, cost_fn=None):
    """ORACLE (simulator state): the real simulator as a model env with the checkpoint's action
    tokens (its action normaliser) and ``eval.planning_cost``, so any planner plans in it unchanged.
    ``cost_fn``: its goal distance (``None``: the state cost; see :class:`SimulatorModelEnv`)."""
    from dinowm_rl.simulator_env import SimulatorModelEnv

    return SimulatorModelEnv(partial(pipeline.make_eval_env, settings), settings.env.frameskip,
                             action_norm=Normalizer.from_dict(payload["normalizers"]["action"]),
                             planning_cost=settings.eval.planning_cost, workers=pipeline.oracle_workers(settings),
                             cost_fn=cost_fn)


def load_members(settings: RunConfig, checkpoint: Path, model, payload: dict, encoder, device) -> list[tuple]:
    """``(model, payload)`` of every world model planning uses: the checkpoint's (already loaded),
    then with ``train.ensemble = K > 1`` its ``K - 1`` members saved beside it
    (:func:`~dinowm_rl.pipeline.member_checkpoint`)."""
    return [(model, payload)] + [pipeline.load_world_model(pipeline.member_checkpoint(checkpoint, i), device,
                                                           encoder=encoder)
                                 for i in range(1, settings.train.ensemble)]


def planning_model_env(settings: RunConfig, members: list[tuple], encoder, probe, device):
    """The model env planners plan in, from :func:`load_members`' ``(model, payload)`` list: one
    model's env, or the :class:`~dinowm_rl.ensemble_env.EnsembleModelEnv` of several, scored
    with ``eval.pessimism``."""
    envs = [pipeline.make_model_env(payload, model, encoder, probe, settings, device) for model, payload in members]
    if len(envs) == 1:
        return envs[0]
    from dinowm_rl.ensemble_env import EnsembleModelEnv

    return EnsembleModelEnv(envs, pessimism=settings.eval.pessimism, planning_cost=settings.eval.planning_cost)


def prepare_evaluation(settings: RunConfig, encoder, device, dataset=None, world: World | None = None) -> EvalSetup:
    """Load the checkpoint, build the model env and planner, and draw the fixed episodes.

    ``dataset`` (replay goals) is opened here unless the caller already holds it. Under torchrun
    every rank draws the same episodes and plans its share of the batches (``world``)."""
    ckpt = pipeline.checkpoint_path(settings)
    model, payload = pipeline.load_world_model(ckpt, device, encoder=encoder)
    ev = settings.eval
    probe = pipeline.make_eval_env(settings)
    members = load_members(settings, ckpt, model, payload, encoder, device)
    model_env = planning_model_env(settings, members, encoder, probe, device)
    # planner=cem builds torchrl.modules.CEMPlanner(model_env, ...), unmodified; other entries plug in alike.
    name = settings.planner["name"]
    planning_env = simulator_env(settings, payload) if PLANNERS.get(name).plans_in_simulator else model_env
    planner = make_planner(name, planning_env, pipeline.planner_options(settings))
    log.info("planning with %s.%s in %s", type(planner).__module__, type(planner).__name__, type(planning_env).__name__)
    if planning_env is not model_env:
        log.warning("planner=%s plans in the real simulator: its success rate uses simulator state (an ORACLE, "
                    "an upper bound), never a result of the method", name)
    horizon = pipeline.planner_config_of(settings).horizon
    # Fixed protocol (docs/evaluation.md): goals from eval.seed, a fixed budget, no early stop.
    if settings.env.goal_source != "replay":
        dataset = None
    elif dataset is None:
        dataset = pipeline.open_dataset(settings)
    val_episodes = pipeline.split(settings, settings.data.n_episodes).val_episodes
    episodes = draw_eval_episodes(settings.env.goal_source, probe, ev.n_episodes, ev.seed, dataset=dataset,
                                  val_episodes=val_episodes, goal_offset=settings.env.goal_offset)
    return EvalSetup(settings=settings, checkpoint=ckpt, members=members, probe=probe,
                     model_env=model_env, planning_env=planning_env, planner=planner, episodes=episodes, dataset=dataset,
                     budget_tokens=ev.budget // settings.env.frameskip,
                     actions_per_plan=ev.actions_per_plan if ev.mode == "mpc" else horizon,  # open loop: the whole plan
                     make_envs=lambda n: pipeline.make_eval_envs(settings, n),
                     world=world if world is not None else World())
