"""A second, tiny `MODELS` entry that proves the model seam: one latent vector per frame.

The latent is the frame's mean patch feature ``(E,)`` (a TD-MPC2-like single vector, no
history); dynamics ``z' = z + MLP([z, p, a])``. It trains through the library's trainer and
plans through the library's closed loop with no change to either.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import ModelBasedEnvBase

from dinowm_rl.config import POSITIVE, Checked
from dinowm_rl.errors import ConfigError
from dinowm_rl.models.registry import MODELS, ModelEntry


@dataclass
class ToyOptions(Checked):
    _prefix = "model"
    width: int = field(default=16, metadata=POSITIVE)  # hidden width of the dynamics MLP


class MeanLatentModel(nn.Module):
    def __init__(self, emb_dim: int, proprio_dim: int, action_dim: int, width: int):
        super().__init__()
        self.dims = dict(emb_dim=emb_dim, proprio_dim=proprio_dim, action_dim=action_dim, width=width)
        self.net = nn.Sequential(nn.Linear(emb_dim + proprio_dim + action_dim, width), nn.GELU(),
                                 nn.Linear(width, emb_dim + proprio_dim))

    def forward(self, z, p, a):  # (..., E), (..., p), (..., A) -> next z, next p
        delta = self.net(torch.cat([z, p, a.to(z)], -1))
        return z + delta[..., : z.shape[-1]], p + delta[..., z.shape[-1]:]


class MeanLatentEnv(ModelBasedEnvBase):
    """State: ``latent`` (E,), ``proprio`` (p,), the goal's, and ``goal_distance`` (1,)."""

    def __init__(self, model: MeanLatentModel, observer, low, high, device="cpu"):
        def distance(z, p, gz, gp):
            return (z - gz).pow(2).mean(-1, keepdim=True) + (p - gp).pow(2).mean(-1, keepdim=True)

        class Step(nn.Module):
            def forward(self, z, p, a, gz, gp, d):
                z, p = model(z, p, a)
                d_new = distance(z, p, gz, gp)
                return z, p, d - d_new, d_new

        keys = ["latent", "proprio", "action", "goal_latent", "goal_proprio", "goal_distance"]
        super().__init__(TensorDictSequential(TensorDictModule(
            Step(), in_keys=keys, out_keys=["latent", "proprio", "reward", "goal_distance"])),
            device=device, batch_size=torch.Size([]))
        e, pd = model.dims["emb_dim"], model.dims["proprio_dim"]
        self.observation_spec = Composite(latent=Unbounded((e,)), proprio=Unbounded((pd,)), goal_latent=Unbounded((e,)),
                                          goal_proprio=Unbounded((pd,)), goal_distance=Unbounded((1,)), shape=())
        self.action_spec = Bounded(low.float(), high.float(), (low.numel(),))
        self.reward_spec = Unbounded((1,))
        self.observer, self.distance = observer, distance

    def _encode(self, obs):
        frame, proprio = self.observer(obs["pixels"], obs["proprio"])
        return frame.mean(1), proprio  # (B, E), (B, p)

    def initial_state(self, observations, goal):
        (z, p), (gz, gp) = self._encode(observations), self._encode(goal)
        return TensorDict({"latent": z, "proprio": p, "goal_latent": gz, "goal_proprio": gp,
                           "goal_distance": self.distance(z, p, gz, gp)}, batch_size=[z.shape[0]])

    def observe(self, state, action, observations):
        z, p = self._encode(observations)
        return state.clone().update({"latent": z, "proprio": p,
                                     "goal_distance": self.distance(z, p, state["goal_latent"], state["goal_proprio"])})

    def to_env_actions(self, tokens):
        low, high = self.action_spec.space.low, self.action_spec.space.high
        return self.observer.env_actions(torch.maximum(torch.minimum(tokens, high), low))

    def _reset(self, tensordict=None, **kwargs):
        return tensordict.select(*self.observation_spec.keys()).clone()


class MeanLatentEntry(ModelEntry):
    name = "toy_mean_latent"
    options = ToyOptions
    inputs = "latents"

    def build(self, options, dims, history):
        return MeanLatentModel(dims.frame_shape[-1], dims.proprio_dim, dims.action_dim, options.width)

    def config_of(self, model):
        return dict(model.dims)

    def from_config(self, config):
        return MeanLatentModel(**config)

    def loss(self, model, batch):
        z = batch["frames"].mean(2)  # (B, H+1, E)
        p = batch["proprio"]
        z_next, p_next = model(z[:, :-1], p[:, :-1], batch["action"])
        loss = F.mse_loss(z_next, z[:, 1:]) + F.mse_loss(p_next, p[:, 1:])
        return {"loss": loss}

    def model_env(self, model, observer, action_low, action_high, alpha, precision, device, max_batch=0,
                  planning_cost="final"):
        if planning_cost != "final":  # its reward telescopes: only the final-step cost
            raise ConfigError(f"eval.planning_cost={planning_cost!r}: model=toy_mean_latent supports only 'final'")
        return MeanLatentEnv(model, observer, action_low, action_high, device)


TOY_MODEL = MeanLatentEntry()
if TOY_MODEL.name not in MODELS:
    MODELS.add(TOY_MODEL.name, TOY_MODEL)
