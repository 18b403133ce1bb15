"""ViT predictor over patch tokens with a frame-level causal mask (DINO-WM, Sec. 3.2).

Tokens of frame ``t`` attend to every token of frames ``<= t``; no patchify, learned absolute
position embedding over ``num_frames * num_patches`` slots, pre-LN blocks, fused attention
(dropout with cheap CPU masks: :mod:`dinowm_rl.models.dropout`). Frames of at least
:data:`FRAMEWISE_MIN_PATCHES` patches get their attention frame by frame
(:func:`frame_causal_attention`): no mask, and none of the masked blocks' work.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dinowm_rl.models.dropout import Dropout, attention


def frame_causal_mask(num_frames: int, num_patches: int, device=None) -> torch.Tensor:
    """Boolean ``(T*P, T*P)`` mask, True where a query token may attend to a key token.

    Examples:
        >>> frame_causal_mask(2, 1)
        tensor([[ True, False],
                [ True,  True]])
    """
    frame = torch.arange(num_frames * num_patches, device=device) // num_patches
    return frame[:, None] >= frame[None, :]


#: frames of at least this many patches get :func:`frame_causal_attention` in
#: :meth:`CausalFramePredictor.forward` and :meth:`~CausalFramePredictor.forward_shared_prefix`;
#: smaller frames keep one masked call, which is cheaper for them. ``benchmarks/attention_speed.py``
#: on 2 CPU cores (3 frames, 16 heads; two runs), speed of frame by frame over the masked call,
#: inference / training: 0.77x / 0.31x at 1 patch, 0.89x / 0.67x at 16, 1.12x / 0.96x at 25,
#: 1.10x / 1.10x at 36, 1.21x / 2.17x at 64 and 1.34x / 2.03x at 196.
FRAMEWISE_MIN_PATCHES = 32


def framewise_patches(patches: int, causal: bool = True) -> int:
    """``patches`` where the predictor's attention goes frame by frame (causal, at least
    :data:`FRAMEWISE_MIN_PATCHES` a frame), else 0: one masked call.

    Examples:
        >>> framewise_patches(64), framewise_patches(16), framewise_patches(64, causal=False)
        (64, 0, 0)
    """
    return patches if causal and patches >= FRAMEWISE_MIN_PATCHES else 0


def frame_causal_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, patches: int, p: float = 0.0,
                           training: bool = False, kernel=attention) -> torch.Tensor:
    """Attention under :func:`frame_causal_mask`, computed frame by frame.

    The queries of frame ``t`` attend, unmasked, to the keys of frames ``<= t``: the same result as
    one call masked with ``frame_causal_mask(T, patches)`` (up to rounding), without the masked
    blocks' work (a third of the scores at ``T = 3``) and, on GPUs, with the flash kernel that a
    mask rules out. ``q`` ``(B, h, Tq * patches, d)`` are the queries of the *last* ``Tq`` frames of
    the ``Tk >= Tq`` frames of ``k``, ``v`` ``(B, h, Tk * patches, d)`` (``Tq = Tk`` in a window's
    own attention; fewer when earlier frames' keys come from a shared prefix). Dropout ``p`` on the
    attention weights in training. ``kernel(q, k, v, mask, p=, training=)`` computes each frame's
    attention: :func:`~dinowm_rl.models.dropout.attention` unless a benchmark passes another.

    Examples:
        >>> q, k, v = torch.randn(3, 2, 2, 6, 4).unbind(0)
        >>> masked = F.scaled_dot_product_attention(q, k, v, attn_mask=frame_causal_mask(3, 2))
        >>> torch.allclose(frame_causal_attention(q, k, v, patches=2), masked, atol=1e-6)
        True
        >>> torch.allclose(frame_causal_attention(q[..., 2:, :], k, v, patches=2), masked[..., 2:, :], atol=1e-6)
        True
    """
    nq, nk = q.shape[-2], k.shape[-2]
    if nq % patches or nk % patches or nk < nq:
        raise ValueError(f"frame_causal_attention needs whole frames of {patches} patches, the queries' the last of "
                         f"the keys', got {nq} queries and {nk} keys")
    first = nk - nq  # keys before the first query's frame
    return torch.cat([kernel(q[..., s : s + patches, :], k[..., : first + s + patches, :],
                             v[..., : first + s + patches, :], None, p=p, training=training)
                      for s in range(0, nq, patches)], dim=-2)


def predictor_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None,
                        frame_patches: int, p: float = 0.0, training: bool = False, kernel=attention) -> torch.Tensor:
    """One call masked with ``mask``, or frame by frame (:func:`frame_causal_attention`) when
    ``frame_patches > 0`` (:func:`framewise_patches`): the one place the two ways of the predictor's
    attention are chosen between. ``kernel`` as in :func:`frame_causal_attention`."""
    if frame_patches:
        return frame_causal_attention(q, k, v, frame_patches, p=p, training=training, kernel=kernel)
    return kernel(q, k, v, mask, p=p, training=training)


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        inner = heads * dim_head
        self.norm = nn.LayerNorm(dim)
        self.to_qkv = nn.Linear(dim, inner * 3, bias=False)
        self.to_out = nn.Sequential(nn.Linear(inner, dim), Dropout(dropout))

    def _split(self, t: torch.Tensor) -> torch.Tensor:  # (B, N, h*d) -> (B, h, N, d)
        b, n, _ = t.shape
        return t.view(b, n, self.heads, -1).transpose(1, 2)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None, query_last: int = 0,
                frame_patches: int = 0) -> torch.Tensor:
        """``query_last > 0`` computes outputs only for the last ``query_last`` tokens;
        ``frame_patches > 0`` computes the frame-causal attention frame by frame
        (:func:`frame_causal_attention`; ``mask`` is then not read)."""
        h = self.norm(x)
        if query_last:
            w_q, w_kv = self.to_qkv.weight.split([self.to_qkv.out_features // 3, 2 * self.to_qkv.out_features // 3])
            q = F.linear(h[:, -query_last:], w_q)
            k, v = F.linear(h, w_kv).chunk(2, dim=-1)
        else:
            q, k, v = self.to_qkv(h).chunk(3, dim=-1)
        out = predictor_attention(self._split(q), self._split(k), self._split(v), mask,
                                  0 if query_last else frame_patches, p=self.dropout, training=self.training)
        b, _, n, _ = out.shape
        return self.to_out(out.transpose(1, 2).reshape(b, n, -1))


class FeedForward(nn.Module):
    def __init__(self, dim: int, hidden: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(dim), nn.Linear(dim, hidden), nn.GELU(), Dropout(dropout),
            nn.Linear(hidden, dim), Dropout(dropout),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class CausalFramePredictor(nn.Module):
    """Predicts the next frame's tokens for every frame slot of a history window.

    Args:
        dim: token width (visual + proprio + action embedding dims, 404 in the paper).
        num_patches: patches per frame.
        num_frames: history length H (slots of the position embedding).

    Examples:
        >>> net = CausalFramePredictor(dim=8, num_patches=4, num_frames=3, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> net(torch.randn(5, 3, 4, 8)).shape
        torch.Size([5, 3, 4, 8])
    """

    def __init__(
        self, dim: int, num_patches: int, num_frames: int, depth: int = 6, heads: int = 16,
        dim_head: int = 64, mlp_dim: int = 2048, dropout: float = 0.1, emb_dropout: float = 0.0,
        causal: bool = True,
    ):
        super().__init__()
        self.num_patches, self.num_frames, self.causal = num_patches, num_frames, causal
        self.pos_embedding = nn.Parameter(torch.randn(1, num_frames * num_patches, dim))
        self.emb_dropout = Dropout(emb_dropout)
        self.layers = nn.ModuleList(
            nn.ModuleList([Attention(dim, heads, dim_head, dropout), FeedForward(dim, mlp_dim, dropout)])
            for _ in range(depth)
        )
        self.norm = nn.LayerNorm(dim)
        # causal=False (the paper's mask ablation): every token attends to every token of the window
        mask = frame_causal_mask(num_frames, num_patches)
        self.register_buffer("mask", mask if causal else torch.ones_like(mask), persistent=False)

    def forward(self, tokens: torch.Tensor, last_frame_only: bool = False) -> torch.Tensor:
        """``tokens`` ``(B, T, P, D)`` with ``T <= num_frames`` -> predictions ``(B, T, P, D)``.

        ``last_frame_only=True`` returns ``(B, 1, P, D)``, the last slot's prediction, skipping the
        final layer's queries for earlier slots (which the causal mask makes irrelevant to it).
        """
        b, t, p, d = tokens.shape
        if t > self.num_frames or p != self.num_patches:
            raise ValueError(
                f"predictor built for <= {self.num_frames} frames of {self.num_patches} patches, got {t} x {p}"
            )
        n = t * p
        x = self.emb_dropout(tokens.reshape(b, n, d) + self.pos_embedding[:, :n])
        mask = self.mask[:n, :n]
        framewise = framewise_patches(p, self.causal)
        last = len(self.layers) - 1
        for i, (attn, ff) in enumerate(self.layers):
            if last_frame_only and i == last:
                # The last frame attends to all frames: no mask needed for its queries.
                x = x[:, -p:] + attn(x, None, query_last=p)
            else:
                x = x + attn(x, mask, frame_patches=framewise)
            x = x + ff(x)
        x = self.norm(x)
        return x.view(b, -1, p, d)

    def forward_shared_prefix(self, prefix: torch.Tensor, suffix: torch.Tensor) -> torch.Tensor:
        """The last slot's prediction when ``N`` sequences share their first ``s`` frames.

        ``prefix`` ``(B, s, P, D)`` is computed once per group and its keys/values reused by the
        ``N`` continuations ``suffix`` ``(B, N, u, P, D)``; equal to ``forward(cat(prefix, suffix),
        last_frame_only=True)`` for each continuation (the causal mask makes the prefix's hidden
        states independent of what follows). Returns ``(B, N, P, D)``.
        """
        if not self.causal:
            raise ValueError("forward_shared_prefix needs the causal mask: without it the shared frames' "
                             "hidden states depend on the frames that follow")
        b, s, p, d = prefix.shape
        n, u = suffix.shape[1], suffix.shape[2]
        if s + u > self.num_frames or p != self.num_patches:
            raise ValueError(f"predictor built for <= {self.num_frames} frames of {self.num_patches} patches")
        xp = prefix.reshape(b, s * p, d) + self.pos_embedding[:, : s * p]
        xs = suffix.reshape(b * n, u * p, d) + self.pos_embedding[:, s * p : (s + u) * p]
        mask_p = self.mask[: s * p, : s * p]
        mask_s = self.mask[s * p : (s + u) * p, : (s + u) * p]
        framewise = framewise_patches(p, self.causal)
        last = len(self.layers) - 1
        for i, (attn, ff) in enumerate(self.layers):
            qp, kp, vp = (attn._split(t) for t in attn.to_qkv(attn.norm(xp)).chunk(3, dim=-1))
            qs, ks, vs = (attn._split(t) for t in attn.to_qkv(attn.norm(xs)).chunk(3, dim=-1))
            k = torch.cat([kp.repeat_interleave(n, dim=0), ks], dim=2)
            v = torch.cat([vp.repeat_interleave(n, dim=0), vs], dim=2)
            if i == last:  # only the last frame's queries matter; they attend to everything
                out = attention(qs[:, :, -p:], k, v, None)
                xs = xs[:, -p:] + attn.to_out(out.transpose(1, 2).reshape(b * n, p, -1))
                xs = xs + ff(xs)
                break
            out = predictor_attention(qs, k, v, mask_s, framewise)
            xs = xs + attn.to_out(out.transpose(1, 2).reshape(b * n, u * p, -1))
            xs = xs + ff(xs)
            out = predictor_attention(qp, kp, vp, mask_p, framewise)
            xp = xp + attn.to_out(out.transpose(1, 2).reshape(b, s * p, -1))
            xp = xp + ff(xp)
        return self.norm(xs).view(b, n, p, d)
