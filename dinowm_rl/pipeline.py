"""The stages a recipe composes: data -> latents -> trained world model -> planning env.

Each function takes the resolved config (an OmegaConf node or anything with attribute access)
and returns plain library objects; recipes stay short and read top to bottom.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from dinowm_rl.data import (DatasetSpec, FrameskipWindows, LatentCache, Normalizer, TrajectoryDataset,
                            build_latent_cache, generate_dataset, split_episodes)
from dinowm_rl.encoders import FrozenEncoder, make_encoder
from dinowm_rl.envs import ENVS, make_env
from dinowm_rl.errors import CheckpointError
from dinowm_rl.models import DinoWorldModel, WorldModelConfig
from dinowm_rl.train import TrainConfig, Trainer, WindowBatcher, export_safetensors, load_checkpoint
from dinowm_rl.train.checkpoint import LAST

log = logging.getLogger(__name__)


def _plain(node):
    try:
        from omegaconf import OmegaConf

        return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
    except ImportError:  # pragma: no cover
        return node


def dataset_spec(cfg) -> DatasetSpec:
    return DatasetSpec(env=cfg.env.name, n_episodes=cfg.data.n_episodes, steps=cfg.data.steps,
                       seed=cfg.seed, render_size=cfg.env.render_size, env_options=_plain(cfg.env.options) or {})


def prepare_dataset(cfg, generate: bool = True) -> TrajectoryDataset:
    """Generate the dataset (or reuse a complete one with the same spec) and open it."""
    if generate:
        return generate_dataset(dataset_spec(cfg), Path(cfg.data.dir), progress=cfg.progress)
    return TrajectoryDataset(cfg.data.dir)


def build_encoder(cfg, device: torch.device | str = "cpu") -> FrozenEncoder:
    e = cfg.encoder
    return make_encoder(e.name, resolution=e.resolution, weights=str(e.weights), seed=cfg.seed,
                        mean=tuple(e.mean), std=tuple(e.std)).to(device)


def prepare_latents(cfg, dataset: TrajectoryDataset, encoder: FrozenEncoder, build: bool = True):
    """The on-disk latent cache (built once), or on-the-fly encoding when ``encoder.cache=false``."""
    if not cfg.encoder.cache:
        from dinowm_rl.data.latent_cache import EncodedOnTheFly

        return EncodedOnTheFly(dataset, encoder)
    if build:
        return build_latent_cache(dataset, encoder, batch_size=cfg.encoder.batch_size, progress=cfg.progress)
    from dinowm_rl.data.latent_cache import cache_path

    return LatentCache(cache_path(dataset, encoder))


@dataclass
class Splits:
    train_episodes: torch.Tensor
    val_episodes: torch.Tensor
    train_windows: FrameskipWindows
    val_windows: FrameskipWindows
    action_norm: Normalizer
    proprio_norm: Normalizer


def make_splits(cfg, dataset: TrajectoryDataset) -> Splits:
    """Split by trajectory and fit normalisers on the training trajectories only."""
    train_ep, val_ep = split_episodes(dataset.n_episodes, cfg.data.val_fraction, cfg.seed)
    h, fs = cfg.model.history, cfg.env.frameskip
    windows = [FrameskipWindows(dataset.episode_starts, dataset.episode_len, ep, h, fs) for ep in (train_ep, val_ep)]
    rows = (dataset.episode_starts[train_ep][:, None] + torch.arange(dataset.episode_len)).reshape(-1)
    action_rows = rows[(rows - dataset.episode_starts[0]) % dataset.episode_len < dataset.episode_len - 1]
    return Splits(train_ep, val_ep, *windows,
                  action_norm=Normalizer.fit(dataset.actions[action_rows]),
                  proprio_norm=Normalizer.fit(dataset.proprio[rows]))


def world_model_config(cfg, encoder: FrozenEncoder) -> WorldModelConfig:
    env_cls = ENVS.get(cfg.env.name)
    m = cfg.model
    return WorldModelConfig(
        emb_dim=encoder.emb_dim, num_patches=encoder.num_patches, history=m.history,
        action_dim=cfg.env.frameskip * env_cls.action_dim, proprio_dim=env_cls.proprio_dim,
        action_emb_dim=m.action_emb_dim, proprio_emb_dim=m.proprio_emb_dim, depth=m.depth, heads=m.heads,
        dim_head=m.dim_head, mlp_dim=m.mlp_dim, dropout=m.dropout,
    )


def train_world_model(cfg, dataset, latents, splits: Splits, encoder: FrozenEncoder, device) -> tuple[DinoWorldModel, Trainer]:
    """Train (or resume) the predictor; checkpoints land in ``${out_dir}/checkpoints``."""
    torch.manual_seed(cfg.seed)
    model = DinoWorldModel(world_model_config(cfg, encoder))
    t = cfg.train
    tcfg = TrainConfig(epochs=t.epochs, batch_size=t.batch_size, lr_predictor=t.lr_predictor,
                       lr_embeddings=t.lr_embeddings, weight_decay=t.weight_decay, grad_clip=t.grad_clip,
                       max_steps_per_epoch=t.max_steps_per_epoch, val_max_batches=t.val_max_batches,
                       checkpoint_every=t.checkpoint_every, seed=cfg.seed, device=str(device))
    batcher = lambda w: WindowBatcher(w, latents, dataset.actions, dataset.proprio,  # noqa: E731
                                      splits.action_norm, splits.proprio_norm, device)
    extra = {
        "config": _plain(cfg),
        "normalizers": {"action": splits.action_norm.to_dict(), "proprio": splits.proprio_norm.to_dict()},
        "encoder": {"name": encoder.info.name, "weights_id": encoder.info.weights_id,
                    "resolution": encoder.info.resolution},
    }
    trainer = Trainer(model, batcher(splits.train_windows), batcher(splits.val_windows), tcfg,
                      Path(cfg.out_dir) / "checkpoints", extra, progress=cfg.progress)
    trainer.fit(resume=cfg.train.resume)
    export_safetensors(trainer.dir, trainer.state())
    return model.eval(), trainer


def load_world_model(path: str | Path, device="cpu", encoder: FrozenEncoder | None = None) -> tuple[DinoWorldModel, dict]:
    """A trained model from ``last.pt`` on any device, plus the checkpoint's metadata.

    With ``encoder``, refuse a checkpoint trained on other latents (encoder, weights or resolution).
    """
    payload = load_checkpoint(Path(path), map_location=device)
    trained_on = payload.get("encoder", {})
    if encoder is not None and trained_on:
        now = {"name": encoder.info.name, "weights_id": encoder.info.weights_id, "resolution": encoder.info.resolution}
        if now != trained_on:
            raise CheckpointError(
                f"checkpoint {str(path)!r} was trained on encoder latents {trained_on}, but the config gives {now}; "
                f"set encoder.name/encoder.weights/encoder.resolution to match it."
            )
    model = DinoWorldModel(WorldModelConfig(**payload["world_model_config"]))
    model.load_state_dict(payload["model"])
    return model.to(device).eval(), payload


def checkpoint_path(cfg) -> Path:
    """``eval.checkpoint`` if set, else this run's ``${out_dir}/checkpoints/last.pt``."""
    chosen = cfg.eval.get("checkpoint")
    return Path(chosen) if chosen else Path(cfg.out_dir) / "checkpoints" / LAST


def normalized_action_bounds(cfg, action_norm: Normalizer) -> tuple[torch.Tensor, torch.Tensor]:
    """The raw env's action box, tiled over the frameskip and mapped to normalised token units."""
    spec = make_env(cfg.env.name, render_size=8, **(_plain(cfg.env.options) or {})).action_spec
    low = spec.space.low.repeat(cfg.env.frameskip)
    high = spec.space.high.repeat(cfg.env.frameskip)
    mean, std = action_norm.mean.repeat(cfg.env.frameskip), action_norm.std.repeat(cfg.env.frameskip)
    return (low - mean) / std, (high - mean) / std
