"""Per-dimension mean/std normalisation, fitted on training episodes: of raw actions and proprio,
and (``model.latent_norm=standardize`` or ``scale``) of the encoder's frame latents."""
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


class StandardizedLatents:
    """A latent source (:class:`~dinowm_rl.data.latent_cache.LatentCache` or on-the-fly encoding)
    read through a per-feature :class:`Normalizer` of its ``E`` feature dims, shared by every patch.

    ``model.latent_norm=standardize`` trains, decodes and plans on these: every feature dim has
    zero mean and unit variance over the training frames, so the part of a latent that changes
    between frames is not drowned by the part that never does (an untrained encoder's features are
    mostly constant offsets). ``model.latent_norm=scale`` removes the per-feature mean and divides
    every feature by one shared scale (the root mean per-feature variance), so distances keep their
    geometry and only change units: a typical latent change is then O(1) for every encoder, and
    ``env.alpha`` weighs the proprio term against it alike. Same interface as the source: ``[rows]``
    and ``shape``.

    Examples:
        >>> source = torch.tensor([[[1.0, 10.0]], [[3.0, 10.0]]])  # (N=2, P=1, E=2)
        >>> z = StandardizedLatents(source, fit_latent_normalizer(source, torch.arange(2)))
        >>> z[torch.tensor([0, 1])][:, 0, 0]
        tensor([-0.7071,  0.7071])
    """

    def __init__(self, latents, normalizer: Normalizer):
        self.latents, self.normalizer = latents, normalizer

    def __getitem__(self, rows: torch.Tensor) -> torch.Tensor:
        return self.normalizer.normalize(self.latents[rows])

    @property
    def shape(self) -> torch.Size:
        return self.latents.shape


def fit_latent_normalizer(latents, rows: torch.Tensor, max_frames: int = 4096, batch: int = 512,
                          shared_scale: bool = False) -> Normalizer:
    """Per-feature mean/std of ``latents[rows]`` ``(n, P, E)`` over frames and patches; at most
    ``max_frames`` rows, evenly spaced (deterministic), read ``batch`` at a time. Each std is at least
    1 % of the mean std over features. ``shared_scale``: every feature gets the same std, the root of
    the mean per-feature variance (``model.latent_norm=scale``).

    Examples:
        >>> source = torch.tensor([[[0.0, 0.0]], [[2.0, 4.0]]])  # per-feature variances 2 and 8
        >>> fit_latent_normalizer(source, torch.arange(2), shared_scale=True).std
        tensor([2.2361, 2.2361])
    """
    rows = rows.reshape(-1)
    if len(rows) > max_frames:
        rows = rows[torch.linspace(0, len(rows) - 1, max_frames).long()]
    total = total_sq = None
    count = 0
    for chunk in rows.split(batch):
        x = latents[chunk].double().reshape(-1, latents.shape[-1])
        total = x.sum(0) if total is None else total + x.sum(0)
        total_sq = (x * x).sum(0) if total_sq is None else total_sq + (x * x).sum(0)
        count += x.shape[0]
    mean = total / count
    std = ((total_sq / count - mean * mean).clamp_min(0) * count / max(count - 1, 1)).sqrt()
    if shared_scale:  # one std for every feature: the root of the mean per-feature variance
        return Normalizer(mean.float(), std.pow(2).mean().sqrt().clamp_min(1e-6).expand_as(std).float().clone())
    # A feature (almost) constant over the fitted frames (a dead ReLU channel) is not blown up by
    # 1 / std should it ever move: its std is floored at 1 % of the mean feature std.
    floor = max(float(std.mean()) * 1e-2, 1e-6)
    return Normalizer(mean.float(), std.clamp_min(floor).float())
