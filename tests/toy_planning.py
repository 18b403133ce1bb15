"""A toy model env with a known optimum, shared by the planner tests.

The state is a clock ``t``; the reward of action ``a`` at time ``t`` is ``-gain * ||a - target(t)||^2``
with a different target every step, so a planner that shifts or misorders its plan shows up.
"""
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import ModelBasedEnvBase


def target(t: torch.Tensor) -> torch.Tensor:
    """The best action at time ``t`` ``(*B, 1) -> (*B, 2)``: a different one every step."""
    return 0.8 * torch.cat([torch.sin(t), torch.cos(t)], -1)


class TrackTarget(nn.Module):
    def __init__(self):
        super().__init__()
        self.gain = nn.Parameter(torch.ones(()))  # a model parameter, which planning must not train

    def forward(self, t, action):
        return t + 1, -self.gain * (action - target(t)).pow(2).sum(-1, keepdim=True)


class TargetEnv(ModelBasedEnvBase):
    """State: a clock ``t``; reward ``-||action - target(t)||^2`` per step; actions in [-2, 2]^2."""

    def __init__(self):
        super().__init__(TensorDictModule(TrackTarget(), ["t", "action"], ["t", "reward"]), batch_size=torch.Size([]))
        self.observation_spec = Composite(t=Unbounded((1,)), shape=())
        self.action_spec = Bounded(-2 * torch.ones(2), 2 * torch.ones(2), (2,))
        self.reward_spec = Unbounded((1,))

    def _reset(self, tensordict=None, **kwargs):
        return TensorDict({"t": torch.zeros(1)}, [])


def states(*batch, t=0.0):
    return TensorDict({"t": torch.full((*batch, 1), t)}, list(batch))


def cost(plan: torch.Tensor, state) -> torch.Tensor:
    """``sum_t ||plan_t - target_t||^2`` per batch row: what the planners minimise (optimum 0)."""
    times = state["t"].unsqueeze(-2) + torch.arange(plan.shape[-2]).view(-1, 1)  # (*B, T, 1)
    return (plan - target(times)).pow(2).sum((-1, -2))
