"""CEM that also exposes its whole plan, for MPC that executes several actions per plan.

``torchrl.modules.CEMPlanner`` returns only the first action of its mean plan. To execute
``k > 1`` actions per plan (the reference executes all 5), this subclass runs the same
algorithm (mean 0 / std 1 start, samples projected into the action spec, elites' mean and std
as the next distribution) and keeps the final mean plan in ``last_plan``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.modules import CEMPlanner


class PlanCEMPlanner(CEMPlanner):
    """``CEMPlanner`` whose final mean plan ``(*batch, horizon, A)`` is kept in ``last_plan``.

    Examples:
        >>> # planner = PlanCEMPlanner(env, 5, 30, 300, 30); planner(state); planner.last_plan.shape
        >>> # torch.Size([5, 10])
    """

    last_plan: torch.Tensor | None = None

    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        batch = tensordict.batch_size
        shape = (*batch, self.num_candidates, self.planning_horizon, *self.action_spec.shape)
        k_dim = len(batch)  # candidates axis
        start = tensordict.unsqueeze(-1).expand(*batch, self.num_candidates).to_tensordict()
        mean = torch.zeros(*batch, 1, self.planning_horizon, *self.action_spec.shape,
                           device=tensordict.device, dtype=self.env.action_spec.dtype)
        std = torch.ones_like(mean)
        for _ in range(self.optim_steps):
            actions = self.env.action_spec.project(mean + std * torch.randn(shape, device=mean.device, dtype=mean.dtype))
            rollout = self.env.rollout(
                max_steps=self.planning_horizon, policy=_Replay(actions), auto_reset=False,
                tensordict=start.clone(), break_when_any_done=False,
            )
            returns = rollout.get(self.reward_key).sum(dim=k_dim + 1)  # (*batch, N, 1)
            elite_idx = returns.topk(self.top_k, dim=k_dim).indices  # (*batch, K, 1)
            elite_idx = elite_idx.unsqueeze(-1).expand(*batch, self.top_k, self.planning_horizon, *self.action_spec.shape)
            elites = actions.gather(k_dim, elite_idx)
            mean, std = elites.mean(dim=k_dim, keepdim=True), elites.std(dim=k_dim, keepdim=True)
        self.last_plan = mean.squeeze(k_dim)
        return self.last_plan[..., 0, :]


class _Replay:
    """Feeds precomputed candidate actions ``(..., N, T, A)`` one time step per call."""

    def __init__(self, actions: torch.Tensor):
        self.actions, self.t = actions, 0

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("action", self.actions[..., self.t, :])
        self.t += 1
        return tensordict
