"""Frozen pre-trained image encoders, one file per family, chosen through `ENCODERS`."""
from dinowm_rl.encoders.base import EncoderInfo, FrozenEncoder
from dinowm_rl.encoders.registry import ENCODERS, make_encoder
from dinowm_rl.encoders import dinov2  # noqa: F401  (registers dinov2_*)

__all__ = ["ENCODERS", "EncoderInfo", "FrozenEncoder", "make_encoder"]
