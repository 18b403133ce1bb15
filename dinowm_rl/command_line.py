"""The recipes' first check of their command line, before torch and TorchRL are imported.

Importing torch, tensordict and TorchRL costs 10-15 s of CPU on a small machine. A typo on the
command line (``planner=nope``, ``train.batch_size=0``, ``+train.epoch=5``) should not wait for
them: :func:`check_overrides` composes the config tree and checks it with
:func:`dinowm_rl.config.validate_config`, using only Hydra, OmegaConf and this package's light
modules, and turns any error into one line on stderr with exit code 2. The recipe then imports
the rest and runs; its own ``validate_config`` and ``pipeline.preflight`` check everything else
(registry names, entry options, folders, checkpoints) before any work.

Examples:
    >>> from pathlib import Path
    >>> import dinowm_rl
    >>> conf = Path(dinowm_rl.__file__).resolve().parents[1] / "recipes" / "conf"
    >>> check_overrides(conf, ["env=pusht", "train.epochs=2"])  # composes and validates: returns None
    >>> check_overrides(conf, ["train.epochs=-1"])  # doctest: +SKIP
    [dinowm][ERROR] - config key 'train.epochs' must be >= 0, got -1.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from dinowm_rl.config import validate_config
from dinowm_rl.errors import ConfigError

PREFIX = "[dinowm][ERROR] - "


def compose_command_line(conf_dir: str | Path, argv: list[str], config_name: str = "config"):
    """The config that ``argv``'s overrides compose from ``conf_dir`` (Hydra's exceptions pass through)."""
    from hydra import compose, initialize_config_dir

    overrides = [a for a in argv if not a.startswith("-")]
    with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
        return compose(config_name, overrides=overrides)


def check_overrides(conf_dir: str | Path, argv: list[str], config_name: str = "config") -> None:
    """Compose ``argv`` and validate the result; on an error, print it as one line and exit with 2.

    A composition error (a missing group file, an override of a key not in the config) is
    Hydra's, reworded into one line (``config error: ...``); a validation error (a type, a
    range, a ``+key`` that nothing reads) is :func:`~dinowm_rl.config.validate_config`'s own line.
    """
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        cfg = compose_command_line(conf_dir, argv, config_name)
    except (HydraException, OmegaConfBaseException) as err:
        text = str(err) + (f": {err.__cause__}" if err.__cause__ is not None else "")
        lines = [line.strip() for line in text.split("Config search path")[0].splitlines() if line.strip()]
        print(f"{PREFIX}config error: {quick_encoder_hint(conf_dir, text) or ' '.join(lines)}", file=sys.stderr)
        sys.exit(2)
    try:
        validate_config(cfg)
    except ConfigError as err:
        print(f"{PREFIX}{err}", file=sys.stderr)
        sys.exit(2)


def quick_encoder_hint(conf_dir: str | Path, hydra_error: str) -> str | None:
    """For Hydra's "Could not find 'encoder/quick/<env>'": which file a new env lacks, and its
    lines (preset=quick picks its encoder per env); None for any other error."""
    found = re.search(r"Could not find 'encoder/quick/([^']+)'", hydra_error)
    if found is None:
        return None
    env = found.group(1)
    path = Path(conf_dir) / "encoder" / "quick" / f"{env}.yaml"
    return (f"preset=quick picks its encoder per env, from encoder/quick/<env>.yaml, and env={env} has none. "
            f"Create {path} with the lines 'defaults:', '  - /encoder/resnet18@_here_', '  - _self_' (the "
            f"untrained ResNet-18 of the other envs), or pass encoder=NAME.")
