"""Training windows: ``H + 1`` kept frames ``frameskip`` apart, and the actions between them.

A window starting at row ``s`` keeps frames ``s, s + f, ..., s + H f`` and groups the raw actions
``a[s + i f : s + (i + 1) f]`` into one action token per kept frame (``f * a`` numbers, flattened
in time order), as the reference does. Every start whose last kept frame lies in the same
episode is a window; epochs visit every window once (TorchRL's ``SliceSampler`` draws uniformly
per trajectory and has no epoch, which is why this index exists).
"""
from __future__ import annotations

import numpy as np
import torch


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Disjoint (train, val) episode ids, shuffled by ``seed``; at least one of each when possible.

    Examples:
        >>> tr, va = split_episodes(10, 0.2, seed=0)
        >>> len(tr), len(va), set(tr.tolist()) & set(va.tolist())
        (8, 2, set())
    """
    perm = torch.from_numpy(np.random.default_rng(seed).permutation(n_episodes))
    n_val = int(round(n_episodes * val_fraction))
    n_val = min(max(n_val, 1 if n_episodes > 1 else 0), n_episodes - 1)
    return perm[n_val:].sort().values, perm[:n_val].sort().values


class FrameskipWindows:
    """All windows of ``history + 1`` kept frames in the given episodes.

    Args:
        episode_starts: first row of each episode ``(E,)``; episode_len: frames per episode.
        episodes: which episode ids to index; history: H; frameskip: f.

    Examples:
        >>> w = FrameskipWindows(torch.tensor([0, 11]), 11, torch.tensor([0, 1]), history=2, frameskip=5)
        >>> len(w), w.frame_rows(torch.tensor([0])).tolist(), w.action_rows(torch.tensor([0])).shape
        (2, [[0, 5, 10]], torch.Size([1, 2, 5]))
    """

    def __init__(self, episode_starts: torch.Tensor, episode_len: int, episodes: torch.Tensor, history: int, frameskip: int):
        self.history, self.frameskip = history, frameskip
        span = history * frameskip  # rows from first to last kept frame
        per_episode = episode_len - span  # valid starts per episode
        if per_episode <= 0:
            raise ValueError(
                f"episodes of {episode_len} frames are too short for history={history} x frameskip={frameskip} "
                f"(need more than {span} frames); generate longer episodes (`data.steps`)."
            )
        offsets = torch.arange(per_episode)
        self.starts = (episode_starts[episodes][:, None] + offsets[None, :]).reshape(-1)  # (W,)
        self.frame_offsets = torch.arange(history + 1) * frameskip  # (H+1,)
        self.action_offsets = torch.arange(span).view(history, frameskip)  # (H, f)

    def __len__(self) -> int:
        return self.starts.numel()

    def frame_rows(self, starts: torch.Tensor) -> torch.Tensor:
        """Rows of the kept frames ``(B, H + 1)``."""
        return starts[:, None] + self.frame_offsets

    def action_rows(self, starts: torch.Tensor) -> torch.Tensor:
        """Rows of the raw actions grouped per token ``(B, H, f)``."""
        return starts[:, None, None] + self.action_offsets

    def batches(self, batch_size: int, generator: torch.Generator | None = None, shuffle: bool = True):
        """Yield window starts ``(B,)`` covering every window once (the last batch may be short)."""
        order = torch.randperm(len(self), generator=generator) if shuffle else torch.arange(len(self))
        for i in range(0, len(order), batch_size):
            yield self.starts[order[i : i + batch_size]]
