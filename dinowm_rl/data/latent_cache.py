"""Every dataset frame encoded once, stored on disk, reused across epochs and runs.

The cache lives in ``<dataset>/latents/<key>/`` where ``key`` (:meth:`EncoderInfo.cache_key`)
names the encoder, its architecture, feature kind (patch / cls / pooled), exact weights (file
digest, hub URL or random seed), resolution and normalisation, so two encoders, or the CLS and
patch features of one model, never read each other's latents. Keys of DINOv2 patch caches are
the same as before feature kinds existed, so those caches stay valid. Latents are stored as
float16 ``(N, P, E)`` memmaps (half the disk; DINOv2's final-norm features are O(1-10), and the
other encoders' far inside float16's range too) and read back as float32.
"""
from __future__ import annotations

import logging
from pathlib import Path

import torch
from tensordict import MemoryMappedTensor
from tqdm.auto import tqdm

from dinowm_rl.data.atomic import (COMPLETE_MARKER, content_digest, folder_lock, owner_kind, read_complete_marker,
                                   staged_directory, verify_digest, write_json_atomic)
from dinowm_rl.data.dataset import TrajectoryDataset
from dinowm_rl.encoders.base import FrozenEncoder
from dinowm_rl.errors import DataError, StaleLatentsError
from dinowm_rl.train.distributed import World

log = logging.getLogger(__name__)
LATENTS_FILE = "latents.memmap"
LATENTS_KIND = "latents"


class LatentCache:
    """Memory-mapped encoder latents aligned row-for-row with a :class:`TrajectoryDataset`.

    Opening checks the cache against its dataset (content fingerprint and row count) and its
    file against the recorded size and digest; the file is mapped copy-on-write (read-only).
    """

    def __init__(self, path: Path, dataset: TrajectoryDataset):
        self.path = Path(path)
        meta = read_complete_marker(self.path)
        rebuild = f"delete {str(self.path)!r} and run the `encode` stage to rebuild it."
        if meta is None or owner_kind(self.path) != LATENTS_KIND or "digest" not in meta:
            raise DataError(
                f"latent cache {str(self.path)!r} is missing, incomplete (interrupted encoding?) or from an older "
                f"version; run the `encode` stage (it rebuilds the cache), or {rebuild}"
            )
        if meta.get("dataset") != dataset.fingerprint() or meta["shape"][0] != len(dataset):
            raise StaleLatentsError(
                f"latent cache {str(self.path)!r} was encoded from another dataset (fingerprint {meta.get('dataset')}, "
                f"{meta['shape'][0]} rows) than {str(dataset.path)!r} (fingerprint {dataset.fingerprint()}, "
                f"{len(dataset)} rows); run the `encode` stage to rebuild it, or {rebuild}"
            )
        shape = torch.Size(meta["shape"])
        file = self.path / LATENTS_FILE
        expected = shape.numel() * 2
        if not file.is_file() or file.stat().st_size != expected:
            raise DataError(
                f"latent cache file {str(file)!r} is missing or has the wrong size "
                f"(expected {expected} bytes for {tuple(shape)} float16); {rebuild}"
            )
        verify_digest(self.path, meta["digest"], "latent cache")
        self.meta = meta
        self.latents = torch.from_file(str(file), shared=False, size=shape.numel(), dtype=torch.float16).view(shape)

    def __getitem__(self, rows: torch.Tensor) -> torch.Tensor:
        """Latents of ``rows`` (any shape) as float32 ``(*rows.shape, P, E)``."""
        flat = self.latents[rows.reshape(-1)]
        return flat.float().view(*rows.shape, *self.latents.shape[1:])

    @property
    def shape(self) -> torch.Size:
        return self.latents.shape


class EncodedOnTheFly:
    """Same interface as :class:`LatentCache`, encoding the requested frames at every access.

    For datasets whose latents do not fit on disk (the paper's PushT: ~1.85 M frames x 196
    patches x 384 x 2 bytes = 280 GB); on a GPU the frozen encoder costs little per batch.
    """

    def __init__(self, dataset: TrajectoryDataset, encoder: FrozenEncoder):
        self.dataset, self.encoder = dataset, encoder

    def __getitem__(self, rows: torch.Tensor) -> torch.Tensor:
        flat = self.encoder(self.dataset.pixels[rows.reshape(-1)]).float()
        return flat.view(*rows.shape, *flat.shape[1:])

    @property
    def shape(self) -> torch.Size:
        return torch.Size([len(self.dataset), self.encoder.num_patches, self.encoder.emb_dim])


def cache_path(dataset: TrajectoryDataset, encoder: FrozenEncoder) -> Path:
    return dataset.path / "latents" / encoder.info.cache_key()


def open_latent_cache(dataset: TrajectoryDataset, encoder: FrozenEncoder) -> LatentCache:
    """The complete cache of ``dataset`` under ``encoder`` (checked; see :class:`LatentCache`)."""
    return LatentCache(cache_path(dataset, encoder), dataset)


@torch.no_grad()
def build_latent_cache(
    dataset: TrajectoryDataset, encoder: FrozenEncoder, batch_size: int = 64, progress: bool = True,
    world: World | None = None,
) -> LatentCache:
    """Encode every frame of ``dataset`` with ``encoder`` unless a valid cache already exists.

    A cache that does not match its dataset is rebuilt; encoding holds a lock beside the cache.
    Under torchrun every rank must call it: rank 0 takes the lock, decides and stages the file,
    each rank encodes every ``N``-th batch of frames into it, and rank 0 seals it.
    """
    world = world if world is not None else World()
    path = cache_path(dataset, encoder)
    if not world.is_main:
        staged = world.gather(None)[0]  # rank 0's staging folder, or None when the cache is reused
        if staged is not None:
            _encode_share(Path(staged), dataset, encoder, batch_size, False, world)
            world.barrier()  # this rank's share is on disk
        world.barrier()  # rank 0 sealed (or reused) the cache
        return LatentCache(path, dataset)
    with folder_lock(path, "latent encoding"):
        if read_complete_marker(path) is not None and owner_kind(path) == LATENTS_KIND:
            try:
                cache = LatentCache(path, dataset)
                log.info("reusing latent cache %s", path)
                world.gather(None)
                world.barrier()
                return cache
            except DataError as err:
                log.warning("rebuilding the latent cache: %s", err)
        _encode_into(path, dataset, encoder, batch_size, progress, world)
    world.barrier()
    return LatentCache(path, dataset)


def _encode_share(tmp: Path, dataset: TrajectoryDataset, encoder: FrozenEncoder, batch_size: int, progress: bool,
                  world: World, out: MemoryMappedTensor | None = None) -> None:
    """Encode this rank's batches (every ``N``-th, from ``rank``) into ``tmp``'s latents file."""
    n = len(dataset)
    shape = (n, encoder.num_patches, encoder.emb_dim)
    if out is None:
        out = MemoryMappedTensor.from_filename(tmp / LATENTS_FILE, dtype=torch.float16, shape=torch.Size(shape),
                                               mode="r+")
    starts = world.shard(torch.arange(0, n, batch_size)).tolist()
    for i in tqdm(starts, desc=f"encode {encoder.info.name}", disable=not progress, unit="batch"):
        frames = dataset.pixels[i : i + batch_size]
        out[i : i + frames.shape[0]] = encoder(frames).to(torch.float16)
    del out  # flushed to the file


def _encode_into(path: Path, dataset: TrajectoryDataset, encoder: FrozenEncoder, batch_size: int, progress: bool,
                 world: World):
    n = len(dataset)
    shape = (n, encoder.num_patches, encoder.emb_dim)
    with staged_directory(path, LATENTS_KIND, "data.dir") as tmp:
        out = MemoryMappedTensor.empty(shape, dtype=torch.float16, filename=tmp / LATENTS_FILE)
        world.gather(str(tmp))  # the other ranks open the staged file and encode their shares
        _encode_share(tmp, dataset, encoder, batch_size, progress, world, out=out)
        del out
        world.barrier()  # every share is on disk
        info = encoder.info
        write_json_atomic(
            tmp / COMPLETE_MARKER,
            {"shape": list(shape), "encoder": info.name, "weights_id": info.weights_id,
             "resolution": info.resolution, "feature": info.feature, "arch": info.arch or info.name,
             "cache_key": info.cache_key(), "dataset": dataset.fingerprint(),
             "digest": content_digest(tmp, [LATENTS_FILE])},
        )
