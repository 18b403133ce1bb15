"""DINOv2 ViT encoders: patch tokens after the final norm (``x_norm_patchtokens``).

The architecture is timm's; weights come from the official DINOv2 release (torch.hub URL), a local
file in either the official or the timm layout, or ``random`` (untrained, for offline runs).
The position embedding is resampled to the configured resolution, as DINOv2 itself does.
"""
from __future__ import annotations

import logging

import timm
import torch
from timm.models.vision_transformer import checkpoint_filter_fn

from dinowm_rl.encoders.base import EncoderInfo, FrozenEncoder
from dinowm_rl.encoders.registry import ENCODERS
from dinowm_rl.encoders.weights import HUB, RANDOM, file_digest, load_hub_state_dict, load_state_dict_file
from dinowm_rl.errors import CheckpointError, ConfigError

log = logging.getLogger(__name__)

_VARIANTS = {
    # name: (timm architecture, official checkpoint URL)
    "dinov2_vits14": (
        "vit_small_patch14_dinov2",
        "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth",
    ),
    "dinov2_vitb14": (
        "vit_base_patch14_dinov2",
        "https://dl.fbaipublicfiles.com/dinov2/dinov2_vitb14/dinov2_vitb14_pretrain.pth",
    ),
}
PATCH = 14


class DinoV2PatchEncoder(FrozenEncoder):
    """Frozen DINOv2 patch-token encoder.

    Examples:
        >>> enc = DinoV2PatchEncoder.build("dinov2_vits14", resolution=56, weights="random", seed=0)
        >>> enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 16, 384])
    """

    def __init__(self, vit: torch.nn.Module, info: EncoderInfo):
        super().__init__(info)
        self.vit = vit.eval().requires_grad_(False)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.vit.forward_features(x)  # (B, prefix + P, E), final norm applied
        return tokens[:, self.vit.num_prefix_tokens :]

    @classmethod
    def build(
        cls,
        variant: str = "dinov2_vits14",
        resolution: int = 196,
        weights: str = HUB,
        seed: int = 0,
        mean: tuple = (0.5, 0.5, 0.5),
        std: tuple = (0.5, 0.5, 0.5),
    ) -> "DinoV2PatchEncoder":
        if variant not in _VARIANTS:
            raise ConfigError(f"encoder.variant={variant!r} is unknown; choose one of {sorted(_VARIANTS)}.")
        if not isinstance(resolution, int) or resolution < PATCH or resolution % PATCH:
            raise ConfigError(
                f"encoder.resolution={resolution!r} must be a positive multiple of {PATCH} "
                f"(196 gives the paper's 14x14 patches)."
            )
        arch, url = _VARIANTS[variant]
        torch.manual_seed(seed)  # `random` weights are reproducible from the config seed
        vit = timm.create_model(arch, pretrained=False, img_size=resolution, num_classes=0)
        if weights == RANDOM:
            weights_id = f"random:seed={seed}"
            log.warning(
                "encoder %s uses UNTRAINED random weights (encoder.weights=random); "
                "latents carry no pre-trained features and results are not comparable to the paper.",
                variant,
            )
        else:
            if weights == HUB:
                state = load_hub_state_dict(url, variant)
                weights_id = f"hub:{url}"
            else:
                state = load_state_dict_file(weights)
                weights_id = f"file:{weights}@{file_digest(weights)}"
            try:
                state = checkpoint_filter_fn(state, vit)
                missing, unexpected = vit.load_state_dict(state, strict=False)
            except (RuntimeError, ValueError, KeyError) as err:  # tensor shapes of another architecture
                first = str(err).strip().splitlines()
                raise CheckpointError(
                    f"weights {weights!r} do not fit {variant} ({first[-1].strip()[:200] if first else type(err).__name__}). "
                    f"Pass the official {url.rsplit('/', 1)[-1]} or a state dict of timm's {arch}."
                ) from None
            if missing or unexpected:
                raise CheckpointError(
                    f"weights {weights!r} do not fit {variant}: missing keys {missing[:5]}, "
                    f"unexpected keys {unexpected[:5]}. Pass the official {url.rsplit('/', 1)[-1]} "
                    f"or a state dict of timm's {arch}."
                )
            log.info("encoder %s loaded weights %s", variant, weights_id)
        grid = resolution // PATCH
        info = EncoderInfo(
            name=variant,
            weights_id=weights_id,
            resolution=resolution,
            mean=tuple(float(m) for m in mean),
            std=tuple(float(s) for s in std),
            num_patches=grid * grid,
            emb_dim=vit.embed_dim,
        )
        return cls(vit, info)


@ENCODERS.register("dinov2_vits14")
def dinov2_vits14(resolution: int = 196, weights: str = HUB, seed: int = 0, mean: tuple = (0.5, 0.5, 0.5),
                  std: tuple = (0.5, 0.5, 0.5)) -> DinoV2PatchEncoder:
    """DINOv2 ViT-S/14 patch tokens (384-d), the paper's encoder."""
    return DinoV2PatchEncoder.build("dinov2_vits14", resolution, weights, seed, mean, std)


@ENCODERS.register("dinov2_vitb14")
def dinov2_vitb14(resolution: int = 196, weights: str = HUB, seed: int = 0, mean: tuple = (0.5, 0.5, 0.5),
                  std: tuple = (0.5, 0.5, 0.5)) -> DinoV2PatchEncoder:
    """DINOv2 ViT-B/14 patch tokens (768-d)."""
    return DinoV2PatchEncoder.build("dinov2_vitb14", resolution, weights, seed, mean, std)
