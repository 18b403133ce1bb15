"""The frozen-encoder interface every encoder family implements."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EncoderInfo:
    """What identifies an encoder's latents: anything here changes the cache key."""

    name: str
    weights_id: str  # "hub:<url>", "file:<path>@<sha>" or "random:seed=<n>"
    resolution: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    num_patches: int
    emb_dim: int

    @property
    def pretrained(self) -> bool:
        return not self.weights_id.startswith("random")

    def cache_key(self) -> str:
        import hashlib

        text = f"{self.name}|{self.weights_id}|{self.resolution}|{self.mean}|{self.std}"
        return f"{self.name}-{self.resolution}px-" + hashlib.sha256(text.encode()).hexdigest()[:12]


class FrozenEncoder(nn.Module):
    """Maps uint8 frames ``(B, S, S, 3)`` to latents ``(B, num_patches, emb_dim)``; never trained.

    Subclasses implement :meth:`features` on normalised ``(B, 3, R, R)`` input.
    """

    def __init__(self, info: EncoderInfo):
        super().__init__()
        self.info = info
        self.register_buffer("mean", torch.tensor(info.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(info.std).view(1, 3, 1, 1), persistent=False)

    @property
    def num_patches(self) -> int:
        return self.info.num_patches

    @property
    def emb_dim(self) -> int:
        return self.info.emb_dim

    def preprocess(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``(B, S, S, 3)`` -> float ``(B, 3, R, R)`` resized and normalised."""
        x = frames.permute(0, 3, 1, 2).float().div_(255.0)
        r = self.info.resolution
        if x.shape[-1] != r or x.shape[-2] != r:
            x = F.interpolate(x, size=(r, r), mode="bilinear", antialias=True, align_corners=False)
        return (x - self.mean) / self.std

    def features(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    @torch.no_grad()
    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.features(self.preprocess(frames.to(self.mean.device)))

    def train(self, mode: bool = True):
        # Frozen: dropout/drop-path stay off whatever the caller asks.
        return super().train(False)
