"""Config checks: a wrong type or range fails before any work starts, naming the key."""
from __future__ import annotations

import torch

from dinowm_rl.errors import ConfigError

# key -> (expected types, predicate, what is allowed)
_POS_INT = ((int,), lambda v: v > 0, "a positive integer")
_NONNEG_INT = ((int,), lambda v: v >= 0, "a non-negative integer")
_POS_FLOAT = ((int, float), lambda v: v > 0, "a positive number")
_NONNEG_FLOAT = ((int, float), lambda v: v >= 0, "a non-negative number")
_FRACTION = ((int, float), lambda v: 0 < v < 1, "a number strictly between 0 and 1")
_BOOL = ((bool,), lambda v: True, "true or false")

SCHEMA = {
    "seed": _NONNEG_INT,
    "env.render_size": _POS_INT,
    "env.frameskip": _POS_INT,
    "env.alpha": _NONNEG_FLOAT,
    "env.goal_offset": _POS_INT,
    "encoder.resolution": _POS_INT,
    "encoder.batch_size": _POS_INT,
    "encoder.cache": _BOOL,
    "data.n_episodes": ((int,), lambda v: v >= 2, "an integer >= 2 (train and validation need one each)"),
    "data.steps": _POS_INT,
    "data.val_fraction": _FRACTION,
    "model.history": _POS_INT,
    "model.depth": _POS_INT,
    "model.heads": _POS_INT,
    "model.dim_head": _POS_INT,
    "model.mlp_dim": _POS_INT,
    "model.dropout": ((int, float), lambda v: 0 <= v < 1, "a number in [0, 1)"),
    "model.action_emb_dim": _POS_INT,
    "model.proprio_emb_dim": _POS_INT,
    "train.epochs": _NONNEG_INT,
    "train.batch_size": _POS_INT,
    "train.lr_predictor": _POS_FLOAT,
    "train.lr_embeddings": _POS_FLOAT,
    "train.weight_decay": _NONNEG_FLOAT,
    "train.grad_clip": _NONNEG_FLOAT,
    "train.max_steps_per_epoch": _NONNEG_INT,
    "train.val_max_batches": _NONNEG_INT,
    "train.checkpoint_every": _NONNEG_INT,
    "train.resume": _BOOL,
    "eval.n_episodes": _POS_INT,
    "eval.budget": _POS_INT,
    "eval.actions_per_plan": _POS_INT,
    "eval.parallel": _POS_INT,
    "eval.video_episodes": _NONNEG_INT,
    "eval.random_baseline": _BOOL,
    "planner.precision": ((str,), lambda v: v in ("fp32", "bf16"), "'fp32' or 'bf16'"),
    "progress": _BOOL,
}


def lookup(cfg, dotted: str):
    node = cfg
    for part in dotted.split("."):
        if part not in node:
            raise ConfigError(f"config key {dotted!r} is missing; add it to the config or pass `{dotted}=...`.")
        node = node[part]
    return node


def validate_config(cfg) -> None:
    """Check every key of :data:`SCHEMA`, plus the cross-field constraints."""
    for key, (types, ok, allowed) in SCHEMA.items():
        value = lookup(cfg, key)
        if isinstance(value, bool) and bool not in types:
            ok_type = False
        else:
            ok_type = isinstance(value, types)
        if not ok_type or not ok(value):
            raise ConfigError(f"config key {key!r} must be {allowed}, got {value!r} ({type(value).__name__}).")
    if cfg.encoder.resolution % 14:
        raise ConfigError(f"config key 'encoder.resolution' must be a multiple of 14 (patch size), got {cfg.encoder.resolution}.")
    if cfg.eval.budget % cfg.env.frameskip:
        raise ConfigError(
            f"config key 'eval.budget' ({cfg.eval.budget} env steps) must be a multiple of env.frameskip={cfg.env.frameskip}."
        )
    if cfg.eval.actions_per_plan > cfg.planner.horizon:
        raise ConfigError(
            f"config key 'eval.actions_per_plan'={cfg.eval.actions_per_plan} exceeds planner.horizon={cfg.planner.horizon}."
        )
    if cfg.eval.actions_per_plan > 1 and cfg.planner.name == "cem":
        raise ConfigError(
            "config key 'eval.actions_per_plan' > 1 needs the whole plan: torchrl's CEMPlanner (planner=cem) returns "
            "only the first action; use planner=cem_plan (the same CEM, keeping its plan)."
        )
    if cfg.env.goal_offset > cfg.data.steps:
        raise ConfigError(f"config key 'env.goal_offset'={cfg.env.goal_offset} exceeds data.steps={cfg.data.steps}.")
    if cfg.model.history * cfg.env.frameskip >= cfg.data.steps + 1:
        raise ConfigError(
            f"config key 'data.steps'={cfg.data.steps} is too short for model.history={cfg.model.history} x "
            f"env.frameskip={cfg.env.frameskip}; raise data.steps."
        )


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"config key 'device' must be auto, cpu, cuda or cuda:N, got {name!r}.") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("config key 'device' asks for cuda but no GPU is visible; use device=cpu or auto.")
    return device
