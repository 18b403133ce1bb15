"""The stages a recipe composes: data -> latents -> trained world model -> planning env.

Each function takes the validated :class:`~dinowm_rl.config.RunConfig` and returns plain
library objects; recipes stay short and read top to bottom. :func:`preflight` runs every check
that needs no data before any stage starts, so a typo in a planner option fails in a second,
not after 100 epochs.
"""
from __future__ import annotations

import dataclasses
import inspect
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from dinowm_rl.config import DecoderConfig, RunConfig, build_section, check_entry_options
from dinowm_rl.data import (DatasetSpec, FrameskipWindows, Normalizer, StandardizedLatents, TrajectoryDataset,
                            build_latent_cache, fit_latent_normalizer,
                            generate_dataset, split_episodes)
from dinowm_rl.data.atomic import check_replaceable, mark_owned
from dinowm_rl.data.dataset import DATASET_KIND
from dinowm_rl.data.latent_cache import EncodedOnTheFly, open_latent_cache
from dinowm_rl.encoders import FrozenEncoder, encoder_factory, make_encoder
from dinowm_rl.envs import ENVS, make_env
from dinowm_rl.errors import CheckpointError, ConfigError, DataError, UnknownNameError
from dinowm_rl.models.observation import Observer
from dinowm_rl.models.registry import MODELS, ModelDims
from dinowm_rl.planners.registry import PLANNERS, planner_config
from dinowm_rl.runtime import resolve_precision
from dinowm_rl.train import Trainer, WindowBatcher, export_safetensors, load_checkpoint
from dinowm_rl.train.checkpoint import LAST
from dinowm_rl.train.distributed import World

log = logging.getLogger(__name__)
RUN_KIND = "run"
ENCODER_COMMON = ("resolution", "weights", "seed", "mean", "std")  # EncoderConfig fields every factory takes
#: what Hydra writes into ``out_dir`` before our code runs (not foreign files): its folder and the job's log
HYDRA_FILES = ("hydra", "*.log")
#: outputs of the evaluate stage; a run that may replace them first marks the old ones stale
EVAL_OUTPUTS = ("results.json", "planning.gif", "imagination.png", "latent_error.png", "planning_imagined.gif",
                "image_metrics.md", "image_metrics.csv", "image_metrics.json")
TRAIN_OUTPUTS = ("losses.png",)


# -- checks before any work ---------------------------------------------------------------------
def check_choices(cfg: RunConfig) -> None:
    """The registry names and their options (env, encoder, model, decoder, planner, eval mode): the
    checks that read neither folders nor checkpoints, so any recipe can run them first."""
    env_cls = ENVS.get(cfg.env.name)
    check_entry_options("env", env_cls.__init__, cfg.env_options, skip=("self", "render_size", "seed"))
    check_entry_options("env.eval_options", env_cls.__init__, cfg.env.eval_options, skip=("self", "render_size", "seed"))
    try:  # option values: the env's constructor checks them (cheap: no episode is run)
        train_env = make_env(cfg.env.name, render_size=cfg.env.render_size, **cfg.env_options)
        eval_env = make_eval_env(cfg) if cfg.env.eval_options else train_env
    except (ValueError, TypeError) as err:
        raise ConfigError(f"env={cfg.env.name}: {err}") from None
    for dim in ("action_dim", "proprio_dim"):  # the world model trained on one plans in the other
        if getattr(train_env, dim) != getattr(eval_env, dim):
            raise ConfigError(f"config key 'env.eval_options'={cfg.env.eval_options} changes the env's {dim} "
                              f"({getattr(train_env, dim)} -> {getattr(eval_env, dim)}); the world model needs it unchanged.")
    train_env.close()
    if eval_env is not train_env:
        eval_env.close()
    check_entry_options("encoder", encoder_factory(cfg.encoder.name), cfg.encoder_options, skip=ENCODER_COMMON)
    check_encoder_values(cfg)
    model_entry = MODELS.get(cfg.model.name)
    options = model_options(cfg)
    if model_entry.inputs == "pixels":
        if cfg.decoder.name != "none":  # before training, not after it (train_frame_decoder would refuse)
            raise ConfigError(f"config key 'decoder'={cfg.decoder.name} decodes frozen-encoder latents; "
                              f"model={cfg.model.name} learns its own encoder from pixels and has none. "
                              f"Drop the decoder (decoder=none).")
        model_entry.check_frames(options, cfg.env.render_size)  # e.g. dreamerv3's conv stages halve the frame evenly
    entry = PLANNERS.get(cfg.planner["name"])
    planner_config(cfg.planner["name"], planner_options(cfg))
    if cfg.eval.mode == "open_loop" and not entry.returns_plan:
        raise ConfigError(
            f"config key 'eval.mode'=open_loop executes a whole plan; planner={cfg.planner['name']} returns only "
            f"its first action (torchrl's CEMPlanner). Use planner=cem_plan (the same CEM, keeping its plan)."
        )
    if cfg.eval.actions_per_plan > 1 and not entry.returns_plan:
        raise ConfigError(
            f"config key 'eval.actions_per_plan'={cfg.eval.actions_per_plan} needs a planner that returns its whole "
            f"plan; planner={cfg.planner['name']} returns only the first action (torchrl's CEMPlanner). Use "
            f"planner=cem_plan (the same CEM, keeping its plan)."
        )


def preflight(cfg: RunConfig) -> None:
    """Every check that needs no data: names, options, folders, checkpoints. Raises user errors."""
    check_choices(cfg)
    # Folders: every read-only check first, so that a refused run creates nothing.
    out, data_dir = Path(cfg.out_dir), Path(cfg.data.dir)
    check_replaceable(out, RUN_KIND, "out_dir", ignore=HYDRA_FILES)
    check_replaceable(data_dir, DATASET_KIND, "data.dir")
    if os.path.abspath(data_dir) == os.getcwd():  # even empty: replacing it would pull the floor away
        raise ConfigError("config key 'data.dir' is the current folder; a dataset needs a folder of its own.")
    _check_creatable(out, "out_dir")
    _check_creatable(data_dir.parent, "data.dir")
    stages = set(cfg.stages)
    last = Path(cfg.out_dir) / "checkpoints" / LAST
    if "train" in stages and last.exists():
        if not cfg.train.resume:
            raise ConfigError(
                f"out_dir={cfg.out_dir!r} already holds a trained checkpoint ({last}); pass train.resume=true to "
                f"continue it, choose another out_dir, or drop `train` from the stages to plan with it."
            )
        check_checkpoint_matches(last, cfg, for_resume=True)
    if "train" not in stages and "evaluate" in stages:
        check_checkpoint_matches(checkpoint_path(cfg), cfg, for_resume=False)
        for i in range(1, cfg.train.ensemble):  # the ensemble's other members sit beside member 0
            member = member_checkpoint(checkpoint_path(cfg), i)
            if not member.is_file():
                raise ConfigError(
                    f"config key 'train.ensemble'={cfg.train.ensemble} plans with {cfg.train.ensemble} world models, "
                    f"but member {i} is missing ({member}); train them with the same train.ensemble, or set "
                    f"train.ensemble to the number trained.")
            check_checkpoint_matches(member, cfg, for_resume=False)
    _creatable(out, "out_dir")  # all checks passed: now create
    mark_owned(out, RUN_KIND)
    _creatable(data_dir.parent, "data.dir")


def model_options(cfg: RunConfig):
    """The chosen model entry's options dataclass, checked (unknown keys name `model.<key>`)."""
    return build_section(MODELS.get(cfg.model.name).options, cfg.model_options, "model")


def planner_options(cfg: RunConfig) -> dict:
    """The planner group without its name: the chosen planner entry's own options."""
    return {k: v for k, v in cfg.planner.items() if k != "name"}


def _creatable(folder: Path, key: str) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"config key {key!r}: cannot create {str(folder)!r} ({err.strerror}); choose a writable path.") from None


def planner_config_of(cfg: RunConfig):
    """The validated options dataclass of the configured planner."""
    return planner_config(cfg.planner["name"], planner_options(cfg))


def oracle_config(cfg: RunConfig):
    """The simulator-CEM oracle with the configured planner's search sizes where it has them
    (horizon, samples, elites, iterations), so that its row answers "is the model or the planner
    the limit?"; sampling seeded by ``eval.seed``; :func:`oracle_workers` processes roll candidates out."""
    from dinowm_rl.planners.oracle import OracleConfig

    sizes = {k: v for k, v in planner_options(cfg).items() if k in ("horizon", "num_candidates", "top_k", "optim_steps")}
    return OracleConfig(**sizes, seed=cfg.eval.seed, cost=cfg.eval.planning_cost,
                        horizon_to_budget=cfg.eval.horizon_to_budget, pool=oracle_workers(cfg))


def oracle_workers(cfg: RunConfig) -> int:
    """``eval.oracle_workers``, or for 0 one per core this process may use, up to 4: the processes
    that roll the oracles' candidates out (the plans do not depend on it)."""
    if cfg.eval.oracle_workers:
        return cfg.eval.oracle_workers
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(4, cores))


def _check_creatable(folder: Path, key: str) -> None:
    """Raise unless ``folder`` exists or its nearest existing ancestor is a writable folder."""
    p = Path(os.path.abspath(folder))
    while not p.exists():
        p = p.parent
    if not p.is_dir() or not os.access(p, os.W_OK | os.X_OK):
        what = "not a folder" if not p.is_dir() else "not writable"
        raise ConfigError(f"config key {key!r}: cannot create {str(folder)!r} ({str(p)!r} is {what}); "
                          f"choose a writable path.")


#: config keys a trained model depends on: a checkpoint must agree on all of them
MODEL_KEYS = ("model", "model_options", "env.name", "env.frameskip", "encoder.name", "encoder.weights",
              "encoder.resolution", "encoder.mean", "encoder.std", "encoder_options")
#: ... for a model that learns its own encoder from pixels: the frames' size, not the unused ``encoder.*``
PIXEL_MODEL_KEYS = ("model", "model_options", "env.name", "env.frameskip", "env.render_size")
#: resuming also continues the same data and batch order
RESUME_EXTRA_KEYS = ("env_options", "seed", "data.n_episodes", "data.steps", "data.val_fraction", "env.render_size",
                     "train.batch_size", "train.max_steps_per_epoch", "decoder.joint", "decoder.loss_into_predictor")


def checkpoint_keys(cfg: RunConfig, for_resume: bool) -> tuple[str, ...]:
    """The config keys a checkpoint of ``cfg``'s model must agree on (to plan with it, or to resume it)."""
    model_keys = MODEL_KEYS if uses_frozen_encoder(cfg.model.name) else PIXEL_MODEL_KEYS
    extra = tuple(k for k in RESUME_EXTRA_KEYS if k not in model_keys) if for_resume else ()
    return model_keys + extra


def _lookup(tree: dict, dotted: str):
    node = tree
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return "<absent>"
        node = node[part]
    return node


def _flatten(prefix: str, value) -> dict:
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            out.update(_flatten(f"{prefix}.{k}", v))
        return out
    return {prefix: value}


def _user_key(key: str) -> str:
    """``model_options.depth`` -> ``model.depth``: the key as the user writes it."""
    for group in ("model", "env", "encoder"):
        key = key.replace(f"{group}_options.", f"{group}.", 1)
    return key


def _option_defaults(saved: dict) -> dict:
    """``{"model_options.<key>": default}`` of the checkpoint's model entry's options dataclass,
    ``{"encoder_options.<key>": default}`` of its encoder factory's keyword arguments, and
    ``{"decoder.<key>": default}`` of the decoder section.

    An option added after a checkpoint was written is absent from that checkpoint; its default
    is, by the rule every new option follows, the behaviour the checkpoint was trained with."""
    defaults = {f"decoder.{f.name}": f.default for f in dataclasses.fields(DecoderConfig)
                if f.default is not dataclasses.MISSING}
    try:
        factory = encoder_factory(saved.get("encoder", {}).get("name", "dinov2_vits14"))
        defaults.update({f"encoder_options.{n}": p.default for n, p in inspect.signature(factory).parameters.items()
                         if n not in ENCODER_COMMON and p.default is not inspect.Parameter.empty})
    except UnknownNameError:  # an unknown encoder name is reported by the comparison itself
        pass
    try:
        entry = MODELS.get(saved.get("model", {}).get("name", "dinowm"))
    except UnknownNameError:  # an unknown model name is reported by the comparison itself
        return defaults
    return {**defaults, **{f"model_options.{f.name}": f.default for f in dataclasses.fields(entry.options)
                           if f.default is not dataclasses.MISSING}}


def check_checkpoint_matches(path: Path, cfg: RunConfig, for_resume: bool) -> dict:
    """Load ``path`` and refuse it if it was trained with other model-relevant settings."""
    payload = load_checkpoint(path, mmap=True)  # only its config is read here; tensors are loaded later
    saved, now = payload["config"], dataclasses.asdict(cfg)
    defaults = _option_defaults(saved)
    differ = []
    for key in checkpoint_keys(cfg, for_resume):
        a, b = _flatten(key, _lookup(saved, key)), _flatten(key, _lookup(now, key))
        for k in sorted(set(a) | set(b)):
            mine, theirs = a.get(k, "<absent>"), b.get(k, "<absent>")
            if mine == "<absent>" and k in defaults and theirs == defaults[k]:
                continue  # an option added after this checkpoint, at its default: the behaviour it was trained with
            if mine != theirs:
                differ.append(f"{_user_key(k)}: checkpoint {mine!r}, config {theirs!r}")
    if differ:
        fix = ("resume with the same settings, or train into a new out_dir" if for_resume
               else "set the same values (e.g. the same preset), or point eval.checkpoint at a matching checkpoint")
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained with other settings than the config ({'; '.join(differ[:4])}"
            f"{'; ...' if len(differ) > 4 else ''}); {fix}."
        )
    return payload


def mark_stale(out: Path, names: tuple[str, ...]) -> list[str]:
    """Rename earlier outputs ``x.ext`` to ``x.stale.ext`` before a stage that replaces them,
    so that a run failing half-way never leaves old results looking current."""
    moved = []
    for name in names:
        path = out / name
        if path.exists():
            stem, dot, ext = name.partition(".")
            os.replace(path, out / f"{stem}.stale{dot}{ext}")
            moved.append(name)
    if moved:
        log.info("marked earlier %s in %s stale (*.stale.*): this run replaces them", ", ".join(moved), out)
    return moved


# -- data ---------------------------------------------------------------------------------------
def dataset_spec(cfg: RunConfig) -> DatasetSpec:
    return DatasetSpec(env=cfg.env.name, n_episodes=cfg.data.n_episodes, steps=cfg.data.steps,
                       seed=cfg.seed, render_size=cfg.env.render_size, env_options=dict(cfg.env_options))


_SPEC_KEYS = {"env": "env.name", "n_episodes": "data.n_episodes", "steps": "data.steps", "seed": "seed",
              "render_size": "env.render_size", "env_options": "env (options)"}


def generate(cfg: RunConfig) -> TrajectoryDataset:
    """Generate the dataset (or reuse a complete one with the same spec)."""
    return generate_dataset(dataset_spec(cfg), Path(cfg.data.dir), progress=cfg.progress, workers=cfg.data.workers)


def open_dataset(cfg: RunConfig) -> TrajectoryDataset:
    """The dataset on disk, refused unless it was generated with exactly this config's spec."""
    dataset = TrajectoryDataset(cfg.data.dir)
    wanted = dataset_spec(cfg).to_dict()
    found = dataset.spec.to_dict()
    differ = [f"{_SPEC_KEYS[k]}: dataset {found[k]!r}, config {wanted[k]!r}" for k in wanted if wanted[k] != found[k]]
    if differ:
        raise DataError(
            f"dataset at {cfg.data.dir!r} was generated with other settings ({'; '.join(differ)}); set them to match, "
            f"or choose a new data.dir and include the `generate` stage."
        )
    return dataset


def check_encoder_values(cfg: RunConfig) -> None:
    """The encoder's own checks of its values (``encoder.resolution``, options such as ``grid``),
    run before any work: the encoder is built on the ``meta`` device with untrained weights, which
    allocates nothing and reads no file. Its weights are checked when the encoder is really built."""
    quiet = logging.getLogger("dinowm_rl.encoders.weights")
    level, quiet.level = quiet.level, logging.ERROR  # the 'untrained weights' warning is not this run's
    try:
        with torch.device("meta"):
            _configured_encoder(cfg, weights="random")
    except ConfigError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(f"encoder={cfg.encoder.name}: {err}") from None
    finally:
        quiet.level = level


def build_encoder(cfg: RunConfig, device: torch.device | str = "cpu") -> FrozenEncoder:
    """The configured frozen encoder; unset (null) resolution, mean and std take the encoder's own."""
    return _configured_encoder(cfg, weights=str(cfg.encoder.weights)).to(device)


def uses_frozen_encoder(model: str) -> bool:
    """Whether `MODELS` entry ``model`` reads frames through the frozen encoder (``encoder.*``), or
    learns its own encoder from the pixels (the DreamerV3-, TD-MPC2- and IRIS-style baselines).

    Examples:
        >>> uses_frozen_encoder("dinowm"), uses_frozen_encoder("dreamerv3")
        (True, False)
    """
    return MODELS.get(model).inputs == "latents"


def model_encoder(cfg: RunConfig, device: torch.device | str = "cpu") -> FrozenEncoder | None:
    """:func:`build_encoder` for a model that reads the frozen encoder's latents; None for one that
    learns its own encoder from pixels, whose runs then never build the frozen encoder nor read its
    weights (``encoder.weights`` may name a file this machine lacks)."""
    return build_encoder(cfg, device) if uses_frozen_encoder(cfg.model.name) else None


def _configured_encoder(cfg: RunConfig, weights: str) -> FrozenEncoder:
    """``make_encoder`` with the config's encoder name, resolution, normalisation and options."""
    e = cfg.encoder
    as_tuple = lambda v: tuple(v) if v is not None else None  # noqa: E731
    return make_encoder(e.name, resolution=e.resolution, weights=weights, seed=cfg.seed,
                        mean=as_tuple(e.mean), std=as_tuple(e.std), **cfg.encoder_options)


def encode(cfg: RunConfig, dataset: TrajectoryDataset, encoder: FrozenEncoder | None, world: World | None = None):
    """Build the on-disk latent cache and return it (checked), or None when ``encoder.cache=false``.
    Under torchrun every rank calls it and encodes its share of the frames."""
    world = world if world is not None else World()
    if not uses_frozen_encoder(cfg.model.name):
        log.info("model=%s trains on pixels: no latent cache to encode", cfg.model.name)
        return None
    if cfg.encoder.cache:
        cache = build_latent_cache(dataset, encoder, batch_size=cfg.encoder.batch_size,
                                   progress=cfg.progress and world.is_main, world=world)
        return standardized(cfg, dataset, cache)
    log.info("encoder.cache=false: frames are encoded on the fly while training; nothing to encode")
    return None


def open_latents(cfg: RunConfig, dataset: TrajectoryDataset, encoder: FrozenEncoder | None):
    """The checked latent cache, on-the-fly encoding when ``encoder.cache=false``, or None for a
    pixel-space model (it trains on the dataset's frames)."""
    if not uses_frozen_encoder(cfg.model.name):
        return None
    if not cfg.encoder.cache:
        return standardized(cfg, dataset, EncodedOnTheFly(dataset, encoder))
    return standardized(cfg, dataset, open_latent_cache(dataset, encoder))


def standardized(cfg: RunConfig, dataset: TrajectoryDataset, latents):
    """``latents`` as the model reads them: through a normaliser fitted on the training episodes'
    frames when ``model.latent_norm`` is ``standardize`` (per feature) or ``scale`` (per-feature mean,
    one shared scale), as :class:`StandardizedLatents`; else unchanged. The fit is deterministic
    (evenly spaced frames), so every stage and rank gets the same."""
    mode = getattr(model_options(cfg), "latent_norm", "none")
    if mode not in ("standardize", "scale"):
        return latents
    train = split(cfg, len(dataset.episode_starts)).train_episodes
    rows = (dataset.episode_starts[train][:, None] + torch.arange(dataset.episode_len)).reshape(-1)
    normalizer = fit_latent_normalizer(latents, rows, shared_scale=mode == "scale")
    log.info("model.latent_norm=%s: latents normalised (mean |mu| %.3g, std in [%.3g, %.3g])", mode,
             float(normalizer.mean.abs().mean()), float(normalizer.std.min()), float(normalizer.std.max()))
    return StandardizedLatents(latents, normalizer)


@dataclass
class Splits:
    train_episodes: torch.Tensor
    val_episodes: torch.Tensor


def split(cfg: RunConfig, n_episodes: int) -> Splits:
    """Train/validation split by trajectory (needs no data, only the episode count)."""
    return Splits(*split_episodes(n_episodes, cfg.data.val_fraction, cfg.seed))


def fit_normalizers(dataset: TrajectoryDataset, train_episodes: torch.Tensor) -> tuple[Normalizer, Normalizer]:
    """Action and proprio statistics of the training trajectories only."""
    rows = (dataset.episode_starts[train_episodes][:, None] + torch.arange(dataset.episode_len)).reshape(-1)
    action_rows = rows[(rows - dataset.episode_starts[0]) % dataset.episode_len < dataset.episode_len - 1]
    return Normalizer.fit(dataset.actions[action_rows]), Normalizer.fit(dataset.proprio[rows])


# -- model ---------------------------------------------------------------------------------------
#: member i of an ensemble (``train.ensemble``) starts from seed ``seed + ENSEMBLE_SEED_STRIDE * i``
ENSEMBLE_SEED_STRIDE = 7919


def member_checkpoint(checkpoint: str | Path, member: int) -> Path:
    """Where ensemble member ``member`` is saved, given member 0's ``last.pt``: beside it, in
    ``member<i>/`` (member 0 is ``checkpoint`` itself).

    Examples:
        >>> member_checkpoint("runs/x/checkpoints/last.pt", 2).as_posix()
        'runs/x/checkpoints/member2/last.pt'
    """
    checkpoint = Path(checkpoint)
    return checkpoint if member == 0 else checkpoint.parent / f"member{member}" / checkpoint.name


def train_world_model(cfg: RunConfig, dataset: TrajectoryDataset, latents, splits: Splits,
                      encoder: FrozenEncoder | None, device, world: World | None = None, member: int = 0) -> Trainer:
    """Train (or resume) the configured `MODELS` entry; checkpoints land in ``${out_dir}/checkpoints``.

    ``member`` > 0: ensemble member ``member`` (``train.ensemble``), on the same data, split and
    normalisers, from seed ``seed + ENSEMBLE_SEED_STRIDE * member`` (initialisation and batch order),
    saved in ``checkpoints/member<i>/`` and logged under ``logs/train-member<i>``.

    ``latents`` feed latent-space models; pixel-space models (``entry.inputs == "pixels"``) read
    the dataset's frames instead, through the same frameskip windows. Under torchrun (``world``
    of several ranks) every rank builds the same initial model from ``seed``, then draws its own
    dropout masks (seed + rank); rank 0 alone logs, exports and writes checkpoints.
    """
    world = world if world is not None else World()
    seed = cfg.seed + ENSEMBLE_SEED_STRIDE * member
    torch.manual_seed(seed)
    entry = MODELS.get(cfg.model.name)
    frames = latents if entry.inputs == "latents" else dataset.pixels
    action_norm, proprio_norm = fit_normalizers(dataset, splits.train_episodes)
    dims = ModelDims(frame_shape=tuple(frames.shape[1:]), action_dim=cfg.env.frameskip * dataset.actions.shape[-1],
                     proprio_dim=dataset.proprio.shape[-1])
    model = entry.build(model_options(cfg), dims, cfg.model.history)
    if world.distributed:
        torch.manual_seed(seed + 1_000_003 * world.rank)  # each rank its own dropout stream
    h, fs = cfg.model.history, cfg.env.frameskip

    # decoder.joint=true: trained in these steps (with member 0 only: the decoder shows one model's imagination)
    joint = joint_decoder(cfg, entry, model, latents, dataset) if member == 0 else None

    def batcher(episodes):
        # H + 1 frames (plus model.rollout_steps for dinowm): FrameskipWindows counts the frames after the first
        windows = FrameskipWindows(dataset.episode_starts, dataset.episode_len, episodes,
                                   entry.window_frames(model, h) - 1, fs)
        return WindowBatcher(windows, frames, dataset.actions, dataset.proprio, action_norm, proprio_norm, device,
                             pixels=dataset.pixels if joint else None)

    extra = {
        "config": dataclasses.asdict(cfg),
        "normalizers": {"action": action_norm.to_dict(), "proprio": proprio_norm.to_dict(),
                        **({"latent": latents.normalizer.to_dict()} if isinstance(latents, StandardizedLatents) else {})},
        # load_world_model compares its cache_key; empty for a pixel-space model (no frozen encoder)
        "encoder": encoder.info.describe() if encoder is not None else {},
        "frameskip": fs,
        "dataset": {"fingerprint": dataset.fingerprint(), **dataset.spec.to_dict()},
        "ensemble_member": member,
    }
    if cfg.train.compile:
        compile_model(model)
    trainer = Trainer(model, entry, batcher(splits.train_episodes), batcher(splits.val_episodes), cfg.train,
                      seed=seed, device=str(device),
                      checkpoint_dir=member_checkpoint(Path(cfg.out_dir) / "checkpoints" / LAST, member).parent,
                      extra=extra, progress=cfg.progress and world.is_main,
                      logger=make_logger(cfg, member) if world.is_main else None, world=world,
                      **(joint or {}))
    trainer.fit(resume=cfg.train.resume)
    state = trainer.state()  # a collective under torchrun: every rank calls it
    if world.is_main:
        export_safetensors(trainer.dir, state)
        if joint:
            save_joint_decoder(cfg, trainer, latents, dataset, splits, device)
    return trainer


def joint_decoder(cfg: RunConfig, entry, model, latents, dataset: TrajectoryDataset) -> dict | None:
    """``decoder.joint=true``: the Trainer's options that train the decoder in the predictor's
    steps (:class:`~dinowm_rl.models.decoder.JointDecoderLoss`); None otherwise. The decoder is
    initialised from ``seed + 1`` inside a forked RNG, so the predictor's stream is untouched."""
    d = cfg.decoder
    if d.name == "none" or not d.joint:
        return None
    from dinowm_rl.models.decoder import JointDecoderLoss, TransposedConvDecoder

    if latents is None:
        raise ConfigError(f"decoder={d.name} decodes frame latents; model={cfg.model.name} trains on pixels.")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed + 1)
        decoder = TransposedConvDecoder(latents.shape[1], latents.shape[2], int(dataset.pixels.shape[1]), d.channels)
    return {"loss_module": JointDecoderLoss(entry, model, decoder, into_predictor=d.loss_into_predictor),
            "extra_modules": {"decoder": decoder},
            "extra_groups": [{"params": list(decoder.parameters()), "lr": d.lr, "weight_decay": 0.0}]}


def save_joint_decoder(cfg: RunConfig, trainer: Trainer, latents, dataset: TrajectoryDataset, splits: Splits,
                       device) -> None:
    """decoder.pt of a jointly trained decoder, in the format of :func:`train_frame_decoder`."""
    from dinowm_rl.models.decoder import reconstruction_metrics
    from dinowm_rl.train.checkpoint import save_checkpoint

    decoder = trainer.extra_modules["decoder"].eval()
    rows = (dataset.episode_starts[splits.val_episodes][:, None] + torch.arange(dataset.episode_len)).reshape(-1)
    report = {"joint": True, "loss_into_predictor": cfg.decoder.loss_into_predictor,
              "epochs": [{"epoch": e["epoch"], "val_decoder_loss": e.get("val_decoder_loss"),
                          "val_world_model_loss": e.get("val_world_model_loss")} for e in trainer.epoch_log],
              "val_reconstruction": reconstruction_metrics(decoder, latents, dataset.pixels, rows, device)}
    save_checkpoint(Path(cfg.out_dir) / "checkpoints" / DECODER_FILE,
                    {"config": dataclasses.asdict(cfg.decoder), "num_patches": latents.shape[1],
                     "emb_dim": latents.shape[2], "frame_size": int(dataset.pixels.shape[1]),
                     "model": decoder.state_dict(), "report": report})
    log.info("decoder (trained with the predictor, loss %s the predictor): validation reconstruction SSIM %.3f",
             "into" if cfg.decoder.loss_into_predictor else "kept out of", report["val_reconstruction"]["ssim"])


def make_logger(cfg: RunConfig, member: int = 0):
    """``train.logger`` as a TorchRL logger writing under ``${out_dir}/logs/train`` (None for
    ``none``): CSV by default (``logs/train/scalars/<name>.csv``), TensorBoard, wandb or mlflow by
    config. Scalars: ``train/loss`` per step, ``train/epoch_loss`` and ``val/*`` per epoch.
    Ensemble member ``i > 0`` logs under ``logs/train-member<i>``."""
    kind = cfg.train.logger
    if kind == "none":
        return None
    from torchrl.record.loggers import get_logger

    try:
        return get_logger(kind, logger_name=str(Path(cfg.out_dir) / "logs"),
                          experiment_name="train" if member == 0 else f"train-member{member}")
    except ImportError as err:
        package = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}.get(kind, kind)
        raise ConfigError(f"train.logger={kind} needs the {package!r} package ({err}); "
                          f"`pip install {package}` or use train.logger=csv.") from None


def compile_model(model) -> None:
    """``train.compile=true``: ``torch.compile`` the model's predictor (or the whole model) in
    place, so parameter names and checkpoints stay as they are."""
    target = getattr(model, "predictor", model)
    target.compile()
    log.info("train.compile: %s compiled with torch.compile", type(target).__name__)


DECODER_FILE = "decoder.pt"


def train_frame_decoder(cfg: RunConfig, dataset: TrajectoryDataset, latents, splits: Splits, device) -> dict:
    """Train ``decoder=transposed_conv`` on the cached (detached) latents of the training
    trajectories, after the predictor; saves ``${out_dir}/checkpoints/decoder.pt`` atomically and
    returns its report (per-epoch loss, validation SSIM/PSNR of reconstructions)."""
    from dinowm_rl.models.decoder import TransposedConvDecoder, train_decoder
    from dinowm_rl.train.checkpoint import save_checkpoint

    d = cfg.decoder
    if latents is None:
        raise ConfigError(f"decoder={d.name} decodes frame latents; model={cfg.model.name} trains on pixels.")
    decoder = TransposedConvDecoder(latents.shape[1], latents.shape[2], int(dataset.pixels.shape[1]), d.channels)

    def rows(episodes):
        return (dataset.episode_starts[episodes][:, None] + torch.arange(dataset.episode_len)).reshape(-1)

    report = train_decoder(decoder, latents, dataset.pixels, rows(splits.train_episodes), rows(splits.val_episodes),
                           d.epochs, d.batch_size, d.lr, seed=cfg.seed + 1, device=device, progress=cfg.progress)
    save_checkpoint(Path(cfg.out_dir) / "checkpoints" / DECODER_FILE,
                    {"config": dataclasses.asdict(d), "num_patches": latents.shape[1], "emb_dim": latents.shape[2],
                     "frame_size": int(dataset.pixels.shape[1]), "model": decoder.state_dict(), "report": report})
    log.info("decoder: validation reconstruction SSIM %.3f, PSNR %.1f dB", report["val_reconstruction"]["ssim"],
             report["val_reconstruction"]["psnr"])
    return report


def load_frame_decoder(path: Path, device="cpu"):
    """The decoder saved by :func:`train_frame_decoder`, and its report."""
    from dinowm_rl.models.decoder import TransposedConvDecoder

    if not Path(path).is_file():
        raise CheckpointError(f"{path}: no decoder checkpoint; train one with decoder=transposed_conv "
                              f"(stages including train), or drop the decoder with decoder=none.")
    payload = torch.load(path, map_location=device, weights_only=True)  # not a world-model checkpoint
    decoder = TransposedConvDecoder(payload["num_patches"], payload["emb_dim"], payload["frame_size"],
                                    payload["config"]["channels"])
    decoder.load_state_dict(payload["model"])
    return decoder.to(device).eval(), payload["report"]


def load_world_model(path: str | Path, device="cpu", encoder: FrozenEncoder | None = None):
    """A trained model from ``last.pt`` on any device, plus the checkpoint's metadata; the
    checkpoint names its `MODELS` entry, which rebuilds it.

    With ``encoder``, refuse a checkpoint trained on other latents: the latent cache key (encoder,
    architecture, feature kind, weights, resolution, normalisation) must be the same.
    """
    payload = load_checkpoint(Path(path), map_location=device)
    trained_on = payload.get("encoder", {})
    if encoder is not None and trained_on and not encoder.info.matches(trained_on):
        now = {k: v for k, v in encoder.info.describe().items() if k in trained_on}
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained on encoder latents {trained_on}, but the config gives {now}; "
            f"set encoder.name/encoder.weights/encoder.resolution (and the encoder's options) to match it."
        )
    entry = checkpoint_entry(payload)
    model = entry.from_config(payload["world_model_config"])
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as err:
        raise CheckpointError(f"checkpoint {str(path)!r} does not fit its own model config ({str(err)[:200]}).") from None
    return model.to(device).eval(), payload


def checkpoint_entry(payload: dict):
    """The `MODELS` entry that trained a checkpoint (checkpoints from before the baselines: ``dinowm``)."""
    return MODELS.get(payload.get("model_name", "dinowm"))


def make_model_env(payload: dict, model, encoder: FrozenEncoder | None, env, cfg: RunConfig, device):
    """The checkpoint's model as the env planners plan in, reading ``env``'s observations."""
    entry = checkpoint_entry(payload)
    action_norm, proprio_norm = (Normalizer.from_dict(payload["normalizers"][k]) for k in ("action", "proprio"))
    fs = cfg.env.frameskip
    latent_norm = payload["normalizers"].get("latent")  # model.latent_norm=standardize or scale
    observer = Observer(encoder if entry.inputs == "latents" else None, action_norm, proprio_norm, fs,
                        latent_norm=Normalizer.from_dict(latent_norm) if latent_norm else None)
    low, high = normalized_action_bounds(env, fs, action_norm)  # env's action box, normalised
    precision = resolve_precision(cfg.eval.precision, device)
    return entry.model_env(model, observer, low, high, alpha=cfg.env.alpha, precision=precision, device=device,
                           max_batch=cfg.eval.max_batch, planning_cost=cfg.eval.planning_cost)


def checkpoint_path(cfg: RunConfig) -> Path:
    """``eval.checkpoint`` if set, else this run's ``${out_dir}/checkpoints/last.pt``."""
    return Path(cfg.eval.checkpoint) if cfg.eval.checkpoint else Path(cfg.out_dir) / "checkpoints" / LAST


def normalized_action_bounds(env, frameskip: int, action_norm: Normalizer) -> tuple[torch.Tensor, torch.Tensor]:
    """``env``'s action box (from its spec), tiled over the frameskip, in normalised token units."""
    space = env.action_spec.space
    low, high = space.low.repeat(frameskip), space.high.repeat(frameskip)
    mean, std = action_norm.mean.repeat(frameskip), action_norm.std.repeat(frameskip)
    return (low - mean) / std, (high - mean) / std


def eval_env_options(cfg: RunConfig) -> dict:
    """The evaluation env's constructor options: the training ones, with ``env.eval_options`` on top."""
    return {**cfg.env_options, **cfg.env.eval_options}


def make_eval_env(cfg: RunConfig):
    """A fresh real env for evaluation, as the config describes it (``env.eval_options`` applied)."""
    return make_env(cfg.env.name, render_size=cfg.env.render_size, **eval_env_options(cfg))


def make_eval_envs(cfg: RunConfig, n: int):
    """``n`` real envs as one TorchRL batch: ``SerialEnv``, or ``ParallelEnv`` (one process per env,
    for simulators whose rendering dominates) with ``eval.parallel_envs=true``."""
    from functools import partial

    from torchrl.envs import ParallelEnv, SerialEnv

    factory = partial(make_env, cfg.env.name, render_size=cfg.env.render_size, **eval_env_options(cfg))
    return (ParallelEnv if cfg.eval.parallel_envs else SerialEnv)(n, factory)
