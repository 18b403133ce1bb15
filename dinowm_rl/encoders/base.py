"""The frozen-encoder interface every encoder family implements, and the checks they share."""
from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dinowm_rl.errors import ConfigError

log = logging.getLogger(__name__)

#: what a latent token stands for: a patch of the image, the CLS token, a globally pooled vector, a
#: cell of a conv feature map average-pooled to a coarse grid, or the (blurred, pooled) frame itself
FEATURES = ("patch", "cls", "pooled", "grid", "pixels")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class EncoderInfo:
    """What identifies an encoder's latents: every field but the last two enters the cache key.

    Examples:
        >>> info = EncoderInfo("dino_cls", "random:seed=0", 28, (0.5,) * 3, (0.5,) * 3, 1, 384,
        ...                    feature="cls", arch="dinov2_vits14")
        >>> info.cache_key().startswith("dino_cls-28px-")
        True
    """

    name: str  # registry name, e.g. "dinov2_vits14", "dino_cls", "timm:vit_small_patch16_224"
    weights_id: str  # "hub:<url>", "file:<path>@<sha>", "random:seed=<n>" or "none" (no weights: pixels)
    resolution: int  # encoder input side in px
    mean: tuple[float, float, float]  # pixel normalisation after scaling to [0, 1]
    std: tuple[float, float, float]
    num_patches: int  # N: tokens per frame (1 for global features)
    emb_dim: int  # E: width of a token
    feature: str = "patch"  # one of FEATURES
    arch: str = ""  # the architecture when the name does not fix it (dino_cls's size); "" = the name's

    @property
    def pretrained(self) -> bool:
        """Whether the latents come from pre-trained weights (not random ones, and not a weight-free encoder)."""
        return not (self.weights_id.startswith("random") or self.weights_id == "none")

    def weights_note(self) -> str:
        """:attr:`pretrained` in words, naming the encoder (results.json's ``encoder_note``)."""
        if self.pretrained:
            return f"{self.name}: pre-trained weights ({self.weights_id})"
        if self.weights_id == "none":
            return f"{self.name}: no weights (a fixed transform of the frame)"
        return f"{self.name}: UNTRAINED weights ({self.weights_id}); its latents carry no pre-trained features"

    def cache_key(self) -> str:
        """Folder name of this encoder's latent cache: readable prefix + hash of the identity.

        ``feature`` and ``arch`` join the hashed text only when they differ from the defaults,
        so caches written before those fields existed (DINOv2 patch features) stay valid.
        """
        text = f"{self.name}|{self.weights_id}|{self.resolution}|{self.mean}|{self.std}"
        if self.feature != "patch":
            text += f"|feature={self.feature}"
        if self.arch and self.arch != self.name:
            text += f"|arch={self.arch}"
        label = "".join(c if c.isalnum() or c in "-_." else "_" for c in self.name)  # timm:x -> timm_x
        return f"{label}-{self.resolution}px-" + hashlib.sha256(text.encode()).hexdigest()[:12]

    def describe(self) -> dict:
        """What a checkpoint records about the latents it was trained on (compared on loading)."""
        return {"name": self.name, "arch": self.arch or self.name, "feature": self.feature,
                "weights_id": self.weights_id, "resolution": self.resolution, "tokens": self.num_patches,
                "emb_dim": self.emb_dim, "cache_key": self.cache_key()}

    def matches(self, record: dict) -> bool:
        """Whether a checkpoint's :meth:`describe` record names these latents (same cache key).
        Records written before cache keys existed are compared on name, weights and resolution."""
        if "cache_key" in record:
            return record["cache_key"] == self.cache_key()
        return (record.get("name"), record.get("weights_id"), record.get("resolution")) == (
            self.name, self.weights_id, self.resolution)


class FrozenEncoder(nn.Module):
    """Maps frames ``(B, S, S, 3)`` to latents ``(B, N, E)``; never trained.

    Input: uint8 in [0, 255], or float in [0, 1] (the same image gives the same tokens). The
    encoder resizes to ``info.resolution`` and normalises with ``info.mean``/``info.std``.
    Subclasses implement :meth:`features` on the normalised ``(B, 3, R, R)`` input.
    """

    def __init__(self, info: EncoderInfo):
        super().__init__()
        if info.feature not in FEATURES:
            raise ValueError(f"EncoderInfo.feature must be one of {FEATURES}, got {info.feature!r}")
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
        """``(B, S, S, 3)`` uint8 [0, 255] or float [0, 1] -> float ``(B, 3, R, R)`` resized and normalised."""
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"expected frames (B, S, S, 3), got shape {tuple(frames.shape)}")
        x = frames.permute(0, 3, 1, 2)
        if x.dtype == torch.uint8:
            x = x.float().div_(255.0)
        elif x.is_floating_point():
            x = x.float()
        else:
            raise TypeError(f"expected uint8 [0, 255] or float [0, 1] frames, got {frames.dtype}")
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
        # Frozen: dropout/drop-path/batch-norm statistics stay off whatever the caller asks.
        return super().train(False)


def freeze(net: nn.Module) -> nn.Module:
    """``net`` in eval mode with no parameter requiring a gradient."""
    return net.eval().requires_grad_(False)


def check_resolution(name: str, resolution, multiple: int = 1, example: str = "") -> int:
    """``resolution`` if it is a positive multiple of ``multiple``, else a :class:`ConfigError`
    naming ``encoder.resolution`` and the nearest valid values."""
    if isinstance(resolution, bool) or not isinstance(resolution, int) or resolution < 1:
        raise ConfigError(f"config key 'encoder.resolution' must be a positive integer for {name}, got {resolution!r}.")
    if resolution % multiple == 0:
        return resolution
    below, above = resolution // multiple * multiple, (resolution // multiple + 1) * multiple
    nearest = f"{below} or {above}" if below > 0 else f"{above}"
    raise ConfigError(
        f"config key 'encoder.resolution'={resolution} must be a multiple of {multiple} for {name} "
        f"(its patch size); nearest valid: {nearest}{f' ({example})' if example else ''}."
    )


def normalisation(mean, std, default_mean, default_std) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(mean, std)`` as float triples; ``None`` takes the encoder's own default."""
    out = []
    for key, value, default in (("mean", mean, default_mean), ("std", std, default_std)):
        value = default if value is None else value
        if len(value) != 3 or (key == "std" and any(float(v) <= 0 for v in value)):
            raise ConfigError(f"config key 'encoder.{key}' must be 3 numbers (one per RGB channel"
                              f"{', > 0' if key == 'std' else ''}), got {list(value)!r}.")
        out.append(tuple(float(v) for v in value))
    return out[0], out[1]
