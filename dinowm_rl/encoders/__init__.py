"""Frozen pre-trained image encoders, one file per family, chosen through `ENCODERS`.

Families: ``dinov2`` (``dinov2_vit{s,b,l,g}14[_reg]`` patch tokens, ``dino_cls``), ``resnet``
(``resnet18``), ``r3m`` (``r3m``), ``timm_vit`` (``timm:<model>``), and the weight-free ``pixels`` (the blurred frame). Importing this package
registers every name; timm and torchvision load only when an encoder is built.
"""
from dinowm_rl.encoders.base import FEATURES, EncoderInfo, FrozenEncoder
from dinowm_rl.encoders.registry import ENCODERS, Bound, encoder_factory, make_encoder
from dinowm_rl.encoders import dinov2, pixels, r3m, resnet, timm_vit  # the families: importing registers their entries

__all__ = ["ENCODERS", "FEATURES", "Bound", "EncoderInfo", "FrozenEncoder", "encoder_factory", "make_encoder",
           "dinov2", "pixels", "r3m", "resnet", "timm_vit"]
