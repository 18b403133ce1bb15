"""``timm:<model>``: the patch tokens of any timm vision transformer, after its final norm.

``make_encoder("timm:vit_small_patch16_224")`` builds timm's model with ``img_size`` set to the
resolution (its position embedding resampled on loading), no classifier, and keeps the tokens
after the prefix (CLS / register) tokens: ``(B, (R/patch)^2, E)``. Weights: ``hub`` (timm's own
pretrained release, through the Hugging Face hub), a local file in timm's layout (the
model's classifier is ignored), or ``random``. The default resolution and normalisation are the
model's pretrained config (e.g. 224 px, its mean/std).
"""
from __future__ import annotations

import importlib
import logging

import torch

from dinowm_rl.encoders.base import (IMAGENET_MEAN, IMAGENET_STD, EncoderInfo, FrozenEncoder, check_resolution,
                                     freeze, normalisation)
from dinowm_rl.encoders.registry import ENCODERS, MODEL_SLOT
from dinowm_rl.encoders.weights import HUB, build_and_load, fetch_weights
from dinowm_rl.errors import ConfigError, UnknownNameError, WeightsUnavailableError

log = logging.getLogger(__name__)


class TimmPatchEncoder(FrozenEncoder):
    """Frozen timm ViT: patch tokens ``(B, P, E)`` after the final norm.

    Examples:
        >>> from dinowm_rl.encoders import make_encoder
        >>> enc = make_encoder("timm:vit_tiny_patch16_224", resolution=32, weights="random")
        >>> enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
        torch.Size([2, 4, 192])
    """

    def __init__(self, vit: torch.nn.Module, info: EncoderInfo):
        super().__init__(info)
        self.vit = freeze(vit)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.vit.forward_features(x)[:, self.vit.num_prefix_tokens :]  # (B, P, E)


def _create(name: str, model: str, resolution: int, pretrained: bool = False):
    import timm

    try:
        net = timm.create_model(model, pretrained=pretrained, img_size=resolution, num_classes=0)
    except TypeError as err:  # no img_size argument: not a ViT
        raise ConfigError(f"encoder {name}: timm's {model} is not a vision transformer ({err}).") from None
    if not (hasattr(net, "patch_embed") and hasattr(net, "num_prefix_tokens")):
        raise ConfigError(f"encoder {name} is not a vision transformer with patch tokens (no patch_embed / "
                          f"num_prefix_tokens); choose a timm ViT, e.g. timm:vit_small_patch16_224.")
    return net


def _timm_layout(state: dict[str, torch.Tensor], net, classifier: str) -> dict[str, torch.Tensor]:
    """timm's own conversion for the model's family (position-embedding resampling and the like),
    without the classifier the encoder does not have."""
    filter_fn = getattr(importlib.import_module(type(net).__module__), "checkpoint_filter_fn", None)
    if filter_fn is not None:
        state = filter_fn(state, net)
    own = net.state_dict()
    return {k: v for k, v in state.items() if k in own or not k.startswith(f"{classifier}.")}


def timm_vit(name: str, model: str, resolution: int | None = None, weights: str = HUB, seed: int = 0,
             mean: tuple | None = None, std: tuple | None = None) -> TimmPatchEncoder:
    """timm's ``model`` as a frozen patch-token encoder (registered as ``timm:<model>``)."""
    import timm

    if not timm.is_model(model):
        close = timm.list_models(f"*{model.split('_')[0]}*")[:8] or timm.list_models("vit_*")[:8]
        raise UnknownNameError(f"unknown timm model {model!r} in encoder.name={name!r}; timm has e.g. "
                               f"{', '.join(close)} (all: timm.list_models()).")
    cfg = timm.get_pretrained_cfg(model)
    cfg = cfg.to_dict() if cfg is not None else {}
    resolution = resolution if resolution is not None else int(cfg.get("input_size", (3, 224, 224))[-1])
    mean, std = normalisation(mean, std, cfg.get("mean", IMAGENET_MEAN), cfg.get("std", IMAGENET_STD))
    check_resolution(name, resolution)
    if weights == HUB:
        source = cfg.get("hf_hub_id") or cfg.get("url") or f"timm's {model}"
        try:
            with torch.random.fork_rng(devices=[]):
                net = _create(name, model, resolution, pretrained=True)
        except ConfigError:
            raise
        except Exception as err:  # offline, or a model without a pretrained release
            raise WeightsUnavailableError(
                f"could not obtain timm's pretrained {model} weights from {source} ({type(err).__name__}: "
                f"{str(err)[:200]}). Two ways out: save `timm.create_model({model!r}, pretrained=True).state_dict()` "
                f"with torch.save on a machine with network and pass `encoder.weights=/path/to/{model}.pth`, or run "
                f"with untrained weights via `encoder.weights=random` (results will say so)."
            ) from None
        weights_id = f"hub:timm/{source}"
    else:
        state, weights_id = fetch_weights(weights, name, None, seed)  # a file, or None for random
        net = build_and_load(lambda: _create(name, model, resolution), state, seed, name, weights,
                             f"a state dict of timm's {model} (torch.save(model.state_dict()))",
                             convert=lambda s, n: _timm_layout(s, n, cfg.get("classifier", "head")))
    check_resolution(name, resolution, net.patch_embed.patch_size[0])
    info = EncoderInfo(name=name, weights_id=weights_id, resolution=resolution, mean=mean, std=std,
                       num_patches=net.patch_embed.num_patches, emb_dim=net.embed_dim, feature="patch", arch=model)
    return TimmPatchEncoder(net, info)


ENCODERS.add(f"timm:{MODEL_SLOT}", timm_vit)
