"""DINOv2 ViT encoders: the final-norm patch tokens (``x_norm_patchtokens``) or the CLS token.

Every size of the official release, with and without registers, is one row of ``VARIANTS``
and one registry entry ``dinov2_<variant>`` (patch tokens); ``dino_cls`` is the CLS token of
any of them (``encoder.variant``, default ``vits14``). The architecture is timm's; weights come
from the official DINOv2 release (torch.hub URL), a local file in either the official or the
timm layout, or ``random`` (untrained, for offline runs). The position embedding is resampled to
the configured resolution, as DINOv2 itself does; the resolution must be a multiple of 14.
"""
from __future__ import annotations

import logging

import torch

from dinowm_rl.encoders.base import EncoderInfo, FrozenEncoder, check_resolution, freeze, normalisation
from dinowm_rl.encoders.registry import ENCODERS, Bound
from dinowm_rl.encoders.weights import HUB, build_and_load, fetch_weights
from dinowm_rl.errors import ConfigError

log = logging.getLogger(__name__)

RELEASE = "https://dl.fbaipublicfiles.com/dinov2"
VARIANTS = {
    # variant: (timm architecture, official checkpoint under RELEASE); E = 384, 768, 1024, 1536
    "vits14": ("vit_small_patch14_dinov2", "dinov2_vits14/dinov2_vits14_pretrain.pth"),
    "vitb14": ("vit_base_patch14_dinov2", "dinov2_vitb14/dinov2_vitb14_pretrain.pth"),
    "vitl14": ("vit_large_patch14_dinov2", "dinov2_vitl14/dinov2_vitl14_pretrain.pth"),
    "vitg14": ("vit_giant_patch14_dinov2", "dinov2_vitg14/dinov2_vitg14_pretrain.pth"),
    "vits14_reg": ("vit_small_patch14_reg4_dinov2", "dinov2_vits14/dinov2_vits14_reg4_pretrain.pth"),
    "vitb14_reg": ("vit_base_patch14_reg4_dinov2", "dinov2_vitb14/dinov2_vitb14_reg4_pretrain.pth"),
    "vitl14_reg": ("vit_large_patch14_reg4_dinov2", "dinov2_vitl14/dinov2_vitl14_reg4_pretrain.pth"),
    "vitg14_reg": ("vit_giant_patch14_reg4_dinov2", "dinov2_vitg14/dinov2_vitg14_reg4_pretrain.pth"),
}
PATCH = 14
REFERENCE_NORM = (0.5, 0.5, 0.5)  # pixels to [-1, 1], as the DINO-WM reference (not ImageNet statistics)


class DinoV2Encoder(FrozenEncoder):
    """Frozen DINOv2: patch tokens ``(B, (R/14)^2, E)`` or the CLS token ``(B, 1, E)``, final norm applied.

    Examples:
        >>> from dinowm_rl.encoders import make_encoder
        >>> enc = make_encoder("dinov2_vits14", resolution=56, weights="random", seed=0)
        >>> enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 16, 384])
        >>> cls = make_encoder("dino_cls", variant="vits14", resolution=56, weights="random")
        >>> cls(torch.zeros(2, 64, 64, 3)).shape, cls.info.feature
        (torch.Size([2, 1, 384]), 'cls')
    """

    def __init__(self, vit: torch.nn.Module, info: EncoderInfo):
        super().__init__(info)
        self.vit = freeze(vit)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.vit.forward_features(x)  # (B, 1 + registers + P, E): cls, registers, patches
        if self.info.feature == "cls":
            return tokens[:, :1]  # (B, 1, E), x_norm_clstoken
        return tokens[:, self.vit.num_prefix_tokens :]  # (B, P, E), x_norm_patchtokens


def dinov2(name: str, variant: str = "vits14", feature: str = "patch", resolution: int = 196, weights: str = HUB,
           seed: int = 0, mean: tuple | None = None, std: tuple | None = None) -> DinoV2Encoder:
    """DINOv2 ``variant`` (a row of ``VARIANTS``): ``feature`` ``patch`` or ``cls`` tokens."""
    import timm
    from timm.models.vision_transformer import checkpoint_filter_fn

    if variant not in VARIANTS:
        raise ConfigError(f"config key 'encoder.variant'={variant!r} is unknown for {name}; "
                          f"choose one of {', '.join(VARIANTS)}.")
    resolution = check_resolution(name, resolution, PATCH, "196 gives the paper's 14 x 14 patches")
    mean, std = normalisation(mean, std, REFERENCE_NORM, REFERENCE_NORM)
    arch, file = VARIANTS[variant]
    url = f"{RELEASE}/{file}"
    state, weights_id = fetch_weights(weights, name, url, seed)
    # official layout -> timm's (registers, SwiGLU names), position embedding resampled by checkpoint_filter_fn
    vit = build_and_load(lambda: timm.create_model(arch, pretrained=False, img_size=resolution, num_classes=0),
                         state, seed, name, weights, f"the official {file.rsplit('/', 1)[-1]} or a state dict of "
                         f"timm's {arch}", convert=checkpoint_filter_fn)
    grid = resolution // PATCH
    info = EncoderInfo(name=name, weights_id=weights_id, resolution=resolution, mean=mean, std=std,
                       num_patches=1 if feature == "cls" else grid * grid, emb_dim=vit.embed_dim,
                       feature=feature, arch=f"dinov2_{variant}")
    return DinoV2Encoder(vit, info)


for _variant in VARIANTS:  # dinov2_vits14, ..., dinov2_vitg14_reg: patch tokens
    ENCODERS.add(f"dinov2_{_variant}", Bound(dinov2, name=f"dinov2_{_variant}", variant=_variant, feature="patch"))
ENCODERS.add("dino_cls", Bound(dinov2, name="dino_cls", feature="cls"))  # encoder.variant picks the size
