"""The frame itself as the latent: Gaussian-blurred, average-pooled to ``grid x grid``, as one token
or as patch tokens.

``pixels`` has no weights at all, so it is the same on every machine, trained or not: a
reference for what the predictor and planner reach without any learned features. Without
downloadable weights, an untrained network's features barely vary between frames (99.7 % of an
untrained ResNet-18's pooled feature is the same in every PushT frame), while a blurred
low-resolution frame moves smoothly as the objects move. The blur widens the basin of the goal distance: two frames whose
objects do not overlap still differ less the closer the objects are (docs/evaluation.md,
section 7f, measures it). It is not DINO-WM's pre-trained patch feature; it is the honest
stand-in where no pre-trained weights exist.

Options: ``resolution`` (the frames are resized to it first), ``grid`` (the output side: the
token has ``3 * grid ** 2`` entries), ``blur`` (the Gaussian's standard deviation in pixels of
``resolution``; 0 = none), ``patch`` (0: the whole grid as one token; else ``(grid / patch) ** 2``
tokens of ``3 * patch ** 2`` entries, each a ``patch x patch`` block of cells, row-major, as a
ViT's patch tokens), ``mean``/``std`` (per-channel normalisation, default 0.5 / 0.5).
``weights`` must be ``none`` or ``random`` (the latter so that presets which ask every encoder
for untrained weights also work here): there is nothing to load or draw.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from dinowm_rl.encoders.base import EncoderInfo, FrozenEncoder, check_resolution, normalisation
from dinowm_rl.encoders.registry import ENCODERS
from dinowm_rl.errors import ConfigError

#: ``EncoderInfo.weights_id`` of an encoder without weights
NO_WEIGHTS = "none"


def gaussian_kernel(sigma: float) -> torch.Tensor:
    """A normalised 1-d Gaussian of standard deviation ``sigma`` (> 0), truncated at 3 sigma.

    Examples:
        >>> k = gaussian_kernel(2.0)
        >>> k.shape, round(float(k.sum()), 6), bool(k.argmax() == len(k) // 2)
        (torch.Size([13]), 1.0, True)
    """
    radius = max(1, math.ceil(3 * sigma))
    t = torch.arange(-radius, radius + 1, dtype=torch.float32)
    kernel = torch.exp(-0.5 * (t / sigma) ** 2)
    return kernel / kernel.sum()


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """``x`` ``(B, C, H, W)`` blurred by a separable Gaussian, borders replicated (``sigma=0``: ``x``)."""
    if sigma == 0:
        return x
    kernel = gaussian_kernel(sigma).to(x)
    r, c = len(kernel) // 2, x.shape[1]
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), kernel.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), kernel.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


class PixelEncoder(FrozenEncoder):
    """Frames ``(B, S, S, 3)`` -> ``(B, 1, 3 * grid ** 2)``: normalised, blurred, pooled, flattened
    channel-major (all red cells, then green, then blue; cells row-major). With ``patch > 0``:
    ``(B, (grid / patch) ** 2, 3 * patch ** 2)``, one token per ``patch x patch`` block (row-major),
    each flattened channel-major.

    Examples:
        >>> from dinowm_rl.encoders import make_encoder
        >>> enc = make_encoder("pixels", resolution=64, grid=16, blur=8.0)
        >>> frames = torch.zeros(2, 64, 64, 3, dtype=torch.uint8)
        >>> enc(frames).shape, enc.info.feature, enc.info.pretrained
        (torch.Size([2, 1, 768]), 'pixels', False)
        >>> make_encoder("pixels", resolution=64, grid=16, patch=4)(frames).shape
        torch.Size([2, 16, 48])
    """

    def __init__(self, info: EncoderInfo, grid: int, blur: float, patch: int = 0):
        super().__init__(info)
        self.grid, self.blur, self.patch = grid, blur, patch

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = F.adaptive_avg_pool2d(gaussian_blur(x, self.blur), self.grid)  # (B, 3, G, G)
        if not self.patch:
            return x.flatten(1).unsqueeze(1)
        b, c, n, p = x.shape[0], x.shape[1], self.grid // self.patch, self.patch
        return x.view(b, c, n, p, n, p).permute(0, 2, 4, 1, 3, 5).reshape(b, n * n, c * p * p)


def pixels(resolution: int = 64, grid: int = 16, blur: float = 8.0, patch: int = 0, weights: str = NO_WEIGHTS,
           seed: int = 0, mean: tuple | None = None, std: tuple | None = None) -> PixelEncoder:
    """The ``pixels`` entry: see the module doc for the options."""
    del seed  # nothing random
    resolution = check_resolution("pixels", resolution)
    if weights not in (NO_WEIGHTS, "random"):
        raise ConfigError(f"config key 'encoder.weights'={weights!r}: the pixels encoder has no weights; "
                          f"use encoder.weights=none (or random, which means the same here).")
    if isinstance(grid, bool) or not isinstance(grid, int) or not 1 <= grid <= resolution:
        raise ConfigError(f"config key 'encoder.grid' must be an integer in [1, encoder.resolution={resolution}] "
                          f"for pixels, got {grid!r}.")
    if isinstance(blur, bool) or not isinstance(blur, (int, float)) or not 0 <= blur <= resolution:
        raise ConfigError(f"config key 'encoder.blur' must be a number in [0, encoder.resolution={resolution}] "
                          f"(the Gaussian's std in pixels; 0 = no blur) for pixels, got {blur!r}.")
    if isinstance(patch, bool) or not isinstance(patch, int) or patch < 0 or (patch and grid % patch):
        raise ConfigError(f"config key 'encoder.patch' must be 0 (one token) or a divisor of encoder.grid={grid} "
                          f"for pixels, got {patch!r}.")
    mean, std = normalisation(mean, std, (0.5,) * 3, (0.5,) * 3)
    side = patch or grid
    info = EncoderInfo(name="pixels", weights_id=NO_WEIGHTS, resolution=resolution, mean=mean, std=std,
                       num_patches=(grid // side) ** 2, emb_dim=3 * side * side, feature="pixels",
                       arch=f"pixels:grid{grid}:blur{float(blur):g}" + (f":patch{patch}" if patch else ""))
    return PixelEncoder(info, grid, float(blur), patch)


ENCODERS.add("pixels", pixels)
