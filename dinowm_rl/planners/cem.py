"""The cross-entropy method as a :class:`~dinowm_rl.planners.base.SequencePlanner`.

The algorithm is ``torchrl.modules.CEMPlanner``'s (mean 0 / std 1 start, samples projected into
the action spec, the elites' mean and std as the next distribution), drawing random numbers in
the same order, so with ``warm_start=False`` and the same torch seed it returns the same first
action. Being a ``SequencePlanner`` it also keeps the whole plan, can warm start, and can start
from another std (``init_std``).
"""
from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase

from dinowm_rl.planners.base import SequencePlanner


class PlanCEMPlanner(SequencePlanner):
    """CEM over action sequences; the plan is the final mean ``(*B, horizon, A)``.

    Args:
        env: the model env to plan in.
        planning_horizon: actions per plan.
        optim_steps: CEM iterations.
        num_candidates: sequences sampled per iteration.
        top_k: elites refitting the distribution (at least 2: one elite has no std).
        warm_start: start the mean from the previous plan, shifted (the std restarts at ``init_std``).
        init_std: the first iteration's std, in normalised action units (torchrl's CEMPlanner: 1).
            Below 1 the first candidates stay closer to the data's typical actions, where a learned
            model is more accurate; later iterations refit it to the elites as usual.

    Examples:
        >>> import torch
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> planner = PlanCEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=16, top_k=4)
        >>> planner(env.reset())["action"].shape, planner.last_plan.shape
        (torch.Size([10]), torch.Size([3, 10]))
    """

    def __init__(
        self,
        env,
        planning_horizon: int,
        optim_steps: int,
        num_candidates: int,
        top_k: int,
        warm_start: bool = False,
        init_std: float = 1.0,
        reward_key: NestedKey = ("next", "reward"),
        action_key: NestedKey = "action",
    ):
        super().__init__(env, planning_horizon, warm_start=warm_start, reward_key=reward_key, action_key=action_key)
        self.optim_steps, self.num_candidates, self.top_k = optim_steps, num_candidates, top_k
        if not init_std > 0:
            raise ValueError(f"init_std must be > 0, got {init_std!r}")
        self.init_std = float(init_std)

    def plan(self, state: TensorDictBase) -> torch.Tensor:
        batch = state.batch_size
        k_dim = len(batch)  # candidates axis of (*B, N, T, A)
        mean = self.initial_plan(state).unsqueeze(k_dim)  # (*B, 1, T, A)
        std = torch.full_like(mean, self.init_std)
        shape = (*batch, self.num_candidates, self.planning_horizon, *self.action_spec.shape)
        for _ in range(self.optim_steps):
            # One randn per iteration and nothing else random: the draws match torchrl's CEMPlanner.
            noise = torch.randn(shape, device=mean.device, dtype=mean.dtype)
            actions = self.action_spec.project(mean + std * noise)  # (*B, N, T, A)
            elite_idx = self.score(state, actions).topk(self.top_k, dim=k_dim).indices  # (*B, K)
            elite_idx = elite_idx[..., None, None].expand(*batch, self.top_k, *actions.shape[k_dim + 1 :])
            elites = actions.gather(k_dim, elite_idx)
            mean, std = elites.mean(dim=k_dim, keepdim=True), elites.std(dim=k_dim, keepdim=True)
        return mean.squeeze(k_dim)
