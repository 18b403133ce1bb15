"""``SimulatorModelEnv``: the real simulator posing as a world model. **ORACLE: uses simulator state.**

It has :class:`~dinowm_rl.model_env.DinoWMEnv`'s action tokens (normalised, ``frameskip`` raw
actions each), its reward conventions (``planning_cost``) and its closed-loop interface
(``initial_state`` / ``observe`` / ``to_env_actions``), but a step sets the true state on a
copy of the real env and runs the raw actions: no images, no model. So the *same* planner
(TorchRL's ``CEMPlanner``, or any of ours) with the same search distribution can plan in it and
in the learned model, and the gap between the two success rates is the model's alone. It is
also the reference of :mod:`dinowm_rl.evaluation.diagnosis`: as "the model", its cost ranks
candidates exactly as the simulator does.

State: ``sim_state`` ``(state_dim,)`` (the env's full state), ``goal_state`` ``(state_dim,)`` and
``goal_distance`` ``(1,)``: :func:`~dinowm_rl.planners.oracle.state_cost` to the goal, the sum
of the env's ``*_dist`` distances divided by their success thresholds, unless a ``cost_fn`` is
given: :class:`~dinowm_rl.evaluation.diagnosis.TrueFrameCost` scores the true next frames with a
world model's own latent cost instead (a *perfect predictor* with that model's encoder and cost).

A step loops over the batch rows in Python on one env copy (planning 96 candidates x 3 tokens
x 5 raw actions is 1,440 simulator steps): a CPU-bound upper bound, not a fast planner. With
``workers > 1`` a :class:`~dinowm_rl.envs.rollouts.RolloutPool` of worker processes shares the
rows; the next states are the same, bit for bit.
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded

from dinowm_rl.data.normalization import Normalizer
from dinowm_rl.envs.base import GoalEnv
from dinowm_rl.envs.rollouts import RolloutPool
from dinowm_rl.model_env import PLANNING_COSTS
from dinowm_rl.planners.oracle import state_cost, success_scales
from dinowm_rl.planning_env import PlanningEnvBase


class SimulatorStep(nn.Module):
    """One token in the simulator for every batch row (a TensorDictModule body)."""

    def __init__(self, rollout_pool: RolloutPool, to_raw: Callable[[torch.Tensor], torch.Tensor], cost: str,
                 cost_fn: Callable):
        super().__init__()
        self.rollout_pool, self.to_raw, self.cost, self.cost_fn = rollout_pool, to_raw, cost, cost_fn

    def forward(self, sim_state, goal_state, previous_distance, action):
        batch = sim_state.shape[:-1]
        states = sim_state.reshape(-1, sim_state.shape[-1]).double().numpy()
        raw = self.to_raw(action.reshape(-1, action.shape[-1]).float()).double().numpy()  # (N, f, a)
        nxt = self.rollout_pool.states(states, raw[:, None])[:, 0]
        goals = goal_state.reshape(-1, goal_state.shape[-1]).double().numpy()
        distance = torch.as_tensor(self.cost_fn(goals, nxt), dtype=torch.float32)
        distance = distance.reshape(*batch, 1)
        reward = -distance if self.cost == "horizon_sum" else previous_distance - distance
        return torch.as_tensor(nxt, dtype=sim_state.dtype).reshape(sim_state.shape), reward, distance


class SimulatorModelEnv(PlanningEnvBase):
    """ORACLE (simulator state): plan in the real simulator with any TorchRL planner.

    Args:
        make_env: factory of the real :class:`~dinowm_rl.envs.base.GoalEnv` (called once here, and
            once in each worker: the copies that roll candidates out; they are never rendered).
        frameskip: raw actions per token.
        action_norm: the dataset's action normaliser, so tokens are in the world model's units
            (and a planner's N(0, 1) samples are the same actions in both envs); ``None``: raw units.
        planning_cost: ``"final"`` or ``"horizon_sum"``, as :class:`~dinowm_rl.model_env.DinoWMEnv`.
        scales: divisors of the ``*_dist`` distances; ``None``: the env's success thresholds.
        workers: processes rolling the batch rows out (1: this process). ``make_env`` must then be
            picklable (a module-level function or a ``functools.partial`` of one, not a lambda);
            the next states do not depend on it.
        cost_fn: ``cost_fn(goal_states, states) -> (N,)`` on float64 arrays ``(N, state_dim)``, the
            goal distance planners minimise; ``None``: the state cost over ``scales`` (the oracle).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl.modules import CEMPlanner
        >>> from dinowm_rl.envs import make_env
        >>> sim = SimulatorModelEnv(lambda: make_env("point", render_size=8), frameskip=2)
        >>> check_env_specs(sim)
        >>> start = sim.make_state(torch.zeros(1, 2), torch.tensor([[0.15, 0.0]]))
        >>> torch.manual_seed(0) and None
        >>> action = CEMPlanner(sim, planning_horizon=1, optim_steps=3, num_candidates=32, top_k=4)(start)["action"]
        >>> bool(sim.step(start.set("action", action))["next", "goal_distance"] < start["goal_distance"])
        True
    """

    uses_simulator_state = True

    def __init__(self, make_env: Callable[[], GoalEnv], frameskip: int, action_norm: Normalizer | None = None,
                 planning_cost: str = "final", scales: dict | None = None, device="cpu", workers: int = 1,
                 cost_fn: Callable | None = None):
        if planning_cost not in PLANNING_COSTS:
            raise ValueError(f"eval.planning_cost must be one of {PLANNING_COSTS}, got {planning_cost!r}")
        rollout_pool = RolloutPool(make_env, workers)
        sim = rollout_pool.env
        scales = {**success_scales(sim), **(scales or {})}
        self.cost_fn = cost_fn or (lambda goals, states: state_cost(sim, goals, states, scales))
        step = TensorDictModule(SimulatorStep(rollout_pool, self._to_raw, planning_cost, self.cost_fn),
                                in_keys=["sim_state", "goal_state", "goal_distance", "action"],
                                out_keys=["sim_state", "reward", "goal_distance"])
        super().__init__(step, device=device, batch_size=torch.Size([]))
        self.rollout_pool = rollout_pool
        self.frameskip, self.action_norm, self.sim, self.scales = frameskip, action_norm, sim, scales
        d = sim.state_dim
        self.observation_spec = Composite(sim_state=Unbounded((d,)), goal_state=Unbounded((d,)),
                                          goal_distance=Unbounded((1,)), shape=())
        box = sim.action_spec.space
        low, high = box.low.repeat(frameskip), box.high.repeat(frameskip)
        if action_norm is not None:  # the box in normalised token units, as DinoWMEnv's
            mean, std = action_norm.mean.repeat(frameskip), action_norm.std.repeat(frameskip)
            low, high = (low - mean) / std, (high - mean) / std
        self.action_spec = Bounded(low.float(), high.float(), (frameskip * sim.action_dim,))
        self.reward_spec = Unbounded((1,))

    def _to_raw(self, tokens: torch.Tensor) -> torch.Tensor:
        """Tokens ``(N, f * a)`` as raw actions ``(N, f, a)``."""
        raw = tokens.reshape(tokens.shape[0], self.frameskip, -1)
        if self.action_norm is not None:
            raw = self.action_norm.denormalize(raw)
        return raw

    def make_state(self, states: torch.Tensor, goal_states: torch.Tensor) -> TensorDict:
        """Planning state ``(B,)`` from true states ``(B, state_dim)`` and goal states ``(B, state_dim)``."""
        distance = self.cost_fn(goal_states.double().numpy(), states.double().numpy())
        return TensorDict({"sim_state": states.float(), "goal_state": goal_states.float(),
                           "goal_distance": torch.as_tensor(distance, dtype=torch.float32).reshape(-1, 1)},
                          batch_size=[states.shape[0]], device=self.device)

    # -- the closed loop's interface (as DinoWMEnv's): reads the true "state" of observations -------
    def initial_state(self, observations: TensorDictBase, goal: TensorDictBase) -> TensorDict:
        """Needs ``observations["state"]`` and ``goal["state"]`` (the goal's true state)."""
        return self.make_state(observations["state"], goal["state"])

    def observe(self, state: TensorDictBase, action: torch.Tensor, observations: TensorDictBase) -> TensorDict:
        return self.make_state(observations["state"], state["goal_state"])

    def to_env_actions(self, tokens: torch.Tensor) -> torch.Tensor:
        low, high = self.action_spec.space.low, self.action_spec.space.high
        return self._to_raw(torch.maximum(torch.minimum(tokens.float(), high), low))

    def blank_state(self) -> TensorDictBase:
        state = self.make_state(torch.as_tensor(self.sim.get_state())[None], torch.as_tensor(self.sim.get_state())[None])
        return state[0]

    def close(self, *args, **kwargs):
        self.rollout_pool.close()
        return super().close(*args, **kwargs)
