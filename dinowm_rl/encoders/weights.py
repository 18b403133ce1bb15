"""Where encoder weights come from: the official torch.hub release, a local file, or `random`.

Loading is a separate, explicit step from building the architecture, and the chosen source is
always reported (``weights_id``) so that results say which weights produced them.
"""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import torch

from dinowm_rl.errors import CheckpointError, WeightsUnavailableError, load_failure_reason

log = logging.getLogger(__name__)

RANDOM = "random"
HUB = "hub"


def file_digest(path: Path, n_hex: int = 16) -> str:
    """Short sha256 of a file's bytes, used to key latent caches by the exact weights."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:n_hex]


def load_state_dict_file(path: str | Path) -> dict[str, torch.Tensor]:
    """Read a state dict from ``.pt``/``.pth`` (``weights_only=True``) or ``.safetensors``."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(
            f"weights file {str(path)!r} does not exist. Pass an existing file, "
            f"or `encoder.weights=random` for untrained weights."
        )
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path), device="cpu")
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # corrupt, truncated or pickled-module files
        raise CheckpointError(
            f"cannot read weights file {str(path)!r} ({load_failure_reason(err)}). "
            f"Expected a state dict saved with torch.save(model.state_dict()) or safetensors."
        ) from None
    for key in ("model", "state_dict", "teacher"):
        if isinstance(state, dict) and isinstance(state.get(key), dict):
            state = state[key]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"weights file {str(path)!r} does not hold a flat state dict of tensors.")
    return state


def load_hub_state_dict(url: str, name: str) -> dict[str, torch.Tensor]:
    """Fetch (or reuse the torch.hub cache of) an official checkpoint; fail clearly when offline."""
    try:
        return torch.hub.load_state_dict_from_url(url, map_location="cpu", progress=True, weights_only=True)
    except Exception as err:
        cache = Path(torch.hub.get_dir()) / "checkpoints" / url.rsplit("/", 1)[-1]
        raise WeightsUnavailableError(
            f"could not obtain the pre-trained {name} weights from {url} "
            f"({type(err).__name__}: {err}); expected them at {cache} in the torch.hub cache. "
            f"Two ways out: download that file on a machine with network and pass "
            f"`encoder.weights=/path/to/{url.rsplit('/', 1)[-1]}`, or run with untrained weights "
            f"via `encoder.weights=random` (results will say so)."
        ) from None
