"""Where encoder weights come from: the official torch.hub release, a local file, or `random`.

Loading is a separate, explicit step from building the architecture, and the chosen source is
always reported (``weights_id``) so that results say which weights produced them.
"""
from __future__ import annotations

import hashlib
import itertools
import logging
from pathlib import Path
from typing import Callable

import torch

from dinowm_rl.errors import CheckpointError, ConfigError, WeightsUnavailableError, load_failure_reason

log = logging.getLogger(__name__)

RANDOM = "random"
HUB = "hub"
UNWRAP = ("model", "state_dict", "teacher")  # keys under which checkpoints commonly nest their state dict


def file_digest(path: Path, n_hex: int = 16) -> str:
    """Short sha256 of a file's bytes, used to key latent caches by the exact weights."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:n_hex]


def load_state_dict_file(path: str | Path, unwrap: tuple[str, ...] = UNWRAP) -> dict[str, torch.Tensor]:
    """Read a state dict from ``.pt``/``.pth`` (``weights_only=True``) or ``.safetensors``.

    A checkpoint that nests its state dict under one of the ``unwrap`` keys (``{"model": ...}``,
    R3M's ``{"r3m": ..., "global_step": ...}``) is unwrapped.
    """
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
    return _unwrap(state, unwrap, f"weights file {str(path)!r}")


def _unwrap(state, keys: tuple[str, ...], source: str) -> dict[str, torch.Tensor]:
    for key in keys:
        if isinstance(state, dict) and isinstance(state.get(key), dict):
            state = state[key]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{source} does not hold a flat state dict of tensors.")
    return state


def load_hub_state_dict(url: str, name: str, unwrap: tuple[str, ...] = UNWRAP) -> dict[str, torch.Tensor]:
    """Fetch (or reuse the torch.hub cache of) an official checkpoint; fail clearly when offline."""
    try:
        state = torch.hub.load_state_dict_from_url(url, map_location="cpu", progress=True, weights_only=True)
    except Exception as err:
        cache = Path(torch.hub.get_dir()) / "checkpoints" / url.rsplit("/", 1)[-1]
        raise WeightsUnavailableError(
            f"could not obtain the pre-trained {name} weights from {url} "
            f"({type(err).__name__}: {err}); expected them at {cache} in the torch.hub cache. "
            f"Two ways out: download that file on a machine with network and pass "
            f"`encoder.weights=/path/to/{url.rsplit('/', 1)[-1]}`, or run with untrained weights "
            f"via `encoder.weights=random` (results will say so)."
        ) from None
    return _unwrap(state, unwrap, f"the checkpoint downloaded from {url}")


def announce_random(name: str, seed: int) -> str:
    """Log that ``name`` runs untrained; returns the ``weights_id`` results record."""
    log.warning(
        "encoder %s uses UNTRAINED random weights (encoder.weights=random, seed %d); latents carry no "
        "pre-trained features and results are not comparable to the paper.", name, seed,
    )
    return f"random:seed={seed}"


def fetch_weights(weights: str, name: str, url: str | None, seed: int,
                  unwrap: tuple[str, ...] = UNWRAP) -> tuple[dict[str, torch.Tensor] | None, str]:
    """``(state dict, weights_id)`` for ``encoder.weights``: ``hub`` downloads ``url`` (or reuses
    the torch.hub cache), a path reads that file, ``random`` gives ``None`` (keep the seeded init)."""
    if weights == RANDOM:
        return None, announce_random(name, seed)
    if weights == HUB:
        if url is None:
            raise ConfigError(f"encoder {name} has no hub release; set `encoder.weights` to a local file or `random`.")
        return load_hub_state_dict(url, name, unwrap), f"hub:{url}"
    return load_state_dict_file(weights, unwrap), f"file:{weights}@{file_digest(Path(weights).expanduser())}"


def load_into(net: torch.nn.Module, state: dict[str, torch.Tensor], name: str, weights: str, expected: str,
              assign: bool = False) -> None:
    """``net.load_state_dict(state)``, strictly; a mismatch is a :class:`CheckpointError` naming
    the file, the first differing keys and ``expected`` (the layouts this encoder reads).
    ``assign``: take the tensors themselves (for a module built on the meta device), cast to the
    module's dtypes."""
    if assign:
        own = net.state_dict()
        state = {k: v.to(own[k].dtype) if k in own and v.is_floating_point() else v for k, v in state.items()}
    try:
        missing, unexpected = net.load_state_dict(state, strict=False, assign=assign)
    except (RuntimeError, ValueError) as err:  # tensor shapes of another architecture
        lines = str(err).strip().splitlines()
        reason = lines[-1].strip()[:200] if lines else type(err).__name__
        raise CheckpointError(f"weights {weights!r} do not fit {name} ({reason}). Pass {expected}.") from None
    if missing or unexpected:
        raise CheckpointError(
            f"weights {weights!r} do not fit {name}: missing keys {list(missing)[:5]}, unexpected keys "
            f"{list(unexpected)[:5]}. Pass {expected}."
        )
    log.info("encoder %s loaded weights %s", name, weights)


def build_and_load(create: Callable[[], torch.nn.Module], state: dict[str, torch.Tensor] | None, seed: int,
                   name: str, weights: str, expected: str,
                   convert: Callable[[dict, torch.nn.Module], dict] | None = None) -> torch.nn.Module:
    """``create()`` initialised from ``seed`` when ``state`` is None (``random``); else built on
    the meta device (no initialisation: a large checkpoint never pays for a random init first)
    and loaded from ``convert(state, net)`` (the official layout -> the module's)."""
    if state is None:
        with torch.random.fork_rng(devices=[]):  # reproducible from the seed, no global side effect
            torch.manual_seed(seed)
            return create()
    with torch.device("meta"):
        net = create()
    if convert is not None:
        try:
            state = convert(state, net)
        except (RuntimeError, ValueError, KeyError, IndexError) as err:  # tensors of another architecture
            raise CheckpointError(f"weights {weights!r} do not fit {name} ({type(err).__name__}: "
                                  f"{str(err).strip()[:200]}). Pass {expected}.") from None
    load_into(net, state, name, weights, expected, assign=True)
    if any(t.is_meta for t in itertools.chain(net.parameters(), net.buffers())):  # buffers outside the state dict
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = create()
        load_into(net, state, name, weights, expected)
    return net
