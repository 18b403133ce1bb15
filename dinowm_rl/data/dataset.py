"""Offline trajectories on disk: generation with a scripted explorer, and loading.

A dataset folder is a TorchRL ``LazyMemmapStorage`` dump with one row per frame::

    episode (int64)  step (int64)  pixels (uint8, S x S x 3)  action (float32, a)  proprio  state

Row ``t`` of an episode holds frame ``t`` and the raw action taken there; each episode has
``steps + 1`` frames, and its last row's action is zero padding (``step == steps``).
The folder is built under a temporary name and renamed only once complete, with
``COMPLETE.json`` (the generation spec, counts and a content digest of every file) written last.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage
from tqdm.auto import tqdm

from dinowm_rl.data.atomic import (COMPLETE_MARKER, OWNER_MARKER, check_replaceable, content_digest, digest_id,
                                   folder_lock, owner_kind, read_complete_marker, staged_directory, verify_digest,
                                   write_json_atomic)
from dinowm_rl.data.collection import collect_episode
from dinowm_rl.envs import make_env
from dinowm_rl.errors import DataError
from dinowm_rl.runtime import release_at_exit

log = logging.getLogger(__name__)
DATASET_KIND = "dataset"
FORMAT_VERSION = 2  # 2: ownership marker + per-file content digest in COMPLETE.json


@dataclass
class DatasetSpec:
    """Everything that determines a generated dataset; equal specs give identical datasets."""

    env: str
    n_episodes: int
    steps: int  # actions per episode (frames = steps + 1)
    seed: int
    render_size: int
    env_options: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def generate_dataset(spec: DatasetSpec, path: Path, progress: bool = True, workers: int = 1) -> "TrajectoryDataset":
    """Generate ``spec`` into ``path`` (reusing it if a complete dataset with the same spec is there).

    ``workers`` > 1 collects trajectories in that many processes; every episode has its own seed,
    so the dataset is byte-for-byte the same for any number of workers.

    Holds a lock beside ``path`` while it works, so concurrent runs on one folder take turns
    (the second one then reuses the first one's dataset). A folder that is not one of our
    datasets is never written into or replaced.
    """
    path = Path(path)
    check_replaceable(path, DATASET_KIND, "data.dir")
    with folder_lock(path, "dataset generation"):
        existing = read_complete_marker(path)
        if existing is not None and owner_kind(path) == DATASET_KIND:
            if existing.get("spec") == spec.to_dict():
                log.info("reusing dataset %s", path)
                return TrajectoryDataset(path)
            raise DataError(
                f"dataset folder {str(path)!r} holds a different dataset (spec {existing.get('spec')}); "
                f"delete it or choose another `data.dir`."
            )
        _generate_into(spec, path, progress, workers)
    return TrajectoryDataset(path)


class _EpisodeCollector:
    """Collects episodes of one spec by index: the same episode whichever process asks for it.

    Each episode ``ep`` seeds the env's start generator and the explorer with its own seed from
    ``SeedSequence(spec.seed)``, so episodes do not depend on the order or process they run in.
    """

    def __init__(self, spec: DatasetSpec):
        self.spec = spec
        self.seeds = np.random.SeedSequence(spec.seed).generate_state(spec.n_episodes)  # one seed per episode
        self.env = None  # built on first use, in the process that collects

    def __call__(self, ep: int) -> tuple[TensorDict, bool]:
        """Episode ``ep``'s rows, and whether it moved the object."""
        if self.env is None:
            self.env = make_env(self.spec.env, render_size=self.spec.render_size, **self.spec.env_options)
        env, seed = self.env, int(self.seeds[ep])
        env.set_seed(seed)
        data = collect_episode(env, env.make_explorer(seed), self.spec.steps)
        data["episode"] = torch.full((self.spec.steps + 1,), ep, dtype=torch.int64)
        return data, bool(env.object_moved(data["state"][0].numpy(), data["state"][-1].numpy()))


_WORKER_COLLECTOR: _EpisodeCollector | None = None


def _init_worker(spec: DatasetSpec) -> None:
    global _WORKER_COLLECTOR
    torch.set_num_threads(1)  # one process per core: no oversubscription
    _WORKER_COLLECTOR = _EpisodeCollector(spec)
    release_at_exit(_release_worker)


def _release_worker() -> None:
    global _WORKER_COLLECTOR
    _WORKER_COLLECTOR = None


def _collect_in_worker(ep: int) -> tuple[TensorDict, bool]:
    return _WORKER_COLLECTOR(ep)


def _episodes(spec: DatasetSpec, workers: int):
    """Yield the spec's episodes in order, collected here or by ``workers`` processes."""
    if workers <= 1 or spec.n_episodes == 1:
        collector = _EpisodeCollector(spec)
        yield from map(collector, range(spec.n_episodes))
        return
    from concurrent.futures import ProcessPoolExecutor

    from dinowm_rl.runtime import worker_context

    # forked from a server that only imported (forking this process, which may hold OpenGL/EGL or
    # torch threads, is unsafe; spawning re-imports torch in every worker)
    with ProcessPoolExecutor(workers, mp_context=worker_context(), initializer=_init_worker, initargs=(spec,)) as pool:
        yield from pool.map(_collect_in_worker, range(spec.n_episodes), chunksize=max(1, min(8, spec.n_episodes // (4 * workers))))


def _generate_into(spec: DatasetSpec, path: Path, progress: bool, workers: int = 1) -> None:
    rows = spec.n_episodes * (spec.steps + 1)
    moved = 0
    with staged_directory(path, DATASET_KIND, "data.dir") as tmp:
        storage = LazyMemmapStorage(rows, scratch_dir=tmp)
        episodes = _episodes(spec, workers)
        for ep, (data, object_moved) in enumerate(tqdm(episodes, total=spec.n_episodes, desc=f"collect {spec.env} ({workers} proc)",
                                       disable=not progress, unit="ep")):
            moved += int(object_moved)
            start = ep * (spec.steps + 1)
            storage.set(torch.arange(start, start + spec.steps + 1), data)
        storage.dumps(tmp)
        del storage  # close the memmaps before hashing them
        files = [p.name for p in tmp.iterdir() if p.name not in (COMPLETE_MARKER, OWNER_MARKER)]
        write_json_atomic(
            tmp / COMPLETE_MARKER,
            {"spec": spec.to_dict(), "rows": rows, "episodes_moving_object": moved,
             "digest": content_digest(tmp, files), "format": FORMAT_VERSION},
        )
    log.info("dataset %s: %d episodes, %d frames; object moved in %d", path, spec.n_episodes, rows, moved)


class TrajectoryDataset:
    """Read-only view of a complete dataset folder (memory-mapped, nothing loaded eagerly).

    Opening checks the folder before reading a byte of data: it must carry our ownership
    marker and ``COMPLETE.json``, and every storage file must have the size and content
    digest recorded there. Files are mapped copy-on-write, so nothing here can write to them.

    Examples:
        >>> ds = TrajectoryDataset("data/pusht-quick")  # doctest: +SKIP
        >>> ds.episode_starts[:2], ds.pixels.shape  # doctest: +SKIP
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        meta = read_complete_marker(self.path)
        regenerate = "Delete the folder and generate it again (stage `generate`), or point `data.dir` elsewhere."
        if meta is None:
            hint = (
                "it was never generated or its generation was interrupted"
                if not self.path.exists() or not (self.path / COMPLETE_MARKER).exists()
                else f"its {COMPLETE_MARKER} is unreadable"
            )
            raise DataError(
                f"no complete dataset at {str(self.path)!r} ({hint}). Generate it with "
                f"`python recipes/dinowm_pusht.py` (stage `generate`) or point `data.dir` elsewhere."
            )
        if owner_kind(self.path) != DATASET_KIND or meta.get("format") != FORMAT_VERSION:
            raise DataError(
                f"{str(self.path)!r} is not a dataset of this dinowm-rl version (no ownership marker, content "
                f"digest or format {FORMAT_VERSION}). {regenerate}"
            )
        verify_digest(self.path, meta["digest"], "dataset")
        self.meta = meta
        self.spec = DatasetSpec(**meta["spec"])
        self.data = _open_storage_read_only(self.path, meta["rows"])
        steps = self.spec.steps
        self.episode_len = steps + 1  # frames per episode
        self.n_episodes = self.spec.n_episodes
        self.episode_starts = torch.arange(self.n_episodes) * self.episode_len

    @property
    def pixels(self) -> torch.Tensor:
        return self.data["pixels"]

    @property
    def actions(self) -> torch.Tensor:
        return self.data["action"]

    @property
    def proprio(self) -> torch.Tensor:
        return self.data["proprio"]

    @property
    def states(self) -> torch.Tensor:
        return self.data["state"]

    def fingerprint(self) -> str:
        """Identifies this dataset's content (spec and file digests): latents record it."""
        return digest_id({"spec": self.meta["spec"], "files": self.meta["digest"]})

    def __len__(self) -> int:
        return self.meta["rows"]


def _open_storage_read_only(path: Path, rows: int) -> TensorDict:
    """Map the leaves of a TorchRL ``LazyMemmapStorage`` dump copy-on-write (``meta.json`` layout).

    TorchRL's own ``loads`` opens the files for writing and silently re-extends short ones with
    zeros; sizes were verified before this point, and a private mapping never writes back.
    """
    try:
        layout = json.loads((path / "meta.json").read_text())
        leaves = {k: v for k, v in layout.items() if isinstance(v, dict) and "dtype" in v}
        data = {}
        for key, leaf in leaves.items():
            dtype = getattr(torch, leaf["dtype"].removeprefix("torch."))
            shape = torch.Size(leaf["shape"])
            if shape[0] != rows:
                raise ValueError(f"{key} has {shape[0]} rows, COMPLETE.json says {rows}")
            flat = torch.from_file(str(path / f"{key}.memmap"), shared=False, size=shape.numel(), dtype=dtype)
            data[key] = flat.view(shape)
        return TensorDict(data, batch_size=[rows])
    except Exception as err:
        raise DataError(
            f"dataset at {str(path)!r} is corrupt ({type(err).__name__}: {err}); delete the folder and generate it again."
        ) from None
