"""The `MODELS` entry ``dreamerv3``: a DreamerV3-style RSSM world model as a baseline.

Built from TorchRL's DreamerV3 pieces (``torchrl.modules.models.model_based``):
``DreamerV3ImageEncoder`` and ``DreamerV3ImageDecoder`` (RMS-normalised conv stacks),
``RSSMPriorV3`` (GRU belief + categorical prior) and ``RSSMPosteriorV3`` (categorical posterior
from the belief and the observation embedding), and ``torchrl.objectives.categorical_kl_terms``
(DreamerV3's dynamics and representation KL terms, free nats on the KL summed over the
categoricals, 1 % uniform mix). Trained reward-free on the same windows, with DreamerV3's loss
scales: the squared reconstruction error of every frame from ``[stochastic state, belief]``,
summed over its pixels, plus ``0.5 * dynamics + 0.1 * representation`` KL.

The sums are DreamerV3's. An earlier version of this module took the per-pixel *mean* of the
reconstruction error, which weighs it 3 x 64 x 64 = 12 288 times less against the KL than
DreamerV3 does at 64 px, and floored each categorical's KL separately
(``categorical_kl_balanced``), which leaves the prior without gradient while every categorical
sits below the floor (docs/configs.md, ``model=dreamerv3``).

What had to be added, and why: TorchRL's ``DreamerV3ModelLoss`` expects a reward head and its
own key layout around a collector's tensordicts; here there is no reward, so the two loss terms
are assembled in :meth:`DreamerV3WorldModel.loss` (a few lines), and the proprio is appended to
the image embedding (the posterior sees it; the decoder reconstructs only pixels). Planning
needs a deterministic imagination: the prior's most likely class per categorical (one-hot
argmax) is fed back instead of a sample. The planning cost is the mean squared difference
between the predicted prior's class probabilities and the goal image's posterior probabilities
(the goal encoded from an empty belief), ``eval.planning_cost=final``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.modules.models.model_based import (DreamerV3ImageDecoder, DreamerV3ImageEncoder, RSSMPosteriorV3,
                                                RSSMPriorV3)
from torchrl.objectives.dreamer_v3 import categorical_kl_terms

from dinowm_rl.config import NON_NEGATIVE, POSITIVE, Checked, check_that
from dinowm_rl.errors import ConfigError
from dinowm_rl.models.latent_goal_env import LatentGoalEntry, LatentGoalEnv
from dinowm_rl.models.registry import ModelDims


@dataclass
class DreamerV3Options(Checked):
    """`model=dreamerv3` options (a small DreamerV3: fits a 2-core CPU at the quick preset)."""

    _prefix = "model"
    depth: int = field(default=16, metadata=POSITIVE)  # conv base width: stage i has depth * (i + 1) channels
    stages: int = field(default=4, metadata=POSITIVE)  # stride-2 conv stages; frames divisible by 2 ** stages
    rnn_hidden_dim: int = field(default=256, metadata=POSITIVE)  # GRU belief
    hidden_dim: int = field(default=256, metadata=POSITIVE)  # prior / posterior MLP width
    categoricals: int = field(default=16, metadata=POSITIVE)  # stochastic state: categoricals x classes
    classes: int = field(default=16, metadata=POSITIVE)
    kl_dynamics: float = field(default=0.5, metadata=NON_NEGATIVE)  # weight of KL(sg(posterior) || prior)
    kl_representation: float = field(default=0.1, metadata=NON_NEGATIVE)  # weight of KL(posterior || sg(prior))
    free_nats: float = field(default=1.0, metadata=NON_NEGATIVE)  # floor of the KL summed over the categoricals
    unimix: float = field(default=0.01, metadata=check_that(lambda v: 0 <= v < 1, "in [0, 1)"))  # uniform mix


def check_frame_size(stages: int, frame_size: int) -> None:
    """The conv stacks halve the frame ``stages`` times: it must divide by ``2 ** stages``."""
    if frame_size % (2**stages):
        raise ConfigError(f"model=dreamerv3 with model.stages={stages} needs frames divisible by {2 ** stages}, "
                          f"got env.render_size={frame_size}; change model.stages or env.render_size.")


class DreamerV3WorldModel(nn.Module):
    """Encoder, RSSM prior/posterior and decoder from TorchRL (see the module doc).

    Examples:
        >>> wm = DreamerV3WorldModel(frame_size=16, proprio_dim=2, action_dim=3, depth=4, stages=2,
        ...                          rnn_hidden_dim=8, hidden_dim=8, categoricals=2, classes=3)
        >>> out = wm.loss(torch.zeros(2, 3, 16, 16, 3, dtype=torch.uint8), torch.zeros(2, 3, 2), torch.zeros(2, 2, 3))
        >>> sorted(out)
        ['kl_dynamics', 'kl_loss', 'kl_representation', 'loss', 'reconstruction_loss']
    """

    def __init__(self, frame_size: int, proprio_dim: int, action_dim: int, depth: int = 16, stages: int = 4,
                 rnn_hidden_dim: int = 256, hidden_dim: int = 256, categoricals: int = 16, classes: int = 16,
                 kl_dynamics: float = 0.5, kl_representation: float = 0.1, free_nats: float = 1.0,
                 unimix: float = 0.01):
        super().__init__()
        check_frame_size(stages, frame_size)
        self.dims = dict(frame_size=frame_size, proprio_dim=proprio_dim, action_dim=action_dim, depth=depth,
                         stages=stages, rnn_hidden_dim=rnn_hidden_dim, hidden_dim=hidden_dim,
                         categoricals=categoricals, classes=classes, kl_dynamics=kl_dynamics,
                         kl_representation=kl_representation, free_nats=free_nats, unimix=unimix)
        mults = tuple(range(1, stages + 1))
        self.encoder = DreamerV3ImageEncoder(depth=depth, mults=mults)
        with torch.no_grad():
            embed = self.encoder(torch.zeros(1, 3, frame_size, frame_size)).shape[-1]
        self.stoch = categoricals * classes
        self.categoricals, self.classes = categoricals, classes
        self.prior = RSSMPriorV3(hidden_dim=hidden_dim, rnn_hidden_dim=rnn_hidden_dim, num_categoricals=categoricals,
                                 num_classes=classes, action_dim=action_dim, unimix=unimix)
        self.posterior = RSSMPosteriorV3(hidden_dim=hidden_dim, num_categoricals=categoricals, num_classes=classes,
                                         rnn_hidden_dim=rnn_hidden_dim, obs_embed_dim=embed + proprio_dim,
                                         unimix=unimix)
        self.decoder = DreamerV3ImageDecoder(self.stoch + rnn_hidden_dim, (3, frame_size, frame_size), depth=depth,
                                             mults=mults, num_blocks=1)
        self.rnn_hidden_dim = rnn_hidden_dim
        self.kl_dynamics, self.kl_representation, self.free_nats, self.unimix = (kl_dynamics, kl_representation,
                                                                                 free_nats, unimix)

    def embed(self, pixels: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """``(..., S, S, 3)`` uint8 frames and normalised proprio -> observation embeddings."""
        image = pixels.movedim(-1, -3)  # (..., 3, S, S), uint8: the encoder scales it
        return torch.cat([self.encoder(image), proprio.to(torch.float32)], -1)

    def initial(self, batch_shape, device) -> tuple[torch.Tensor, torch.Tensor]:
        """Empty stochastic state and belief."""
        return (torch.zeros(*batch_shape, self.stoch, device=device),
                torch.zeros(*batch_shape, self.rnn_hidden_dim, device=device))

    def one_hot_mode(self, logits: torch.Tensor) -> torch.Tensor:
        """``(..., categoricals, classes)`` logits -> the most likely classes, one-hot, flat."""
        return F.one_hot(logits.argmax(-1), self.classes).to(logits.dtype).flatten(-2)

    def probabilities(self, logits: torch.Tensor) -> torch.Tensor:
        return logits.softmax(-1).flatten(-2)

    def loss(self, pixels: torch.Tensor, proprio: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """DreamerV3's reward-free loss over a window ``(B, H+1, ...)`` with ``H`` action tokens.

        ``reconstruction_loss`` is the squared error summed over a frame's pixels (in [0, 1]) and
        averaged over frames; ``kl_loss`` is ``kl_dynamics * dynamics + kl_representation *
        representation``, each KL summed over the categoricals, floored at ``free_nats`` and
        averaged over frames.
        """
        b, t = pixels.shape[:2]
        embeddings = self.embed(pixels, proprio)  # (B, H+1, e)
        state, belief = self.initial((b,), pixels.device)
        actions = torch.cat([torch.zeros_like(action[:, :1]), action], 1)  # no action before the first frame
        features, priors, posteriors = [], [], []
        for i in range(t):
            prior_logits, _, belief = self.prior(state, belief, actions[:, i])
            posterior_logits, state = self.posterior(belief, embeddings[:, i])
            priors.append(prior_logits)
            posteriors.append(posterior_logits)
            features.append(torch.cat([state, belief], -1))
        dynamics, representation = categorical_kl_terms(torch.stack(posteriors, 1), torch.stack(priors, 1),
                                                        self.free_nats, self.unimix)
        kl = self.kl_dynamics * dynamics + self.kl_representation * representation
        decoded = self.decoder(torch.stack(features, 1))  # (B, H+1, 3, S, S)
        target = pixels.movedim(-1, -3).float() / 255.0
        reconstruction = (decoded - target).pow(2).sum((-3, -2, -1)).mean()
        return {"loss": reconstruction + kl, "reconstruction_loss": reconstruction.detach(), "kl_loss": kl.detach(),
                "kl_dynamics": dynamics.detach(), "kl_representation": representation.detach()}


class DreamerV3Env(LatentGoalEnv):
    """The DreamerV3-style model as a TorchRL env: state ``belief`` (R,), ``stoch`` (one-hot, C*K),
    ``goal_probs`` (C*K) and ``goal_distance`` (1,); a step runs the prior with the action and keeps
    its most likely classes; reward = decrease of the goal distance.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> wm = DreamerV3WorldModel(frame_size=16, proprio_dim=2, action_dim=3, depth=4, stages=2,
        ...                          rnn_hidden_dim=8, hidden_dim=8, categoricals=2, classes=3)
        >>> check_env_specs(DreamerV3Env(wm, observer=None, low=-torch.ones(3), high=torch.ones(3)))
    """

    def __init__(self, model: DreamerV3WorldModel, observer, low: torch.Tensor, high: torch.Tensor, device="cpu"):
        class Step(nn.Module):
            def forward(self, stoch, belief, a, goal, d):
                lead = stoch.shape[:-1]  # the GRU cell takes one batch dim: flatten (episodes, candidates)
                logits, _, belief = model.prior(stoch.reshape(-1, stoch.shape[-1]), belief.reshape(-1, belief.shape[-1]),
                                                a.reshape(-1, a.shape[-1]))
                logits, belief = logits.view(*lead, *logits.shape[-2:]), belief.view(*lead, -1)
                d_new = (model.probabilities(logits) - goal).pow(2).mean(-1, keepdim=True)
                return model.one_hot_mode(logits), belief, d - d_new, d_new

        spec = Composite(stoch=Unbounded((model.stoch,)), belief=Unbounded((model.rnn_hidden_dim,)),
                         goal_probs=Unbounded((model.stoch,)), goal_distance=Unbounded((1,)), shape=())
        super().__init__(Step(), ["stoch", "belief", "action", "goal_probs", "goal_distance"],
                         ["stoch", "belief", "reward", "goal_distance"], spec, observer, low, high, device)
        self.model = model

    @torch.no_grad()
    def _posterior(self, obs, stoch, belief, action) -> tuple[torch.Tensor, torch.Tensor]:
        """One filtering step on a real observation: posterior logits and the new belief."""
        pixels, proprio = self.observer(obs["pixels"], obs["proprio"])
        _, _, belief = self.model.prior(stoch, belief, action)
        logits, _ = self.model.posterior(belief, self.model.embed(pixels.to(self.device), proprio))
        return logits, belief

    @torch.no_grad()
    def initial_state(self, observations, goal) -> TensorDict:
        """Filter the first observation (and, separately, the goal image) from an empty state."""
        n = observations["pixels"].shape[0]
        stoch, belief = self.model.initial((n,), self.device)
        no_action = torch.zeros(n, self.action_spec.shape[-1], device=self.device)
        logits, belief = self._posterior(observations, stoch, belief, no_action)
        goal_logits, _ = self._posterior(goal, stoch, torch.zeros_like(belief), no_action)
        goal_probs = self.model.probabilities(goal_logits)
        probs = self.model.probabilities(logits)
        return TensorDict({"stoch": self.model.one_hot_mode(logits), "belief": belief, "goal_probs": goal_probs,
                           "goal_distance": (probs - goal_probs).pow(2).mean(-1, keepdim=True)}, batch_size=[n])

    @torch.no_grad()
    def observe(self, state, action, observations) -> TensorDict:
        """Filter the real observation after the executed ``action``."""
        logits, belief = self._posterior(observations, state["stoch"], state["belief"], action.to(self.device))
        probs = self.model.probabilities(logits)
        return state.clone().update({"stoch": self.model.one_hot_mode(logits), "belief": belief,
                                     "goal_distance": (probs - state["goal_probs"]).pow(2).mean(-1, keepdim=True)})

class DreamerV3Entry(LatentGoalEntry):
    """Builds, trains and plans with :class:`DreamerV3WorldModel` (pixel inputs).

    Examples:
        >>> from dinowm_rl.models.registry import MODELS, ModelDims
        >>> entry = MODELS.get("dreamerv3")
        >>> model = entry.build(entry.options(depth=4, stages=2, rnn_hidden_dim=8, hidden_dim=8, categoricals=2,
        ...                                   classes=3), ModelDims(frame_shape=(16, 16, 3), action_dim=3,
        ...                                                         proprio_dim=2), history=2)
        >>> entry.from_config(entry.config_of(model)).dims == model.dims
        True
    """

    name = "dreamerv3"
    options = DreamerV3Options
    module_class = DreamerV3WorldModel
    env_class = DreamerV3Env

    def build(self, options: DreamerV3Options, dims: ModelDims, history: int) -> DreamerV3WorldModel:
        return DreamerV3WorldModel(dims.frame_shape[0], dims.proprio_dim, dims.action_dim, options.depth,
                                   options.stages, options.rnn_hidden_dim, options.hidden_dim, options.categoricals,
                                   options.classes, options.kl_dynamics, options.kl_representation,
                                   options.free_nats, options.unimix)

    def from_config(self, config: dict) -> DreamerV3WorldModel:
        stale = sorted({"kl_alpha", "free_bits"} & set(config))
        if stale:
            raise ConfigError(f"this dreamerv3 checkpoint's world_model_config has {stale}: it was trained with the "
                              "earlier loss (per-pixel-mean reconstruction, free bits per categorical; "
                              "docs/configs.md, model=dreamerv3). Retrain it; its settings cannot be carried over.")
        return super().from_config(config)

    def check_frames(self, options: DreamerV3Options, frame_size: int) -> None:
        check_frame_size(options.stages, frame_size)

    def loss(self, model: DreamerV3WorldModel, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return model.loss(batch["frames"], batch["proprio"], batch["action"])


DREAMERV3 = DreamerV3Entry()
