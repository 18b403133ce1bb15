"""ImageNet ResNet (torchvision): the global average-pooled feature, one token per frame.

``resnet18`` is the paper's ResNet baseline (Table 2). Weights: torchvision's ImageNet release
(torch.hub URL), a local file in torchvision's layout (the ``fc`` classifier is ignored), or
``random``. Any resolution works (the feature is pooled); 224 px is ImageNet's.
"""
from __future__ import annotations

import torch
from torch import nn

from dinowm_rl.encoders.base import (IMAGENET_MEAN, IMAGENET_STD, EncoderInfo, FrozenEncoder, check_resolution,
                                     freeze, normalisation)
from dinowm_rl.encoders.registry import ENCODERS, Bound
from dinowm_rl.encoders.weights import HUB, build_and_load, fetch_weights

VARIANTS = {
    # name: (torchvision architecture, ImageNet weights URL: torchvision's IMAGENET1K_V1)
    "resnet18": ("resnet18", "https://download.pytorch.org/models/resnet18-f37072fd.pth"),
}


class PooledResNetEncoder(FrozenEncoder):
    """Frozen ResNet trunk, global average pool: ``(B, 1, C)`` (C = 512 for ResNet-18).

    Examples:
        >>> from dinowm_rl.encoders import make_encoder
        >>> enc = make_encoder("resnet18", resolution=32, weights="random")
        >>> enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 1, 512])
    """

    def __init__(self, net: nn.Module, info: EncoderInfo):
        super().__init__(info)
        self.net = freeze(net)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).unsqueeze(1)  # (B, 1, C): fc is the identity, so this is the pooled trunk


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
           std: tuple | None = None) -> PooledResNetEncoder:
    """ImageNet ResNet ``name`` (a row of ``VARIANTS``): one pooled token per frame."""
    arch, url = VARIANTS[name]
    resolution = check_resolution(name, resolution)
    mean, std = normalisation(mean, std, IMAGENET_MEAN, IMAGENET_STD)
    state, weights_id = fetch_weights(weights, name, url, seed)
    net = build_and_load(lambda: trunk(arch), state, seed, name, weights,
                         f"torchvision's {url.rsplit('/', 1)[-1]} or a state dict of torchvision.models.{arch}",
                         convert=lambda s, _: torchvision_layout(s))
    info = EncoderInfo(name=name, weights_id=weights_id, resolution=resolution, mean=mean, std=std, num_patches=1,
                       emb_dim=net.inplanes, feature="pooled", arch=arch)
    return PooledResNetEncoder(net, info)


for _name in VARIANTS:
    ENCODERS.add(_name, Bound(resnet, name=_name))
