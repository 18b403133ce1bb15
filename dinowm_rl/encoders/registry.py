"""Encoder registry: frozen image encoders producing per-frame latents, chosen by `encoder.name`."""
from __future__ import annotations

from dinowm_rl.registry import Registry

#: name -> factory ``(resolution, weights, seed, **options) -> FrozenEncoder``.
ENCODERS: Registry = Registry("encoder")


def make_encoder(name: str, **options):
    """Build the frozen encoder registered as ``name`` (see :class:`FrozenEncoder`)."""
    return ENCODERS.get(name)(**options)
