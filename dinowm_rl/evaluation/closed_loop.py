"""Model-predictive control in closed loop: plan in a model env, act in real envs, observe, repeat.

Several episodes run as one batch (``parallel``), as one TorchRL ``SerialEnv`` (or
``ParallelEnv``) of real envs, so the planner sees an ``(E,)`` state and expands it to
``(E, num_candidates)``: one large model call instead of E small ones.

The loop talks to the model env only through three calls, so any model fits it (a patch
history for DINO-WM, one latent vector for a TD-MPC2-style model, a recurrent state for a
DreamerV3-style one):

* ``model_env.initial_state(observations, goal) -> state`` (raw ``pixels`` and ``proprio``);
* ``model_env.observe(state, action, observations) -> state`` after each executed token;
* ``model_env.to_env_actions(tokens) -> (E, frameskip, a)`` raw env actions;

and its state carries ``goal_distance`` ``(E, 1)``, the latent distance to the goal, reported
per episode as ``final_latent_distance``.

Each observation is encoded once, the goal once per episode.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from dinowm_rl.planners.base import SequencePlanner


class RandomActionPolicy:
    """Baseline: action tokens from the planner's prior, N(0, 1) in normalised units (i.e. the
    dataset's action statistics), clipped to the action box. Uniform draws over the whole box
    would be far larger than any action in the data and a weaker, less informative baseline."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor, generator: torch.Generator):
        self.low, self.high, self.generator = low.cpu(), high.cpu(), generator

    def plan_actions(self, state: TensorDictBase, k: int) -> torch.Tensor:
        """``k`` independent random tokens ``(*B, k, A)``, as a plan of ``k`` actions."""
        z = torch.randn((*state.batch_size, k, self.low.numel()), generator=self.generator)
        return torch.maximum(torch.minimum(z, self.high), self.low).to(state.device)

    def __call__(self, state: TensorDictBase) -> TensorDictBase:
        return state.set("action", self.plan_actions(state, 1)[..., 0, :])


@dataclass
class EpisodeBatchRecord:
    """What one batch of episodes did: final env states and, if recorded, every frame."""

    final_states: list[np.ndarray]
    frames: list[list[np.ndarray]] = field(default_factory=list)  # [episode][env step] (S, S, 3)
    final_latent_distance: list[float] = field(default_factory=list)
    #: with ``imagine``: [episode] the model's predicted frame latents ``(tokens, P, E)``, one per
    #: executed token (what it expected the token to lead to, from the state it planned in)
    imagined: list[torch.Tensor] = field(default_factory=list)


def first_tokens(policy, state: TensorDictBase, k: int) -> torch.Tensor:
    """The next ``k`` action tokens ``(E, k, A)`` of ``policy`` in ``state``: the first ``k`` of a
    :class:`SequencePlanner`'s plan (which counts them for its warm start), ``k`` random tokens of
    :class:`RandomActionPolicy`, else one action."""
    if isinstance(policy, (SequencePlanner, RandomActionPolicy)):
        return policy.plan_actions(state, k)
    if k > 1:
        raise ValueError(
            f"eval.actions_per_plan={k} needs a planner that returns its whole plan (a SequencePlanner, e.g. "
            f"planner=cem_plan); {type(policy).__name__} returns only the first action."
        )
    return policy(state)["action"][:, None]


MODES = ("mpc", "open_loop")


class MPCController:
    """Runs a planner (or any ``state -> action`` policy) in closed loop on a batch of real envs.

    Args:
        model_env: the env the planner plans in, with ``initial_state`` / ``observe`` /
            ``to_env_actions`` (e.g. :class:`~dinowm_rl.model_env.DinoWMEnv` with its observer).
        mode: ``"mpc"`` or ``"open_loop"`` (see :meth:`run`).
        horizon_to_budget: plans never look past the budget: a planner with a
            ``planning_horizon`` plans ``min(planning_horizon, tokens left)`` tokens. With a
            final-step cost, a horizon longer than what is left aims the arrival past the budget's end.

    Examples:
        >>> # mpc = MPCController(model_env); record = mpc.run(real_envs, starts, goals, 10, planner)
    """

    def __init__(self, model_env, mode: str = "mpc", horizon_to_budget: bool = True):
        if mode not in MODES:
            raise ValueError(f"eval.mode must be one of {MODES}, got {mode!r}")
        self.model_env, self.mode, self.horizon_to_budget = model_env, mode, horizon_to_budget

    @torch.no_grad()
    def run(self, envs, start_states: torch.Tensor, goal: TensorDictBase, budget_tokens: int, policy,
            record: bool = False, actions_per_plan: int = 1, imagine: bool = False) -> EpisodeBatchRecord:
        """Act for ``budget_tokens`` tokens in each of the batched real ``envs`` (``(E,)``), from
        ``start_states`` ``(E, state_dim)`` towards ``goal`` (``pixels`` and ``proprio``, ``(E,)``).

        ``mode="mpc"``: after each plan its first ``actions_per_plan`` tokens are executed before
        replanning. ``mode="open_loop"``: one plan, executed whole (``actions_per_plan`` is its
        horizon); the episode ends with the plan, or with the budget if that is shorter.
        ``imagine`` (with ``record``, for a model env with ``latest_visual``) also keeps the model's
        one-step prediction of every executed token (:attr:`EpisodeBatchRecord.imagined`).
        """
        if isinstance(policy, SequencePlanner):
            policy.reset()  # new episodes: nothing to warm-start from
        n_env = start_states.shape[0]
        obs = envs.reset(TensorDict({"state": start_states.float()}, batch_size=[n_env]))
        frames = [[f.numpy()] for f in obs["pixels"]] if record else []
        state = self.model_env.initial_state(obs, goal)
        executed = 0
        if self.mode == "open_loop":
            budget_tokens = min(budget_tokens, actions_per_plan)  # one plan; the episode ends with it
        full_horizon = getattr(policy, "planning_horizon", None) if self.horizon_to_budget else None
        imagining = imagine and record and hasattr(self.model_env, "latest_visual")
        imagined: list[torch.Tensor] = []
        try:
            while executed < budget_tokens:
                k = actions_per_plan
                if full_horizon is not None:  # the last plans of the budget are shorter
                    policy.planning_horizon = min(full_horizon, budget_tokens - executed)
                    k = min(k, policy.planning_horizon)
                plan = first_tokens(policy, state, k)  # (E, k, A), normalised
                for token in plan[:, : budget_tokens - executed].unbind(1):
                    if imagining:  # what the model expects this token to lead to
                        nxt = self.model_env.step(state.clone().set("action", token))["next"]
                        imagined.append(self.model_env.latest_visual(nxt).float().cpu())
                    raw = self.model_env.to_env_actions(token)  # (E, f, a), clipped to the box
                    for a in raw.unbind(1):
                        obs = envs.step(obs.set("action", a))["next"]
                        if record:
                            for i, f in enumerate(obs["pixels"]):
                                frames[i].append(f.numpy())
                    state = self.model_env.observe(state, token, obs)
                    executed += 1
        finally:
            if full_horizon is not None:
                policy.planning_horizon = full_horizon
        per_episode = list(torch.stack(imagined, 1).unbind(0)) if imagined else []  # [E] (tokens, P, E)
        return EpisodeBatchRecord([s.numpy().astype(np.float64) for s in obs["state"]], frames,
                                  state["goal_distance"].squeeze(-1).tolist(), per_episode)
