"""dinowm-rl: DINO-WM world models on frozen DINOv2 patch features, built from TorchRL parts.

The names below are imported on first use (PEP 562), so that importing a light submodule
(``dinowm_rl.runtime``, ``dinowm_rl.config``'s constants) does not import torch and TorchRL: a
script can then restart itself (:func:`dinowm_rl.runtime.reexec_with_tuned_malloc`) before it has
paid for them.

Examples:
    >>> from dinowm_rl import DinoWMEnv, WorldModelConfig
    >>> DinoWMEnv.__module__
    'dinowm_rl.model_env'
"""
from __future__ import annotations

import importlib

#: public name -> the module that defines it
_EXPORTS = {"DinoWMEnv": "dinowm_rl.model_env", "DinoWorldModel": "dinowm_rl.models",
            "WorldModelConfig": "dinowm_rl.models"}

__all__ = list(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'dinowm_rl' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # imported once; later lookups do not come back here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
