"""The `MODELS` entry ``tdmpc2``: a TD-MPC2-style, decoder-free world model as a baseline.

Its own convolutional encoder (TD-MPC2's pixel encoder, plus the normalised proprio) maps an
observation to one latent vector, kept on simplices by SimNorm
(``torchrl.modules.models.tdmpc2.SimplicialNormalization``); latent dynamics
``z' = SimNorm(MLP([z, a]))``. Trained reward-free on the same offline windows by TD-MPC2's
latent consistency: from the encoded first frame, the dynamics roll the window's
``H`` action tokens out and each predicted latent is pulled towards the (stop-gradient) encoding
of the true frame, weighted ``rho ** t``. There is no reward, value or policy head (the paper
plans to goal images without reward). In TD-MPC2 those heads anchor the encoder; without them
consistency alone is minimised by a constant encoder (on PushT quick it collapsed in one epoch), so
the loss adds VICReg's variance hinge (and optionally its covariance term) on the encoder's
latents (:meth:`TdMpc2WorldModel.anti_collapse_terms`). The planning cost is the latent distance
between the predicted final state and the encoded goal.

TorchRL's ``TdMpc2Loss`` is built around reward, Q-ensemble and policy terms; of TD-MPC2 only
the SimNorm module is reused here, and the reward-free consistency term is written out (a few
lines in :meth:`TdMpc2WorldModel.loss`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.modules.models.tdmpc2 import SimplicialNormalization

from dinowm_rl.config import NON_NEGATIVE, POSITIVE, Checked, check_that
from dinowm_rl.errors import ConfigError
from dinowm_rl.models.latent_goal_env import LatentGoalEntry, LatentGoalEnv
from dinowm_rl.models.registry import ModelDims


@dataclass
class TdMpc2Options(Checked):
    """`model=tdmpc2` options (TD-MPC2's defaults: 512-d latent, SimNorm groups of 8)."""

    _prefix = "model"
    latent_dim: int = field(default=512, metadata=POSITIVE)  # z, a multiple of simnorm_dim
    simnorm_dim: int = field(default=8, metadata=POSITIVE)  # features per simplex
    channels: int = field(default=32, metadata=POSITIVE)  # conv encoder width
    mlp_dim: int = field(default=512, metadata=POSITIVE)  # hidden width of the dynamics and encoder head
    rho: float = field(default=0.5, metadata=check_that(lambda v: 0 < v <= 1, "in (0, 1]"))  # step weight decay
    variance_weight: float = field(default=1.0, metadata=NON_NEGATIVE)  # anti-collapse: VICReg variance hinge
    variance_target: float = field(default=0.1, metadata=POSITIVE)  # per-dim latent std the hinge asks for
    covariance_weight: float = field(default=0.0, metadata=NON_NEGATIVE)  # anti-collapse: VICReg covariance

    def check(self) -> None:
        if self.latent_dim % self.simnorm_dim:
            raise ConfigError(f"config key 'model.latent_dim' ({self.latent_dim}) must be a multiple of "
                              f"model.simnorm_dim ({self.simnorm_dim}).")


def _mlp(sizes: list[int], last: nn.Module) -> nn.Sequential:
    """TD-MPC2's MLP: Linear + LayerNorm + Mish between layers, ``last`` after the final Linear."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        layers += [nn.LayerNorm(b), nn.Mish()] if i < len(sizes) - 2 else [last]
    return nn.Sequential(*layers)


class TdMpc2WorldModel(nn.Module):
    """Encoder + SimNorm latent dynamics (see the module doc).

    Examples:
        >>> wm = TdMpc2WorldModel(frame_size=28, proprio_dim=2, action_dim=4, latent_dim=16, simnorm_dim=4,
        ...                       channels=4, mlp_dim=16)
        >>> z = wm.encode(torch.zeros(3, 28, 28, 3, dtype=torch.uint8), torch.zeros(3, 2))
        >>> z.shape, torch.allclose(z.view(3, 4, 4).sum(-1), torch.ones(3, 4))
        (torch.Size([3, 16]), True)
        >>> wm.next(z, torch.zeros(3, 4)).shape
        torch.Size([3, 16])
    """

    def __init__(self, frame_size: int, proprio_dim: int, action_dim: int, latent_dim: int = 512,
                 simnorm_dim: int = 8, channels: int = 32, mlp_dim: int = 512, rho: float = 0.5,
                 variance_weight: float = 1.0, variance_target: float = 0.1, covariance_weight: float = 0.0):
        super().__init__()
        self.dims = dict(frame_size=frame_size, proprio_dim=proprio_dim, action_dim=action_dim, latent_dim=latent_dim,
                         simnorm_dim=simnorm_dim, channels=channels, mlp_dim=mlp_dim, rho=rho,
                         variance_weight=variance_weight, variance_target=variance_target,
                         covariance_weight=covariance_weight)
        c = channels
        self.conv = nn.Sequential(  # TD-MPC2's pixel encoder, padded so that small frames (from 8 px) fit
            nn.Conv2d(3, c, 7, stride=2, padding=3), nn.ReLU(), nn.Conv2d(c, c, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(c, c, 3, stride=2, padding=1), nn.ReLU(), nn.Conv2d(c, c, 3, stride=1, padding=1), nn.Flatten())
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 3, frame_size, frame_size)).shape[-1]
        self.head = _mlp([flat + proprio_dim, mlp_dim, latent_dim], SimplicialNormalization(simnorm_dim))
        self.dynamics = _mlp([latent_dim + action_dim, mlp_dim, mlp_dim, latent_dim],
                             SimplicialNormalization(simnorm_dim))
        self.rho = rho
        self.variance_weight, self.variance_target = variance_weight, variance_target
        self.covariance_weight = covariance_weight
        group = torch.arange(latent_dim) // simnorm_dim  # covariance is penalised between simplices only:
        self.register_buffer("_other_simplex", group[:, None] != group[None, :], persistent=False)  # within one,
        # the features sum to 1, so they covary negatively by construction

    def encode(self, pixels: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """``pixels`` ``(..., S, S, 3)`` uint8 and normalised ``proprio`` ``(..., p)`` -> ``(..., L)``."""
        lead = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        features = self.conv(x)
        z = self.head(torch.cat([features, proprio.reshape(-1, proprio.shape[-1]).to(features)], -1))
        return z.view(*lead, -1)

    def next(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.dynamics(torch.cat([z, action.to(z)], -1))

    def loss(self, pixels: torch.Tensor, proprio: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """TD-MPC2's latent consistency over a window ``(B, H+1, ...)`` with ``H`` action tokens."""
        z_all = self.encode(pixels, proprio)  # (B, H+1, L)
        targets = z_all[:, 1:].detach()
        z = z_all[:, 0]
        total, weight = 0.0, 0.0
        for t in range(action.shape[1]):
            z = self.next(z, action[:, t])
            total = total + self.rho**t * F.mse_loss(z, targets[:, t])
            weight += self.rho**t
        consistency = total / weight
        variance, covariance = self.anti_collapse_terms(z_all.flatten(0, 1))
        loss = consistency + self.variance_weight * variance + self.covariance_weight * covariance
        # the spread of the encoder's latents over the batch: near 0 means it collapsed to a constant
        spread = z_all.flatten(0, 1).std(0).mean().detach()
        return {"loss": loss, "consistency_loss": consistency.detach(), "variance_loss": variance.detach(),
                "covariance_loss": covariance.detach(), "latent_spread": spread}

    def anti_collapse_terms(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """VICReg's variance and covariance terms (Bardes et al. 2022) on encoder latents ``(N, L)``.

        Variance: the mean hinge ``relu(variance_target - std)`` over latent dims (std over the
        ``N`` frames), zero once every dim varies enough. Covariance: the sum of squared
        covariances between dims of different simplices, divided by ``L``, which spreads the
        information over the dims. Consistency alone is minimised by a constant encoder; these
        terms make that constant cost ``variance_target`` per dim.
        """
        if z.shape[0] < 2:
            zero = z.new_zeros(())
            return zero, zero
        centred = z - z.mean(0)
        variance = F.relu(self.variance_target - centred.pow(2).mean(0).add(1e-6).sqrt()).mean()
        cov = centred.T @ centred / (z.shape[0] - 1)
        covariance = cov.pow(2).masked_select(self._other_simplex).sum() / z.shape[1]
        return variance, covariance


class TdMpc2Env(LatentGoalEnv):
    """The TD-MPC2-style model as a TorchRL env: state ``latent`` (L,), ``goal_latent`` (L,) and
    ``goal_distance`` (1,) (mean squared latent difference); reward = decrease of that distance,
    so a rollout's summed reward is the start distance minus the final one (``eval.planning_cost=final``).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> wm = TdMpc2WorldModel(frame_size=28, proprio_dim=2, action_dim=4, latent_dim=16, simnorm_dim=4,
        ...                       channels=4, mlp_dim=16)
        >>> env = TdMpc2Env(wm, observer=None, low=-torch.ones(4), high=torch.ones(4))
        >>> z = wm.encode(torch.zeros(2, 28, 28, 3, dtype=torch.uint8), torch.zeros(2, 2)).detach()
        >>> state = env.state_from_latents(z, z.flip(0))
        >>> out = env.rollout(3, auto_reset=False, tensordict=state)
        >>> out["next", "goal_distance"].shape
        torch.Size([2, 3, 1])
    """

    def __init__(self, model: TdMpc2WorldModel, observer, low: torch.Tensor, high: torch.Tensor, device="cpu"):
        class Step(nn.Module):
            def forward(self, z, a, goal, d):
                z = model.next(z, a)
                d_new = (z - goal).pow(2).mean(-1, keepdim=True)
                return z, d - d_new, d_new

        dim = model.dims["latent_dim"]
        spec = Composite(latent=Unbounded((dim,)), goal_latent=Unbounded((dim,)), goal_distance=Unbounded((1,)),
                         shape=())
        super().__init__(Step(), ["latent", "action", "goal_latent", "goal_distance"],
                         ["latent", "reward", "goal_distance"], spec, observer, low, high, device)
        self.model = model

    def state_from_latents(self, z: torch.Tensor, goal: torch.Tensor) -> TensorDict:
        return TensorDict({"latent": z, "goal_latent": goal, "goal_distance": (z - goal).pow(2).mean(-1, keepdim=True)},
                          batch_size=[z.shape[0]])

    @torch.no_grad()
    def _encode(self, obs) -> torch.Tensor:
        pixels, proprio = self.observer(obs["pixels"], obs["proprio"])
        return self.model.encode(pixels.to(self.device), proprio)

    def initial_state(self, observations, goal) -> TensorDict:
        """The planning state of a batch of episodes from their newest observation and goal."""
        return self.state_from_latents(self._encode(observations), self._encode(goal))

    def observe(self, state, action, observations) -> TensorDict:
        """The next planning state after executing ``action`` and observing ``observations``."""
        return self.state_from_latents(self._encode(observations), state["goal_latent"])


class TdMpc2Entry(LatentGoalEntry):
    """Builds, trains and plans with :class:`TdMpc2WorldModel` (pixel inputs).

    Examples:
        >>> from dinowm_rl.models.registry import MODELS, ModelDims
        >>> entry = MODELS.get("tdmpc2")
        >>> model = entry.build(entry.options(latent_dim=16, simnorm_dim=4, channels=4, mlp_dim=16),
        ...                     ModelDims(frame_shape=(28, 28, 3), action_dim=4, proprio_dim=2), history=2)
        >>> entry.from_config(entry.config_of(model)).dims == model.dims
        True
    """

    name = "tdmpc2"
    options = TdMpc2Options
    module_class = TdMpc2WorldModel
    env_class = TdMpc2Env

    def build(self, options: TdMpc2Options, dims: ModelDims, history: int) -> TdMpc2WorldModel:
        side = dims.frame_shape[0]
        return TdMpc2WorldModel(side, dims.proprio_dim, dims.action_dim, options.latent_dim, options.simnorm_dim,
                                options.channels, options.mlp_dim, options.rho, options.variance_weight,
                                options.variance_target, options.covariance_weight)

    def loss(self, model: TdMpc2WorldModel, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return model.loss(batch["frames"], batch["proprio"], batch["action"])


TDMPC2 = TdMpc2Entry()
