"""ImageNet ResNet (torchvision): the global average-pooled feature, one token per frame.

``resnet18`` is the paper's ResNet baseline (Table 2). Weights: torchvision's ImageNet release
(torch.hub URL), a local file in torchvision's layout (the ``fc`` classifier is ignored), or
``random``. Any resolution works (the feature is pooled); 224 px is ImageNet's.

Two options read an earlier or a spatial feature instead (``encoder.layer``, ``encoder.grid``):
the output of stage ``layer`` (1-4; 4 is the whole trunk) average-pooled to a ``grid x grid`` map,
``grid ** 2`` tokens of that stage's width (64, 128, 256, 512 for ResNet-18), row-major. The
default ``layer=4, grid=1`` is the paper's pooled feature (docs/evaluation.md section 7c measures
two spatial grids of the untrained ResNet-18 on PushT: they did not plan better).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dinowm_rl.encoders.base import (IMAGENET_MEAN, IMAGENET_STD, EncoderInfo, FrozenEncoder, check_resolution,
                                     freeze, normalisation)
from dinowm_rl.encoders.registry import ENCODERS, Bound
from dinowm_rl.encoders.weights import HUB, build_and_load, fetch_weights
from dinowm_rl.errors import ConfigError

VARIANTS = {
    # name: (torchvision architecture, ImageNet weights URL: torchvision's IMAGENET1K_V1)
    "resnet18": ("resnet18", "https://download.pytorch.org/models/resnet18-f37072fd.pth"),
}


class ResNetEncoder(FrozenEncoder):
    """Frozen ResNet trunk up to stage ``layer``, average-pooled to ``grid x grid``: ``(B, grid**2, C)``.

    With the defaults (``layer=4, grid=1``) this is the global average-pooled trunk, ``(B, 1, 512)``
    for ResNet-18. Tokens of a grid are its cells in row-major order.

    Examples:
        >>> from dinowm_rl.encoders import make_encoder
        >>> enc = make_encoder("resnet18", resolution=32, weights="random")
        >>> enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 1, 512])
        >>> enc = make_encoder("resnet18", resolution=64, weights="random", layer=2, grid=4)
        >>> enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape, enc.info.feature
        (torch.Size([2, 16, 128]), 'grid')
    """

    def __init__(self, net: nn.Module, info: EncoderInfo, layer: int = 4, grid: int = 1):
        super().__init__(info)
        for unused in range(layer + 1, 5):  # stages past ``layer`` never run: drop their weights
            setattr(net, f"layer{unused}", nn.Identity())
        self.net = freeze(net)
        self.layer, self.grid = layer, grid

    def features(self, x: torch.Tensor) -> torch.Tensor:
        n = self.net
        x = n.maxpool(n.relu(n.bn1(n.conv1(x))))
        for i in range(1, self.layer + 1):
            x = getattr(n, f"layer{i}")(x)
        return F.adaptive_avg_pool2d(x, self.grid).flatten(2).transpose(1, 2)  # (B, grid**2, C)


def stage_width(net: nn.Module, layer: int) -> int:
    """Channels out of stage ``layer`` of a torchvision ResNet (its last block's last batch norm)."""
    last = getattr(net, f"layer{layer}")[-1]
    return (last.bn3 if hasattr(last, "bn3") else last.bn2).num_features


def check_stage(name: str, resolution: int, layer, grid) -> tuple[int, int]:
    """``(layer, grid)`` as ints, or a :class:`ConfigError` naming the key and the valid range:
    stage ``layer`` of a ResNet has stride ``2 ** (layer + 1)``, so its map is ``ceil(resolution /
    stride)`` cells wide, and ``grid`` may not exceed that."""
    for key, value in (("layer", layer), ("grid", grid)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"config key 'encoder.{key}' must be a positive integer for {name}, got {value!r}.")
    if layer > 4:
        raise ConfigError(f"config key 'encoder.layer'={layer} must be 1, 2, 3 or 4 for {name} (its four stages).")
    side = math.ceil(resolution / 2 ** (layer + 1))
    if grid > side:
        raise ConfigError(f"config key 'encoder.grid'={grid} exceeds the {side}x{side} map of stage {layer} of {name} "
                          f"at encoder.resolution={resolution}; use encoder.grid<={side} or a larger resolution.")
    return layer, grid


def trunk(arch: str) -> nn.Module:
    """torchvision's ``arch`` without its classifier (``fc`` is the identity)."""
    import torchvision

    net = getattr(torchvision.models, arch)(weights=None)
    net.fc = nn.Identity()
    return net


def torchvision_layout(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A torchvision ResNet state dict (optionally ``module.``-prefixed) without the classifier."""
    state = {k.removeprefix("module."): v for k, v in state.items()}
    return {k: v for k, v in state.items() if not k.startswith("fc.")}


def resnet(name: str, resolution: int = 224, weights: str = HUB, seed: int = 0, mean: tuple | None = None,
           std: tuple | None = None, layer: int = 4, grid: int = 1) -> ResNetEncoder:
    """ImageNet ResNet ``name`` (a row of ``VARIANTS``): stage ``layer``'s map pooled to ``grid x grid``
    tokens (the defaults: one pooled token per frame)."""
    arch, url = VARIANTS[name]
    resolution = check_resolution(name, resolution)
    layer, grid = check_stage(name, resolution, layer, grid)
    mean, std = normalisation(mean, std, IMAGENET_MEAN, IMAGENET_STD)
    state, weights_id = fetch_weights(weights, name, url, seed)
    net = build_and_load(lambda: trunk(arch), state, seed, name, weights,
                         f"torchvision's {url.rsplit('/', 1)[-1]} or a state dict of torchvision.models.{arch}",
                         convert=lambda s, _: torchvision_layout(s))
    pooled = (layer, grid) == (4, 1)  # the paper's feature keeps its name and its cache key
    info = EncoderInfo(name=name, weights_id=weights_id, resolution=resolution, mean=mean, std=std,
                       num_patches=grid * grid, emb_dim=stage_width(net, layer), feature="pooled" if pooled else "grid",
                       arch=arch if pooled else f"{arch}:layer{layer}:grid{grid}")
    return ResNetEncoder(net, info, layer, grid)


for _name in VARIANTS:
    ENCODERS.add(_name, Bound(resnet, name=_name))
