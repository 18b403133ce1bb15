"""``PlanningEnvBase``: what every env that planners roll out in shares.

The learned model envs (:class:`~dinowm_rl.model_env.DinoWMEnv`, the baselines'
:class:`~dinowm_rl.models.latent_goal_env.LatentGoalEnv`, :class:`~dinowm_rl.ensemble_env.EnsembleModelEnv`)
and the simulator-state oracle (:class:`~dinowm_rl.simulator_env.SimulatorModelEnv`) are rolled out
from given states, never from a reset of their own, and never terminate.
"""
from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs import ModelBasedEnvBase


class PlanningEnvBase(ModelBasedEnvBase):
    """A ``ModelBasedEnvBase`` planned in from given states.

    ``_reset`` returns a given complete state (every observation-spec key) unchanged, else
    :meth:`blank_state`. ``any_done`` / ``maybe_reset`` are overridden: the env never terminates,
    so TorchRL's per-step done checks and resets are skipped.
    """

    def blank_state(self) -> TensorDictBase:
        """The state a reset without a given state returns (default: the spec's zeros)."""
        return self.observation_spec.zero()

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        keys = list(self.observation_spec.keys())
        if tensordict is not None and all(k in tensordict.keys() for k in keys):
            return tensordict.select(*keys).clone()
        return self.blank_state()

    def any_done(self, tensordict) -> bool:
        return False

    def maybe_reset(self, tensordict):
        return tensordict
