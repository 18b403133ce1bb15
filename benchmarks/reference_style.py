"""The authors' planner costs, on our trained weights: a baseline for ``plan_speed.py``.

DINO-WM's reference planning code spends compute our pipeline avoids. This module reproduces
those costs with the *same parameters* as :class:`~dinowm_rl.models.predictor.CausalFramePredictor`
(nothing is copied: the modules below hold our predictor / world model and read its weights), so a
speed comparison compares equal computations:

* **explicit masked attention**: scores ``q k^T / sqrt(d)`` materialised, the block-causal mask
  applied with ``masked_fill(-inf)``, ``softmax``, ``@ v``; no fused attention kernel;
* **every window slot predicted**: the predictor runs all queries of every layer and the caller
  keeps the last slot (no last-frame-only final layer, no shared history prefix);
* **the start image re-encoded for every sample and iteration**: each rollout a planner starts
  (one per CEM iteration) first encodes the start observation once per candidate.

:class:`ReferenceStyleEnv` is a :class:`~dinowm_rl.DinoWMEnv` that does all three, so any
planner of the registry runs in it unchanged.
"""
from __future__ import annotations

import torch
from torch import nn

from dinowm_rl import DinoWMEnv
from dinowm_rl.models.predictor import CausalFramePredictor


def explicit_attention(attn: nn.Module, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Our ``Attention`` block's output (residual not added) computed the reference way."""
    b, n, _ = x.shape
    q, k, v = (attn._split(t) for t in attn.to_qkv(attn.norm(x)).chunk(3, dim=-1))  # (B, h, N, d)
    dots = torch.matmul(q, k.transpose(-1, -2)) * q.shape[-1] ** -0.5  # (B, h, N, N), materialised
    dots = dots.masked_fill(~mask, float("-inf"))
    out = torch.matmul(dots.softmax(dim=-1), v)  # (B, h, N, d)
    return attn.to_out(out.transpose(1, 2).reshape(b, n, -1))


class ReferencePredictor(nn.Module):
    """:class:`CausalFramePredictor`'s weights, the reference computation (eval mode: no dropout).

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
