"""The chamfer distance between point sets: the figure the paper reports for Rope and Granular.

DINO-WM scores its deformable envs by the chamfer distance between the goal's and the final
state's particles (the authors' ``chamfer_distance`` in ``env/deformable_env/FlexEnvWrapper.py``):
for each point the distance to the nearest point of the other set, averaged over each set, and
the two averages **added** (un-squared Euclidean distances). We keep that definition, so a state
shifted rigidly by ``d`` (less than the sets' spacing) scores about ``2 d``.
"""
from __future__ import annotations

import numpy as np

from dinowm_rl.envs.base import to_numpy

#: Batches of more point-set pairs than this are measured in chunks (bounds the (B, N, M) buffer).
CHUNK_PAIRS = 64


def chamfer_distance(points_a, points_b) -> np.ndarray:
    """Symmetric chamfer distance between point sets ``(..., N, D)`` and ``(..., M, D)``.

    ``mean_i min_j |a_i - b_j| + mean_j min_i |a_i - b_j|``, over broadcast leading dims; the sets
    may differ in size (``N != M``). Returns float64 of the broadcast batch shape (0-d for two sets).

    Examples:
        >>> a = np.array([[0.0, 0.0], [1.0, 0.0]])
        >>> float(chamfer_distance(a, a + [0.0, 0.1]))  # every point 0.1 from its partner, both ways
        0.2
        >>> float(chamfer_distance(a, a[:1]))  # (0 + 1) / 2 one way, 0 the other
        0.5
        >>> chamfer_distance(np.stack([a, a + 0.3]), a).shape  # a batch against one set
        (2,)
    """
    a, b = to_numpy(points_a), to_numpy(points_b)
    if a.ndim < 2 or b.ndim < 2 or a.shape[-1] != b.shape[-1]:
        raise ValueError(f"chamfer_distance needs point sets (..., N, D) and (..., M, D), got {a.shape} and {b.shape}")
    if a.shape[-2] == 0 or b.shape[-2] == 0:
        raise ValueError(f"chamfer_distance needs non-empty point sets, got {a.shape} and {b.shape}")
    batch = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, (*batch, *a.shape[-2:])).reshape(-1, *a.shape[-2:])  # (B, N, D)
    b = np.broadcast_to(b, (*batch, *b.shape[-2:])).reshape(-1, *b.shape[-2:])  # (B, M, D)
    out = np.empty(len(a))
    for lo in range(0, len(a), CHUNK_PAIRS):
        ca, cb = a[lo:lo + CHUNK_PAIRS], b[lo:lo + CHUNK_PAIRS]
        squared = np.zeros((len(ca), ca.shape[1], cb.shape[1]))  # (b, N, M)
        for k in range(ca.shape[-1]):  # one coordinate at a time: no (b, N, M, D) buffer
            squared += (ca[:, :, None, k] - cb[:, None, :, k]) ** 2
        dist = np.sqrt(squared)
        out[lo:lo + CHUNK_PAIRS] = dist.min(axis=2).mean(axis=1) + dist.min(axis=1).mean(axis=1)
    return out.reshape(batch)
