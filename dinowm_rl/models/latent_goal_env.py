"""The common shell of the baselines' model envs: one latent state per episode, a goal, a step module.

A baseline's model env (``dreamerv3``, ``tdmpc2``, ``iris``) differs from the others only in its
state keys and its step (how a latent advances under an action token, and how far it is from
the goal); the rest is here: the TorchRL wiring of the step as a ``TensorDictModule``, the
``Bounded`` token box, a reward of shape ``(1,)``, the action mapping for the closed loop, and a
model that never terminates.
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded

from dinowm_rl.errors import ConfigError
from dinowm_rl.models.registry import ModelEntry
from dinowm_rl.planning_env import PlanningEnvBase


class LatentGoalEnv(PlanningEnvBase):
    """A not batch-locked model env over ``observation_spec``'s state keys.

    ``step`` reads ``in_keys`` (which include ``"action"``) and writes ``out_keys`` (which include
    ``"reward"``: the decrease of ``goal_distance``, so that a rollout's summed reward is the start
    distance minus the final one). Subclasses add ``initial_state`` and ``observe`` for the closed
    loop (see :mod:`dinowm_rl.models.registry`).
    """

    def __init__(self, step: nn.Module, in_keys: list[str], out_keys: list[str], observation_spec: Composite,
                 observer, low: torch.Tensor, high: torch.Tensor, device="cpu"):
        super().__init__(TensorDictSequential(TensorDictModule(step, in_keys=in_keys, out_keys=out_keys)),
                         device=device, batch_size=torch.Size([]))
        self.observation_spec = observation_spec
        self.action_spec = Bounded(low.float(), high.float(), (low.numel(),))
        self.reward_spec = Unbounded((1,))
        self.observer = observer

    def to_env_actions(self, tokens: torch.Tensor) -> torch.Tensor:
        """Normalised tokens ``(E, A)``, clipped to the box -> raw env actions ``(E, frameskip, a)``."""
        low, high = self.action_spec.space.low, self.action_spec.space.high
        return self.observer.env_actions(torch.maximum(torch.minimum(tokens, high), low))



class LatentGoalEntry(ModelEntry):
    """The shared part of the baselines' `MODELS` entries: pixel inputs, a module that keeps its
    constructor arguments in ``dims`` (its checkpoint config), and a :class:`LatentGoalEnv`
    subclass ``env_class`` whose reward telescopes, so only ``eval.planning_cost=final`` applies.
    Subclasses set ``name``, ``options``, ``module_class``, ``env_class`` and write ``build`` and ``loss``."""

    inputs = "pixels"
    module_class: type = nn.Module
    env_class: type = LatentGoalEnv

    def config_of(self, model: nn.Module) -> dict:
        return dict(model.dims)

    def from_config(self, config: dict) -> nn.Module:
        return self.module_class(**config)

    def model_env(self, model, observer, action_low, action_high, alpha, precision, device, max_batch=0,
                  planning_cost="final"):
        if planning_cost != "final":  # the reward telescopes to the final-step cost only
            raise ConfigError(f"eval.planning_cost={planning_cost!r}: model={self.name} supports only 'final'.")
        return self.env_class(model, observer, action_low, action_high, device)
