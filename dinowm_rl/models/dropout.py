"""Dropout whose CPU masks cost a fifth of ``torch.nn.functional.dropout``'s.

On CPU, torch draws one Bernoulli variate per element; for the quick preset's predictor that
was 45 % of a training step (measured: 0.52 s with dropout 0.1, 0.29 s without, 2 cores). Here a
keep mask is cut from 16-bit slices of torch's own int64 random stream, four elements per draw:
an element is kept when its slice is at or above ``round(p * 65536)``, so the drop probability
is ``p`` to within ``1/131072`` and kept elements are scaled by ``1 / (1 - p_effective)``, which keeps
the expectation exact. Masks follow ``torch.manual_seed`` like torch's own. On other devices
(CUDA, where torch's kernels are fast) the functions call torch's dropout and fused attention.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

#: levels of one 16-bit slice
_LEVELS = 65536


def drop_threshold(p: float) -> int:
    """Slices below this value are dropped: ``round(p * 65536)``.

    Examples:
        >>> drop_threshold(0.1), drop_threshold(0.0)
        (6554, 0)
    """
    return round(p * _LEVELS)


def keep_mask(shape, p: float, device=None) -> torch.Tensor:
    """Boolean mask of ``shape``, each element True with probability ``1 - drop_threshold(p) / 65536``.

    Examples:
        >>> _ = torch.manual_seed(0)
        >>> mask = keep_mask((1000, 100), 0.25)
        >>> round(1 - mask.float().mean().item(), 2)
        0.25
    """
    n = 1
    for size in shape:
        n *= int(size)
    words = torch.empty((n + 3) // 4, dtype=torch.int64, device=device).random_(-(2**63), 2**63 - 1)
    slices = words.view(torch.int16)[:n].view(*shape)  # uniform over [-32768, 32767]
    return slices >= drop_threshold(p) - _LEVELS // 2


def dropout(x: torch.Tensor, p: float, training: bool = True) -> torch.Tensor:
    """Inverted dropout of ``x`` (identity when not ``training`` or ``p == 0``).

    Examples:
        >>> x = torch.ones(4, 5)
        >>> bool((dropout(x, 0.5, training=False) == x).all())
        True
        >>> sorted(set(dropout(x, 0.5).flatten().tolist())) in ([0.0, 2.0], [2.0], [0.0])
        True
    """
    if not training or p == 0:
        return x
    if x.device.type != "cpu":
        return F.dropout(x, p, training=True)
    threshold = drop_threshold(p)
    scale = _LEVELS / (_LEVELS - threshold)
    return x * keep_mask(x.shape, p, x.device).to(x.dtype).mul_(scale)


class Dropout(nn.Dropout):
    """``nn.Dropout`` with the cheap CPU masks of :func:`dropout`; same ``p``, same (empty) state dict.

    Examples:
        >>> layer = Dropout(0.1).eval()
        >>> x = torch.randn(2, 3)
        >>> bool(torch.equal(layer(x), x))
        True
    """

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        return dropout(input, self.p, self.training)


def _needs_grad(*tensors: torch.Tensor) -> bool:
    return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None,
              p: float = 0.0, training: bool = False) -> torch.Tensor:
    """``softmax(q k^T / sqrt(d) masked) v`` with dropout ``p`` on the attention weights in training.

    ``q`` ``(B, h, Nq, d)``, ``k``/``v`` ``(B, h, Nk, d)``, ``mask`` boolean ``(Nq, Nk)`` (True:
    attend) or None. Off CPU this is torch's fused ``scaled_dot_product_attention``. On CPU the
    weights are formed explicitly (two matmuls and a softmax) in two cases where torch's CPU
    kernels are slow, and the fused call is kept otherwise:

    * dropout in training: the weights are dropped with :func:`dropout` (torch's CPU attention
      dropout costs 7x its dropout-free call);
    * bf16 inputs whose gradient is needed (GD planning, bf16 training): forward and backward
      with the fused kernel ran 4.9x / 2.1x / 1.3x slower than the explicit form at 16 / 64 / 196
      patches a frame on 2 CPU cores (``benchmarks/attention_speed.py --backward``), and it was
      44 % of a bf16 GD plan at the anchor. The softmax of this case runs in fp32, as the fused
      kernel's does.

    Examples:
        >>> q = torch.randn(2, 1, 3, 4)
        >>> torch.allclose(attention(q, q, q, None), F.scaled_dot_product_attention(q, q, q), atol=1e-6)
        True
        >>> qb = q.bfloat16().requires_grad_()
        >>> out = attention(qb, qb, qb, None)  # the explicit form, softmax in fp32
        >>> out.dtype, torch.allclose(out.float(), F.scaled_dot_product_attention(q, q, q), atol=0.05)
        (torch.bfloat16, True)
    """
    dropping = training and p > 0
    cpu = q.device.type == "cpu"
    low_precision_grad = q.dtype == torch.bfloat16 and _needs_grad(q, k, v)
    if not cpu or not (dropping or low_precision_grad):
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p if training else 0.0)
    scores = (q @ k.transpose(-2, -1)) * q.shape[-1] ** -0.5
    if mask is not None:
        scores = scores.masked_fill(~mask, float("-inf"))
    weights = scores.float().softmax(dim=-1).to(v.dtype) if low_precision_grad else scores.softmax(dim=-1)
    return dropout(weights, p, training=dropping) @ v
