"""R3M (Nair et al. 2022), the paper's robotics encoder: a ResNet trained on Ego4D video, pooled.

The official checkpoint (``model.pt`` of ``r3m.load_r3m("resnet18")``, mirrored by torchrl's
R3MTransform at ``pytorch.s3.amazonaws.com/models/rl/r3m/r3m_18.pt``) is a dict whose ``"r3m"``
entry is the state dict of ``DataParallel(R3M)``: the visual trunk under ``module.convnet.*``
(a torchvision ResNet with ``fc = Identity``), the language head under ``module.lang_enc.*`` /
``module.lang_rew.*``. The trunk is remapped to torchvision's layout; the rest is dropped.

R3M's own forward takes pixels in [0, 255], divides by 255 and normalises with ImageNet
statistics; this encoder does the same (``encoder.mean``/``std`` are fixed to ImageNet's). It
resizes square frames to ``resolution`` (224 by default) rather than R3M's resize-256 +
centre-crop-224, which would cut the borders of our env frames.
"""
from __future__ import annotations

import torch

from dinowm_rl.encoders.base import IMAGENET_MEAN, IMAGENET_STD, EncoderInfo, check_resolution, normalisation
from dinowm_rl.encoders.registry import ENCODERS, Bound
from dinowm_rl.encoders.resnet import ResNetEncoder, trunk
from dinowm_rl.encoders.weights import HUB, build_and_load, fetch_weights
from dinowm_rl.errors import CheckpointError, ConfigError

VARIANTS = {
    # name: (torchvision architecture of the trunk, official checkpoint URL)
    "r3m": ("resnet18", "https://pytorch.s3.amazonaws.com/models/rl/r3m/r3m_18.pt"),
}
TRUNK_PREFIX = "module.convnet."


def r3m_layout(state: dict[str, torch.Tensor], weights: str) -> dict[str, torch.Tensor]:
    """The official ``module.convnet.*`` keys as torchvision's; language-head keys dropped.
    Keys already in torchvision's layout pass unchanged."""
    if not any(k.startswith(TRUNK_PREFIX) for k in state):
        if any(k.startswith(("module.", "lang_")) for k in state):
            raise CheckpointError(f"weights {weights!r} hold no R3M trunk (no '{TRUNK_PREFIX}*' keys).")
        return {k: v for k, v in state.items() if not k.startswith("fc.")}
    return {k[len(TRUNK_PREFIX):]: v for k, v in state.items() if k.startswith(TRUNK_PREFIX)}


def r3m(name: str, resolution: int = 224, weights: str = HUB, seed: int = 0, mean: tuple | None = None,
        std: tuple | None = None) -> ResNetEncoder:
    """R3M ``name`` (a row of ``VARIANTS``): one pooled token per frame (512-d for ResNet-18)."""
    arch, url = VARIANTS[name]
    resolution = check_resolution(name, resolution)
    mean, std = normalisation(mean, std, IMAGENET_MEAN, IMAGENET_STD)
    if (mean, std) != (IMAGENET_MEAN, IMAGENET_STD):
        raise ConfigError(f"config keys 'encoder.mean'/'encoder.std' are part of {name} (R3M normalises with "
                          f"ImageNet statistics {list(IMAGENET_MEAN)} / {list(IMAGENET_STD)}); got {list(mean)} / "
                          f"{list(std)}. Leave them unset (null) or set ImageNet's.")
    state, weights_id = fetch_weights(weights, name, url, seed, unwrap=("r3m",))
    net = build_and_load(lambda: trunk(arch), state, seed, name, weights,
                         f"the official R3M model.pt ({url.rsplit('/', 1)[-1]}: {{'r3m': {{'{TRUNK_PREFIX}...'}}}}) "
                         f"or a state dict of torchvision.models.{arch}", convert=lambda s, _: r3m_layout(s, weights))
    info = EncoderInfo(name=name, weights_id=weights_id, resolution=resolution, mean=mean, std=std, num_patches=1,
                       emb_dim=net.inplanes, feature="pooled", arch=f"r3m_{arch}")
    return ResNetEncoder(net, info)


for _name in VARIANTS:
    ENCODERS.add(_name, Bound(r3m, name=_name))
