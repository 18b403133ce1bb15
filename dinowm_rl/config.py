"""One source of truth for the run config: typed dataclasses, each field declared once with its check.

Hydra composes ``recipes/conf`` (groups, presets, command line); :func:`validate_config` then
turns the composed tree into a :class:`RunConfig` before any work starts. Every field is
declared once below, with its type, default, range and a comment; a wrong type or range, an
unknown key (``+train.epoch=5``) or an unknown registry name fails naming the key, the value
and the fix. Group options that belong to one entry only (e.g. PushT's ``action_max``, CEM's
``top_k``) are declared by that entry (its config dataclass or constructor) and checked the
same way by :func:`check_entry_options`.

Validation runs after composition rather than inside Hydra's merge, so that every error is our
own one-line message with exit code 2 (Hydra's merge errors exit 1 with its own wording).
"""
from __future__ import annotations

import dataclasses
import inspect
import typing
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from dinowm_rl.errors import ConfigError

if TYPE_CHECKING:  # torch is imported where a device is resolved: checking a config needs none of it
    import torch

STAGES = ("generate", "encode", "train", "evaluate")

#: Command-line overrides of the smallest run that still exercises every stage, in seconds on one CPU:
#: the tests' tiny runs (tests/helpers.py) and ``benchmarks/gpu_figures.py --smoke``. They keep an
#: untrained DINOv2 patch encoder, whose patches the mask, decoder and shared-prefix tests need, and the
#: paper's losses, one collection process and a constant lr, which PushT's quick files change
#: (env_preset/pusht_quick.yaml, model_env_preset/dinowm_pusht_quick.yaml). The oracle rolls its few
#: candidates out in this process: starting roll-out workers (their server imports torch once) would cost
#: more than all of the tiny run's planning; the worker pool has its own tests, and one recipe test turns it on.
TINY_OVERRIDES = (
    "preset=quick", "encoder=dinov2_vits14", "progress=false", "env.render_size=28", "encoder.resolution=28",
    "encoder.weights=random",
    "encoder.batch_size=32", "data.n_episodes=6", "data.steps=30", "data.workers=1", "model.depth=1", "model.heads=2",
    "model.dim_head=8", "model.mlp_dim=32", "model.latent_norm=none", "model.proprio_loss_weight=0.0",
    "train.epochs=1", "train.lr_schedule=constant", "train.batch_size=8", "train.max_steps_per_epoch=3",
    "train.val_max_batches=2", "train.checkpoint_every=0", "preset.search.num_candidates=8",
    "preset.search.top_k=2", "preset.search.optim_steps=2", "preset.search.horizon=2", "eval.n_episodes=2",
    "eval.budget=10", "eval.parallel=2", "eval.video_episodes=1", "eval.oracle_workers=1",
)


# -- field checks -------------------------------------------------------------------------------
def check_that(predicate, allowed: str) -> dict:
    return {"check": predicate, "allowed": allowed}


POSITIVE = check_that(lambda v: v > 0, "> 0")
NON_NEGATIVE = check_that(lambda v: v >= 0, ">= 0")
FRACTION = check_that(lambda v: 0 < v < 1, "strictly between 0 and 1")


def one_of(*choices) -> dict:
    return check_that(lambda v: v in choices, "one of " + ", ".join(map(str, choices)))


def _type_ok(value, annotation) -> bool:
    origin = typing.get_origin(annotation)
    if annotation is Any:
        return True
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        return any(_type_ok(value, a) for a in typing.get_args(annotation))
    if annotation is type(None):
        return value is None
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if origin in (list, tuple) or annotation in (list, tuple):
        return isinstance(value, (list, tuple))
    if origin is dict or annotation is dict:
        return isinstance(value, dict)
    return isinstance(value, annotation) if isinstance(annotation, type) else True


_TYPE_WORDS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


class Checked:
    """Mixin: ``__post_init__`` checks every field's type and its ``metadata["check"]``.

    Subclasses set ``_prefix`` (e.g. ``"train"``) so that errors name the full key.
    """

    _prefix = ""

    def __post_init__(self):
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value, key = getattr(self, f.name), f"{self._prefix}.{f.name}".lstrip(".")
            annotation = hints[f.name]
            if not _type_ok(value, annotation):
                expected = _TYPE_WORDS.get(annotation, str(annotation).replace("typing.", ""))
                raise ConfigError(f"config key {key!r} must be {expected}, got {value!r} ({type(value).__name__}).")
            check = f.metadata.get("check")
            if check is not None and value is not None and not check(value):
                raise ConfigError(f"config key {key!r} must be {f.metadata['allowed']}, got {value!r}.")
        self.check()

    def check(self) -> None:
        """Cross-field constraints of this section (override)."""


def build_section(cls, node: dict | None, prefix: str):
    """``cls(**node)``, turning unknown keys into a :class:`ConfigError` that lists the known ones."""
    node = dict(node or {})
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(node) - set(known))
    if unknown:
        raise ConfigError(
            f"unknown config key {prefix + '.' + unknown[0]!r}; known keys of `{prefix}`: {', '.join(known)}. "
            f"Fix the spelling (a `+key=value` override adds keys that nothing reads)."
        )
    section = cls(**node)
    return section


# -- sections -----------------------------------------------------------------------------------
@dataclass
class DataConfig(Checked):
    _prefix = "data"
    dir: str = "data"  # dataset folder (TorchRL memmap storage + latents/); reused when its spec matches
    n_episodes: int = field(default=200, metadata=check_that(lambda v: v >= 2, ">= 2 (train and validation need one each)"))
    steps: int = field(default=100, metadata=POSITIVE)  # actions per trajectory (frames = steps + 1)
    val_fraction: float = field(default=0.1, metadata=FRACTION)  # held-out trajectories (validation, eval goals)
    # processes collecting trajectories; the dataset is the same for any count (one seed per episode)
    workers: int = field(default=1, metadata=POSITIVE)


@dataclass
class TrainConfig(Checked):
    _prefix = "train"
    epochs: int = field(default=100, metadata=NON_NEGATIVE)  # passes over every training window
    batch_size: int = field(default=32, metadata=POSITIVE)  # windows per step
    lr_predictor: float = field(default=5e-5, metadata=POSITIVE)  # AdamW lr of the predictor
    lr_embeddings: float = field(default=5e-4, metadata=POSITIVE)  # AdamW lr of the action/proprio encoders
    weight_decay: float = field(default=0.01, metadata=NON_NEGATIVE)
    # every group's lr over the run: constant, or cosine (from the group's lr down to 0 at the last step);
    # both after a linear warm-up over warmup_steps steps. Computed from the step count, so resume continues it
    lr_schedule: str = field(default="constant", metadata=one_of("constant", "cosine"))
    warmup_steps: int = field(default=0, metadata=NON_NEGATIVE)
    grad_clip: float = field(default=1.0, metadata=NON_NEGATIVE)  # max grad norm; 0 disables
    max_steps_per_epoch: int = field(default=0, metadata=NON_NEGATIVE)  # 0 = every window once per epoch
    val_max_batches: int = field(default=0, metadata=NON_NEGATIVE)  # 0 = the whole validation split
    checkpoint_every: int = field(default=500, metadata=NON_NEGATIVE)  # steps between mid-epoch checkpoints
    resume: bool = False  # continue from ${out_dir}/checkpoints/last.pt
    logger: str = field(default="csv", metadata=one_of("csv", "tensorboard", "wandb", "mlflow", "none"))  # torchrl logger
    precision: str = field(default="fp32", metadata=one_of("fp32", "bf16"))  # autocast of the loss's forward
    compile: bool = False  # torch.compile the predictor (in place: checkpoints keep their keys)
    # world models trained on the same data and split, member i from its own init / batch-order seed; planning
    # scores every candidate in all of them (EnsembleModelEnv). Member 0 is checkpoints/last.pt, member i > 0
    # checkpoints/member<i>/last.pt; 1: one model, as before
    ensemble: int = field(default=1, metadata=POSITIVE)


@dataclass
class EvalConfig(Checked):
    _prefix = "eval"
    seed: int = field(default=1000, metadata=NON_NEGATIVE)  # episodes, planner samples, random baseline
    n_episodes: int = field(default=50, metadata=POSITIVE)  # start/goal pairs
    budget: int = field(default=50, metadata=POSITIVE)  # env steps per episode; fixed, no early stop
    actions_per_plan: int = field(default=1, metadata=POSITIVE)  # tokens executed per plan before replanning
    parallel: int = field(default=10, metadata=POSITIVE)  # episodes planned together in one batch
    max_batch: int = field(default=0, metadata=NON_NEGATIVE)  # episodes x candidates per predictor call (0: no cap)
    parallel_envs: bool = False  # real envs in one process each (torchrl ParallelEnv) instead of SerialEnv
    video_episodes: int = field(default=4, metadata=NON_NEGATIVE)  # episodes shown in planning.gif
    random_baseline: bool = True  # also run random action tokens on the same episodes
    # also re-plan every episode with the planning cost's proprio term off (env.alpha=0): how much of the
    # success the encoder's latents carry (`visual_only_success_rate`)
    visual_only: bool = False
    # recipes/diagnose.py only: also plan in the simulator minimising the model's own cost of the true
    # frames (the `perfect_predictor` row); slow for large encoders (every planner step encodes frames)
    perfect_predictor: bool = True
    precision: str = field(default="auto", metadata=one_of("auto", "fp32", "bf16"))  # world-model arithmetic while
    # planning; auto: bf16 where the hardware runs it natively (CUDA, CPUs with avx512_bf16 or AMX), else fp32
    mode: str = field(default="mpc", metadata=one_of("mpc", "open_loop"))  # replan every actions_per_plan tokens,
    # or plan once and execute the whole plan (the paper's open-loop rows)
    oracle: bool = True  # also run CEM in the real simulator (simulator state: an upper bound, not the method)
    oracle_episodes: int = field(default=0, metadata=NON_NEGATIVE)  # the oracle on the first N episodes only (0: all)
    # processes rolling the oracles' candidates out (0: one per core, up to 4); the plans do not depend on it
    oracle_workers: int = field(default=0, metadata=NON_NEGATIVE)
    # the planners' cost: final (goal distance at the horizon's end, the paper's) | horizon_sum (summed over
    # every step of the horizon); the oracle uses the same
    planning_cost: str = field(default="final", metadata=one_of("final", "horizon_sum"))
    horizon_to_budget: bool = True  # MPC plans never look past the budget: horizon = min(planner.horizon, tokens left)
    checkpoint: str | None = None  # world model to plan with when `train` is not a stage
    # with train.ensemble > 1: a candidate's cost is the members' mean normalised goal distance plus
    # pessimism x their std (their disagreement); 0 ranks by the mean
    pessimism: float = field(default=0.0, metadata=NON_NEGATIVE)


@dataclass
class EnvConfig(Checked):
    """Fields every env has; the rest of the `env` group are the chosen env's constructor options."""

    _prefix = "env"
    name: str = "pusht"  # registry name (dinowm_rl.envs.ENVS)
    render_size: int = field(default=224, metadata=POSITIVE)  # rendered frame side in px
    frameskip: int = field(default=5, metadata=POSITIVE)  # raw actions per action token
    alpha: float = field(default=1.0, metadata=NON_NEGATIVE)  # proprio weight in the planning cost
    goal_offset: int = field(default=25, metadata=POSITIVE)  # env steps from start to goal (replay goals)
    # how evaluation goals are drawn: replay (validation segments) | random (env.sample_episode) |
    # explore (the env's explorer run goal_offset steps from a sample_episode start)
    goal_source: str = field(default="replay", metadata=one_of("replay", "random", "explore"))
    # constructor options replacing the training ones in the evaluation env only: held-out layouts,
    # shapes or particle counts (wall_random, pushobj, granular_random)
    eval_options: dict = field(default_factory=dict)


@dataclass
class EncoderConfig(Checked):
    """Fields every encoder has; the rest of the `encoder` group go to the chosen encoder's factory."""

    _prefix = "encoder"
    name: str = "dinov2_vits14"  # registry name (dinowm_rl.encoders.ENCODERS.names()), or timm:<model>
    # encoder input px; the encoder checks it (DINOv2: a multiple of 14); null: the encoder's default
    resolution: int | None = field(default=None, metadata=POSITIVE)
    weights: str = "hub"  # hub | /path/to/file.pth|.safetensors | random (untrained)
    mean: list | None = None  # pixel normalisation after scaling to [0, 1]; null: the encoder's own
    std: list | None = None
    batch_size: int = field(default=64, metadata=POSITIVE)  # frames per forward when building the cache
    cache: bool = True  # encode every frame once to disk (false: on the fly)


@dataclass
class ModelConfig(Checked):
    """Fields every model has; the rest of the `model` group are the chosen entry's options
    (``model=dinowm``: :class:`dinowm_rl.models.dinowm.DinoWMOptions`)."""

    _prefix = "model"
    name: str = "dinowm"  # registry name (dinowm_rl.models.MODELS)
    history: int = field(default=3, metadata=POSITIVE)  # H, frames of context in every training window


@dataclass
class DecoderConfig(Checked):
    """``decoder.*``: an optional pixel decoder for looking at imagined frames (``decoder=none``:
    off, training and planning cost what they cost without it)."""

    _prefix = "decoder"
    name: str = field(default="none", metadata=one_of("none", "transposed_conv"))
    channels: int = field(default=64, metadata=POSITIVE)  # width of the first decoder stage
    epochs: int = field(default=3, metadata=POSITIVE)  # passes over the training frames (its own loop)
    batch_size: int = field(default=64, metadata=POSITIVE)
    lr: float = field(default=3e-4, metadata=POSITIVE)  # Adam
    # train in the predictor's steps on the same windows (decoding true and predicted latents), not in a loop of
    # its own afterwards; decoder.epochs is then train.epochs
    joint: bool = False
    # with joint: let the decoder's loss on *predicted* latents reach the predictor (the paper's Table 6 ablation);
    # false detaches them, so the predictor trains exactly as without a decoder
    loss_into_predictor: bool = False
    trajectories: int = field(default=4, metadata=POSITIVE)  # validation trajectories in imagination.png
    steps: int = field(default=5, metadata=POSITIVE)  # tokens imagined open loop per trajectory

    def check(self) -> None:
        if self.loss_into_predictor and not self.joint:
            raise ConfigError("config key 'decoder.loss_into_predictor' needs decoder.joint=true: only a decoder "
                              "trained in the predictor's steps can send its loss into the predictor.")
        if (self.joint or self.loss_into_predictor) and self.name == "none":
            raise ConfigError("config keys 'decoder.joint' / 'decoder.loss_into_predictor' need a decoder; "
                              "set decoder=transposed_conv.")


@dataclass
class PresetConfig(Checked):
    _prefix = "preset"
    name: str = "custom"  # quick | medium | paper; goes into results.json
    note: str = ""  # what the preset shrinks; repeated in results.json
    # the envs and models a preset was built and measured for (empty: any); others are refused, naming them
    envs: list = field(default_factory=list)
    models: list = field(default_factory=list)
    # the search budget of the sampling planners, in CEM's words (SEARCH_KEYS); every planner's yaml
    # reads the ones it has (`${oc.select:preset.search.horizon,5}`), so `planner=NAME` works at any
    # preset, and `planner.<key>=...` still overrides the chosen planner alone
    search: dict = field(default_factory=dict)

    def check(self) -> None:
        for key, value in self.search.items():
            if key not in SEARCH_KEYS:
                raise ConfigError(f"unknown config key 'preset.search.{key}'; known: "
                                  + ", ".join(f"preset.search.{k}" for k in SEARCH_KEYS) + ".")
            if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                raise ConfigError(f"config key 'preset.search.{key}' must be an integer > 0, got {value!r}.")


#: what a preset's ``search`` sizes: plan length in tokens, samples and elites per iteration, iterations
SEARCH_KEYS = ("horizon", "num_candidates", "top_k", "optim_steps")


@dataclass
class RunConfig(Checked):
    """The whole run, validated. Group options beyond the common fields live in ``*_options``."""

    seed: int = field(default=0, metadata=NON_NEGATIVE)  # data, split, init, batch order
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    progress: bool = True  # progress bars on long work
    out_dir: str = "runs"  # results.json, checkpoints/, video, plots
    stages: list = field(default_factory=lambda: list(STAGES))  # subset of generate, encode, train, evaluate
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    preset: PresetConfig = field(default_factory=PresetConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    planner: dict = field(default_factory=dict)  # name + the planner entry's own options
    env_options: dict = field(default_factory=dict)  # the env entry's constructor options
    model_options: dict = field(default_factory=dict)  # the model entry's options (its `options` dataclass)
    encoder_options: dict = field(default_factory=dict)  # the encoder entry's extra options

    def check(self) -> None:
        bad = [s for s in self.stages if s not in STAGES]
        if bad or not self.stages:
            raise ConfigError(f"config key 'stages' must be a non-empty subset of {list(STAGES)}, got {self.stages}.")
        if "name" not in self.planner:
            raise ConfigError("config key 'planner.name' is missing; choose a planner with `planner=cem`.")
        for what, name, allowed in (("env", self.env.name, self.preset.envs), ("model", self.model.name,
                                                                               self.preset.models)):
            if allowed and name not in allowed:
                raise ConfigError(
                    f"preset={self.preset.name} is built and measured for {what}={'|'.join(allowed)} only, not "
                    f"{what}={name}; use preset=quick or preset=paper (or override its sizes yourself with "
                    f"preset.{what}s=[])."
                )
        if self.eval.budget % self.env.frameskip:
            raise ConfigError(
                f"config key 'eval.budget' ({self.eval.budget} env steps) must be a multiple of "
                f"env.frameskip={self.env.frameskip}."
            )
        horizon = self.planner.get("horizon")
        if isinstance(horizon, int) and self.eval.actions_per_plan > horizon:
            raise ConfigError(
                f"config key 'eval.actions_per_plan'={self.eval.actions_per_plan} exceeds planner.horizon={horizon}."
            )
        if self.env.goal_source == "replay" and self.env.goal_offset > self.data.steps:
            raise ConfigError(f"config key 'env.goal_offset'={self.env.goal_offset} exceeds data.steps={self.data.steps}.")
        if self.model.history * self.env.frameskip >= self.data.steps + 1:
            raise ConfigError(
                f"config key 'data.steps'={self.data.steps} is too short for model.history={self.model.history} x "
                f"env.frameskip={self.env.frameskip}; raise data.steps."
            )


# -- composition --------------------------------------------------------------------------------
_SECTIONS = {"data": DataConfig, "train": TrainConfig, "eval": EvalConfig, "preset": PresetConfig,
             "decoder": DecoderConfig}
_GROUPS_WITH_OPTIONS = {"env": EnvConfig, "encoder": EncoderConfig, "model": ModelConfig}
_IGNORED_ROOT_KEYS = {"hydra"}


def _plain(cfg) -> dict:
    try:
        from omegaconf import OmegaConf

        if OmegaConf.is_config(cfg):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return dict(cfg)


def validate_config(cfg) -> RunConfig:
    """The composed config as a checked :class:`RunConfig` (raises :class:`ConfigError`)."""
    from omegaconf.errors import OmegaConfBaseException

    try:
        tree = _plain(cfg)
    except OmegaConfBaseException as err:
        raise ConfigError(f"config cannot be resolved: {err}".splitlines()[0]) from None
    root_fields = {f.name for f in dataclasses.fields(RunConfig)} - {f"{g}_options" for g in _GROUPS_WITH_OPTIONS}
    unknown = sorted(set(tree) - root_fields - _IGNORED_ROOT_KEYS)
    if unknown:
        raise ConfigError(
            f"unknown config key {unknown[0]!r}; known top-level keys: {', '.join(sorted(root_fields))}. "
            f"Fix the spelling (a `+key=value` override adds keys that nothing reads)."
        )
    kwargs: dict[str, Any] = {k: tree[k] for k in ("seed", "device", "progress", "out_dir", "stages") if k in tree}
    for name, cls in _SECTIONS.items():
        kwargs[name] = build_section(cls, tree.get(name), name)
    for name, cls in _GROUPS_WITH_OPTIONS.items():
        node = dict(tree.get(name) or {})
        common = {f.name for f in dataclasses.fields(cls)}
        kwargs[name] = cls(**{k: v for k, v in node.items() if k in common})
        kwargs[f"{name}_options"] = {k: v for k, v in node.items() if k not in common}
    kwargs["planner"] = dict(tree.get("planner") or {})
    return RunConfig(**kwargs)


def check_entry_options(group: str, entry, options: dict, skip: tuple[str, ...] = ()) -> None:
    """Unknown ``options`` of a registry ``entry`` (a callable) fail naming ``group.<key>``."""
    if not options:
        return
    try:
        params = inspect.signature(entry).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins
        return
    # **kwargs of an entry (e.g. an env's, forwarded to EnvBase) are not config options
    known = [n for n, p in params.items() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and n not in skip]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ConfigError(
            f"unknown config key '{group}.{unknown[0]}'; this {group} accepts: {', '.join(known) or '(nothing)'}."
        )


def resolve_device(name: str) -> torch.device:
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"config key 'device' must be auto, cpu, cuda or cuda:N, got {name!r}.") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("config key 'device' asks for cuda but no GPU is visible; use device=cpu or auto.")
    return device


# -- the schema Hydra composes against ----------------------------------------------------------
def _schema_of(run: type) -> type:
    """:class:`RunConfig` as Hydra composes it (``dinowm_schema``): the same fixed sections,
    type-checked while composing; the groups whose options depend on the chosen entry (`env`,
    `encoder`, `model`, `planner`) stay open dicts, checked by :func:`validate_config`."""
    open_groups = {*_GROUPS_WITH_OPTIONS, "planner"}
    fields = []
    for f in dataclasses.fields(run):
        if f.name.endswith("_options"):
            continue
        if f.name in open_groups:
            fields.append((f.name, dict, field(default_factory=dict)))
        else:
            fields.append((f.name, f.type, field(default=f.default, default_factory=f.default_factory)))
    schema = dataclasses.make_dataclass("RunSchema", fields)
    schema.__module__ = __name__  # its annotations name this module's sections
    return schema


RunSchema = _schema_of(RunConfig)


def register_schema() -> None:
    """Store :class:`RunSchema` in Hydra's ConfigStore as ``dinowm_schema`` (idempotent)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="dinowm_schema", node=RunSchema)


register_schema()
