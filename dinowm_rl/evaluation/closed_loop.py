"""Model-predictive control: encode what the env shows, plan in ``DinoWMEnv``, act, repeat.

Several episodes run as one batch (``parallel``), so the planner sees a ``(E,)`` state and
expands it to ``(E, num_candidates)``: one large predictor call instead of E small ones.
Each new observation is encoded once; the goal once per episode.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from dinowm_rl.data.normalization import Normalizer
from dinowm_rl.encoders.base import FrozenEncoder
from dinowm_rl.model_env import DinoWMEnv
from dinowm_rl.planners.base import SequencePlanner


class RandomActionPolicy:
    """Baseline: action tokens from the planner's prior, N(0, 1) in normalised units (i.e. the
    dataset's action statistics), clipped to the action box. Uniform draws over the whole box
    would be far larger than any action in the data and a weaker, less informative baseline."""

    needs_latents = False

    def __init__(self, low: torch.Tensor, high: torch.Tensor, generator: torch.Generator):
        self.low, self.high, self.generator = low, high, generator

    def __call__(self, state: TensorDictBase) -> TensorDictBase:
        z = torch.randn((*state.batch_size, self.low.numel()), generator=self.generator)
        return state.set("action", torch.maximum(torch.minimum(z, self.high), self.low))


@dataclass
class EpisodeBatchRecord:
    """What one batch of episodes did: final env states and, if recorded, every frame."""

    final_states: list[np.ndarray]
    frames: list[list[np.ndarray]] = field(default_factory=list)  # [episode][env step] (S, S, 3)
    final_latent_distance: list[float] = field(default_factory=list)


class MPCController:
    """Runs a planner (or any ``state -> action`` policy) in closed loop on real envs.

    Args:
        model_env: the :class:`DinoWMEnv` the planner plans in.
        encoder: the frozen encoder the world model was trained on.
        action_norm, proprio_norm: the training normalisers.
        frameskip: raw actions per action token.
    """

    def __init__(self, model_env: DinoWMEnv, encoder: FrozenEncoder, action_norm: Normalizer,
                 proprio_norm: Normalizer, frameskip: int):
        self.model_env, self.encoder = model_env, encoder
        self.action_norm, self.proprio_norm, self.frameskip = action_norm, proprio_norm, frameskip
        self.history = model_env.dino_world_model.config.history

    @torch.no_grad()
    def run(self, envs, observations: list[TensorDictBase], goal_pixels: np.ndarray, goal_proprio: np.ndarray,
            budget_tokens: int, policy, record: bool = False, actions_per_plan: int = 1) -> EpisodeBatchRecord:
        """Act for ``budget_tokens`` tokens in each env, starting from its reset ``observations``.

        After each plan the first ``actions_per_plan`` tokens are executed before replanning;
        more than one needs a planner exposing ``last_plan`` (``planner=cem_plan``).
        """
        if actions_per_plan > 1 and not isinstance(policy, SequencePlanner):
            raise ValueError(
                f"eval.actions_per_plan={actions_per_plan} needs a planner that returns its whole plan "
                f"(planner=cem_plan); {type(policy).__name__} returns only the first action."
            )
        if isinstance(policy, SequencePlanner):
            policy.reset()  # new episodes: nothing to warm-start from
        device = self.model_env.device
        n_env = len(envs)
        needs_latents = getattr(policy, "needs_latents", True)
        goal_visual = self.encoder(torch.as_tensor(goal_pixels)).to(device) if needs_latents else None
        goal_p = self.proprio_norm.normalize(torch.as_tensor(goal_proprio, dtype=torch.float32)).to(device)
        obs = list(observations)
        frames = [[o["pixels"].numpy()] for o in obs] if record else []
        visual_h, proprio_h, action_h = [], [], []  # per observed frame / executed token: (E, ...)

        def observe():
            if needs_latents:
                visual_h.append(self.encoder(torch.stack([o["pixels"] for o in obs])).to(device))
            proprio_h.append(self.proprio_norm.normalize(torch.stack([o["proprio"] for o in obs]).float()).to(device))

        observe()
        h = self.history
        low, high = (b.cpu() for b in (self.model_env.action_spec.space.low, self.model_env.action_spec.space.high))
        no_actions = goal_p.new_zeros(n_env, 0, low.numel())  # a history of one frame has none
        executed = 0
        while executed < budget_tokens:
            if needs_latents:
                t = min(len(visual_h), h)
                acts = torch.stack(action_h[len(action_h) - (t - 1):], 1) if t > 1 else no_actions
                state = self.model_env.make_state(
                    torch.stack(visual_h[-t:], 1), torch.stack(proprio_h[-t:], 1), acts, goal_visual, goal_p
                )
            else:
                state = TensorDict({}, batch_size=[n_env])
            if isinstance(policy, SequencePlanner):
                plan = policy.plan_actions(state, actions_per_plan)  # (E, k, A): the plan's first k tokens
            else:
                plan = policy(state)["action"][:, None]  # (E, 1, A), normalised
            for token in plan[:, : budget_tokens - executed].unbind(1):
                token = torch.maximum(torch.minimum(token.float().cpu(), high), low)
                raw = self.action_norm.denormalize(token.view(n_env, self.frameskip, -1))  # (E, f, a)
                for i, env in enumerate(envs):
                    for a in raw[i]:
                        obs[i] = env.step(obs[i].set("action", a.clone()))["next"]
                        if record:
                            frames[i].append(obs[i]["pixels"].numpy())
                action_h.append(token.to(device))
                observe()
                executed += 1
            # Only the last H frames are ever needed: memory stays bounded over long budgets.
            del visual_h[:-h], proprio_h[:-h], action_h[:-h]
        rollout = EpisodeBatchRecord([o["state"].numpy().astype(np.float64) for o in obs], frames)
        if needs_latents:
            final = self.model_env.make_state(visual_h[-1][:, None], proprio_h[-1][:, None], no_actions,
                                              goal_visual, goal_p)
            rollout.final_latent_distance = final["goal_distance"].squeeze(-1).tolist()
        return rollout
