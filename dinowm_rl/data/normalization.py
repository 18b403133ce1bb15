"""Per-dimension mean/std normalisation of raw actions and proprio, fitted on training episodes."""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Normalizer:
    """``(x - mean) / std`` per feature; saved as plain lists inside checkpoints.

    Examples:
        >>> n = Normalizer.fit(torch.tensor([[0.0], [2.0]]))
        >>> n.normalize(torch.tensor([2.0]))
        tensor([0.7071])
    """

    mean: torch.Tensor
    std: torch.Tensor

    @classmethod
    def fit(cls, x: torch.Tensor, eps: float = 1e-6) -> "Normalizer":
        x = x.double().reshape(-1, x.shape[-1])
        return cls(x.mean(0).float(), x.std(0).clamp_min(eps).float())

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean.to(x)) / self.std.to(x)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std.to(x) + self.mean.to(x)

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        return cls(torch.tensor(d["mean"], dtype=torch.float32), torch.tensor(d["std"], dtype=torch.float32))
