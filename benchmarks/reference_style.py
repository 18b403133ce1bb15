"""The authors' planning and training costs, on our weights: baselines for ``plan_speed.py`` and
``train_speed.py``.

DINO-WM's reference code spends compute our pipeline avoids. This module reproduces those costs
with the *same parameters* as :class:`~dinowm_rl.models.predictor.CausalFramePredictor` (nothing
is copied: the modules below hold our predictor / world model and read its weights), so a speed
comparison compares equal computations. Planning (``plan_speed.py --reference-style``):

* **explicit masked attention**: scores ``q k^T / sqrt(d)`` materialised, the block-causal mask
  applied with ``masked_fill(-inf)``, ``softmax``, ``@ v``; no fused attention kernel;
* **every window slot predicted**: the predictor runs all queries of every layer and the caller
  keeps the last slot (no last-frame-only final layer, no shared history prefix);
* **the start image re-encoded for every sample and iteration**: each rollout a planner starts
  (one per CEM iteration) first encodes the start observation once per candidate.

:class:`ReferenceStyleEnv` is a :class:`~dinowm_rl.DinoWMEnv` that does all three, so any
planner of the registry runs in it unchanged.

Training (``train_speed.py``'s reference step): the predictor with explicit masked attention
(:func:`reference_predictor`, dropout on the attention weights as the reference has it), and
:class:`AuthorsStyleDecoder`, the reference's image decoder (a VQ-VAE decoder with quantisation
off: 384 channels, 4 residual blocks of 128, two 4x upsampling stages), which the reference trains
in every step on the window's observed *and* predicted latents (``H + 1`` plus ``H`` frames).
"""
from __future__ import annotations

import contextlib
import math

import torch
import torch.nn.functional as F
from torch import nn

from dinowm_rl import DinoWMEnv
from dinowm_rl.models.predictor import CausalFramePredictor


def explicit_attention(attn: nn.Module, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Our ``Attention`` block's output (residual not added) computed the reference way; in train
    mode with dropout on the attention weights, as the reference's ``Attention`` applies it."""
    b, n, _ = x.shape
    q, k, v = (attn._split(t) for t in attn.to_qkv(attn.norm(x)).chunk(3, dim=-1))  # (B, h, N, d)
    dots = torch.matmul(q, k.transpose(-1, -2)) * q.shape[-1] ** -0.5  # (B, h, N, N), materialised
    dots = dots.masked_fill(~mask, float("-inf"))
    weights = F.dropout(dots.softmax(dim=-1), p=attn.dropout, training=attn.training)
    out = torch.matmul(weights, v)  # (B, h, N, d)
    return attn.to_out(out.transpose(1, 2).reshape(b, n, -1))


class ReferencePredictor(nn.Module):
    """:class:`CausalFramePredictor`'s weights, the reference computation (its dropout in train mode).

    Examples:
        >>> net = CausalFramePredictor(dim=8, num_patches=4, num_frames=3, depth=1, heads=2, dim_head=4,
        ...                            mlp_dim=16).eval()
        >>> x = torch.randn(2, 3, 4, 8)
        >>> torch.allclose(ReferencePredictor(net)(x), net(x), atol=1e-5)
        True
    """

    def __init__(self, predictor: CausalFramePredictor):
        super().__init__()
        self.predictor = predictor  # shared, not copied

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """``(B, T, P, D)`` -> predictions for every slot ``(B, T, P, D)``."""
        net = self.predictor
        b, t, p, d = tokens.shape
        n = t * p
        x = tokens.reshape(b, n, d) + net.pos_embedding[:, :n]
        mask = net.mask[:n, :n]
        for attn, ff in net.layers:
            x = x + explicit_attention(attn, x, mask)
            x = x + ff(x)
        return net.norm(x).view(b, t, p, d)


class ReferenceWorldModel(nn.Module):
    """A :class:`~dinowm_rl.DinoWorldModel` whose ``predict_next`` predicts every window slot with
    :class:`ReferencePredictor` and keeps the last (the reference rollout's ``z_pred[:, -1:]``)."""

    def __init__(self, world_model: nn.Module):
        super().__init__()
        self.inner = world_model  # shared, not copied
        self.config = world_model.config
        self.reference_predictor = ReferencePredictor(world_model.predictor)

    def embed_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        return self.inner.embed_proprio(proprio)

    def tokens(self, visual, proprio_emb, action) -> torch.Tensor:
        return self.inner.tokens(visual, proprio_emb, action)

    def predict_next(self, visual, proprio_emb, action) -> tuple[torch.Tensor, torch.Tensor]:
        pred = self.reference_predictor(self.tokens(visual, proprio_emb, action))[:, -1]  # (B, P, D)
        e, pe = self.config.emb_dim, self.config.proprio_emb_dim
        return pred[..., :e], pred[:, 0, e : e + pe]


class ReferenceStyleEnv(DinoWMEnv):
    """``DinoWMEnv`` with the reference planner's costs (module docstring); always fp32.

    Set :attr:`start_pixels` ``(E, S, S, 3)`` (uint8, the newest observation of each of the ``E``
    planned episodes) before planning: every ``rollout`` then first re-encodes it for each of
    its ``N`` candidates and writes the latents into the newest history slot. Without it the env
    behaves like ``DinoWMEnv`` with the reference predictor.
    """

    def __init__(self, world_model, action_low, action_high, encoder: nn.Module | None = None, alpha: float = 1.0,
                 device="cpu"):
        super().__init__(ReferenceWorldModel(world_model), action_low, action_high, alpha=alpha, precision="fp32",
                         device=device)
        self.transition.share_prefix = False
        self.start_encoder = encoder
        self.start_pixels: torch.Tensor | None = None

    def rollout(self, *args, tensordict=None, **kwargs):
        if tensordict is not None and self.start_pixels is not None and self.start_encoder is not None:
            pixels = self.start_pixels  # (E, S, S, 3)
            lead = pixels.shape[:-3]
            batch = tensordict.batch_size  # (E, N) for a planner's candidates
            n = batch.numel() // lead.numel()
            many = pixels.reshape(lead.numel(), 1, *pixels.shape[-3:]).expand(-1, n, *pixels.shape[-3:])
            with torch.no_grad():
                z = self.start_encoder(many.reshape(-1, *pixels.shape[-3:]))  # encoded per candidate
            slot = int(tensordict["history_len"].reshape(-1)[0]) - 1
            visual = tensordict["visual_history"].clone()
            visual[..., slot, :, :] = z.reshape(*batch, *visual.shape[-2:]).to(visual.dtype)
            tensordict.set("visual_history", visual)
        return super().rollout(*args, tensordict=tensordict, **kwargs)


@contextlib.contextmanager
def reference_predictor(world_model: nn.Module):
    """Within the block, ``world_model.predictor`` is a :class:`ReferencePredictor` of itself (the
    same parameters, explicit masked attention); restored on exit.

    Examples:
        >>> from dinowm_rl import DinoWorldModel, WorldModelConfig
        >>> model = DinoWorldModel(WorldModelConfig(emb_dim=8, num_patches=4, history=2, action_dim=2,
        ...                                         proprio_dim=2, depth=1, heads=2, dim_head=4, mlp_dim=16)).eval()
        >>> z, p, a = torch.randn(3, 3, 4, 8), torch.randn(3, 3, 2), torch.randn(3, 3, 2)
        >>> fused = model.loss(z, p, a)["loss"]
        >>> with reference_predictor(model):
        ...     explicit = model.loss(z, p, a)["loss"]
        >>> torch.allclose(fused, explicit, atol=1e-5)
        True
    """
    predictor = world_model.predictor
    world_model.predictor = ReferencePredictor(predictor)
    try:
        yield world_model
    finally:
        world_model.predictor = predictor


class _ResidualBlock(nn.Module):
    """ReLU, 3x3 conv to ``hidden``, ReLU, 1x1 conv back, plus the input (the reference's ``ResBlock``)."""

    def __init__(self, channels: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.ReLU(), nn.Conv2d(channels, hidden, 3, padding=1), nn.ReLU(),
                                 nn.Conv2d(hidden, channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


def _upsampling_stage(in_channels: int, out_channels: int, channels: int, blocks: int, hidden: int) -> nn.Sequential:
    """3x3 conv to ``channels``, ``blocks`` residual blocks, then two stride-2 transposed convs: 4x the side."""
    return nn.Sequential(
        nn.Conv2d(in_channels, channels, 3, padding=1),
        *(_ResidualBlock(channels, hidden) for _ in range(blocks)),
        nn.ReLU(),
        nn.ConvTranspose2d(channels, channels // 2, 4, stride=2, padding=1),
        nn.ReLU(),
        nn.ConvTranspose2d(channels // 2, out_channels, 4, stride=2, padding=1),
    )


class AuthorsStyleDecoder(nn.Module):
    """The reference's image decoder at its published size: patch latents ``(N, P, E)`` on a square
    grid of side ``s`` -> images ``(N, 3, 16 s, 16 s)`` (224 px from DINOv2's 14 x 14 patches).

    Two upsampling stages (``E -> E`` channels, then ``E -> 3``), each a 3x3 conv to ``channels``,
    ``blocks`` residual blocks of ``hidden`` channels and two stride-2 transposed convs; no output
    activation (the reference regresses images normalised to [-1, 1]). Its cost, not its outputs,
    is what ``train_speed.py`` needs.

    Examples:
        >>> dec = AuthorsStyleDecoder(emb_dim=8, channels=8, blocks=1, hidden=4)
        >>> dec(torch.randn(2, 4, 8)).shape
        torch.Size([2, 3, 32, 32])
    """

    upsampling = 16

    def __init__(self, emb_dim: int, channels: int = 384, blocks: int = 4, hidden: int = 128):
        super().__init__()
        self.upsample = _upsampling_stage(emb_dim, emb_dim, channels, blocks, hidden)
        self.to_image = _upsampling_stage(emb_dim, 3, channels, blocks, hidden)

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        n, p, e = latents.shape
        side = math.isqrt(p)
        if side * side != p:
            raise ValueError(f"AuthorsStyleDecoder needs a square patch grid, got {p} patches")
        x = latents.transpose(1, 2).reshape(n, e, side, side)
        return self.to_image(self.upsample(x))
