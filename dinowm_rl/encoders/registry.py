"""Encoder registry: frozen image encoders producing per-frame latents, chosen by `encoder.name`.

A family (one file: dinov2, resnet, r3m, timm_vit) has one factory and a table of variants; each
variant is registered as a :class:`Bound` factory (the family's with the variant fixed). A
*prefix* entry ``"<family>:<model>"`` (``timm:<model>``) takes the part after the colon as its
``model`` argument: ``make_encoder("timm:vit_small_patch16_224")``. Families import their heavy
libraries (timm, torchvision) only when an encoder is built, so listing names imports neither.
"""
from __future__ import annotations

import inspect

from dinowm_rl.registry import Registry

#: name -> factory ``(resolution, weights, seed, mean, std, **options) -> FrozenEncoder``.
ENCODERS: Registry = Registry("encoder")
MODEL_SLOT = "<model>"  # a prefix entry is registered as "family:<model>"


class Bound:
    """A family factory with some keyword arguments fixed: one row of its variant table.

    Its signature lists only the arguments left free, which are the config options checked by
    name (``encoder.<key>``); the fixed ones cannot be overridden.

    Examples:
        >>> def family(variant, resolution=224, weights="hub"):
        ...     return variant, resolution
        >>> small = Bound(family, variant="small")
        >>> small(resolution=32), str(inspect.signature(small))
        (('small', 32), "(resolution=224, weights='hub')")
    """

    def __init__(self, factory, **fixed):
        self.factory, self.fixed = factory, fixed
        sig = inspect.signature(factory)
        self.__signature__ = sig.replace(parameters=[p for p in sig.parameters.values() if p.name not in fixed])
        args = ", ".join(f"{k}={v!r}" for k, v in fixed.items())
        self.__qualname__ = self.__name__ = f"{factory.__qualname__}({args})"  # stable across re-imports
        self.__doc__ = factory.__doc__

    def __call__(self, **options):
        return self.factory(**self.fixed, **options)

    def __repr__(self) -> str:
        return self.__qualname__


def encoder_factory(name: str):
    """The factory :func:`make_encoder` calls for ``name``: a registered entry, or a prefix entry
    (``timm:<model>``) with its model bound. Unknown names fail listing the known ones."""
    family, colon, model = str(name).partition(":")
    if colon and model and f"{family}:{MODEL_SLOT}" in ENCODERS:
        return Bound(ENCODERS.get(f"{family}:{MODEL_SLOT}"), name=name, model=model)
    return ENCODERS.get(name)


def make_encoder(name: str, **options):
    """Build the frozen encoder registered as ``name``: frames ``(B, S, S, 3)``, uint8 in [0, 255]
    or float in [0, 1] (the same image gives the same tokens), to tokens ``(B, N, E)``; N is the
    patch count of a patch encoder and 1 for a global one (see :class:`FrozenEncoder`).

    ``options``: ``resolution`` (input px; ``None`` = the encoder's default), ``weights`` (``hub``,
    a file path, or ``random``), ``seed`` (for ``random``), ``mean``/``std`` (``None`` = the
    encoder's own), plus the entry's own options (e.g. ``variant`` for ``dino_cls``).

    Examples:
        >>> import torch
        >>> enc = make_encoder("resnet18", resolution=32, weights="random")
        >>> enc(torch.zeros(2, 32, 32, 3, dtype=torch.uint8)).shape, enc.info.feature
        (torch.Size([2, 1, 512]), 'pooled')
    """
    return encoder_factory(name)(**{k: v for k, v in options.items() if v is not None})


__all__ = ["Bound", "ENCODERS", "encoder_factory", "make_encoder"]
