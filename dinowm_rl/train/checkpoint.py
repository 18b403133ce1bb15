"""Checkpoints: plain state dicts plus the resolved config, loadable anywhere.

``<dir>/last.pt`` holds only tensors, numbers, strings, lists and dicts, so
``torch.load(path, weights_only=True, map_location=...)`` reads it on any device without this
source tree; ``<dir>/world_model.safetensors`` + ``world_model.json`` are the same weights for
other frameworks. Writes go to a temporary file that is renamed into place.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from dinowm_rl.data.atomic import publish
from dinowm_rl.errors import CheckpointError, load_failure_reason

LAST = "last.pt"


def save_checkpoint(path: Path, payload: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(payload, tmp)
    publish(tmp, path)


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu", mmap: bool = False) -> dict:
    """The payload of ``path`` (``weights_only``); with ``mmap`` tensors are mapped, not read, for
    callers that need only the metadata."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not exist; train first (stage `train`), or point `eval.checkpoint` at an existing last.pt."
        )
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True, mmap=mmap)
    except Exception as err:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is unreadable or truncated ({load_failure_reason(err)}); "
            f"delete it and train again (or resume from an earlier copy)."
        ) from None
    for key in ("model", "config", "world_model_config"):
        if key not in payload:
            raise CheckpointError(f"checkpoint {str(path)!r} lacks the {key!r} entry: not a dinowm-rl checkpoint.")
    return payload


def export_safetensors(folder: Path, payload: dict) -> Path:
    """Write ``world_model.safetensors`` and ``world_model.json`` (config, normalisers, encoder)."""
    from safetensors.torch import save_file

    folder = Path(folder)
    target = folder / "world_model.safetensors"
    tmp = folder / f".world_model.safetensors.tmp-{os.getpid()}"
    save_file({k: v.contiguous() for k, v in payload["model"].items()}, str(tmp))
    publish(tmp, target)  # safetensors creates its files 0600; give them the umask's mode like the rest
    meta = {k: payload[k] for k in ("world_model_config", "normalizers", "encoder", "config") if k in payload}
    tmp_json = folder / f".world_model.json.tmp-{os.getpid()}"
    tmp_json.write_text(json.dumps(meta, indent=2, sort_keys=True))
    publish(tmp_json, folder / "world_model.json")
    return target
