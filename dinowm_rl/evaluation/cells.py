"""One cell of a comparison table (an encoder, an ablation row, a model on an env): a main-recipe
run in its own folder that a later run of the same table reuses instead of repeating.

A table of many cells runs for hours on a CPU. When it stops (a crash, a session's end, a cell
added to the table), running it again must not redo finished cells:

* a cell whose ``results.json`` came from the same config and the same checkpoint (recorded
  beside it in ``cell.json``) is read back as it is: nothing is trained or planned again;
* a cell with a checkpoint trained under the same training settings (:data:`TRAINING_KEYS`) but no
  matching results (a new planner setting, more episodes) is re-planned only (``stages=[evaluate]``);
* a cell whose training stopped part-way (``cell.json`` says it was training under the same
  settings) resumes from its last checkpoint (``train.resume=true``);
* any other cell runs in full: a changed model, data or training setting retrains. The cell's
  earlier ``checkpoints/`` folder is first renamed ``checkpoints.stale/`` (replacing an older one),
  since the recipe refuses to train over a checkpoint. (A checkpoint without ``cell.json``, left
  by a table run before cells were recorded, is re-planned.)

The config compared is the whole composed config with every value resolved, less the keys that
do not change a result: ``stages`` (which work a run had left), ``progress``, the worker
counts whose plans are the same (``eval.oracle_workers``, ``data.workers``) and, for a model that
learns its own encoder from pixels (``dreamerv3``, ``tdmpc2``, ``iris``), the ``encoder`` group.

Examples:
    >>> import tempfile
    >>> from omegaconf import OmegaConf
    >>> out = Path(tempfile.mkdtemp()) / "cell"
    >>> calls = []
    >>> def fake_run(cfg):  # stands for recipes/dinowm.py run(): writes results.json and a checkpoint
    ...     calls.append(list(cfg.stages))
    ...     (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    ...     (out / "checkpoints" / "last.pt").write_bytes(b"weights")
    ...     write_json_atomic(out / "results.json", {"success_rate": 0.5})
    ...     return {"success_rate": 0.5}
    >>> compose = lambda overrides: OmegaConf.merge({"stages": ["train", "evaluate"], "eval": {"n": 1}},
    ...                                             OmegaConf.from_dotlist(overrides))
    >>> run_cell(fake_run, compose, ["eval.n=2"], out)["success_rate"]
    0.5
    >>> _ = run_cell(fake_run, compose, ["eval.n=2"], out)  # the same cell: read back, not re-run
    >>> _ = run_cell(fake_run, compose, ["eval.n=3"], out)  # another setting: re-planned only
    >>> _ = run_cell(fake_run, compose, ["eval.n=3", "train.epochs=2"], out)  # a training setting: retrained
    >>> calls, (out / "checkpoints.stale" / "last.pt").exists()
    ([['train', 'evaluate'], ['evaluate'], ['train', 'evaluate']], True)
"""
from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path
from typing import Callable

from omegaconf import OmegaConf

from dinowm_rl.data.atomic import check_replaceable, mark_owned, write_json_atomic
from dinowm_rl.pipeline import HYDRA_FILES, RUN_KIND, uses_frozen_encoder
from dinowm_rl.train.checkpoint import LAST

log = logging.getLogger(__name__)

CELL_FILE = "cell.json"
#: config keys that change which work a run does or how fast, never its results
RESULT_NEUTRAL_KEYS = (("stages",), ("progress",), ("eval", "oracle_workers"), ("data", "workers"))
#: the config groups a checkpoint depends on: a change in any of them retrains the cell
TRAINING_KEYS = ("seed", "env", "data", "encoder", "model", "decoder", "train")


def result_config(cfg) -> dict:
    """The composed config as plain data, resolved, without :data:`RESULT_NEUTRAL_KEYS`, and
    without the ``encoder`` group for a model that learns its own encoder from pixels (such a run
    never builds the frozen encoder: :func:`~dinowm_rl.pipeline.uses_frozen_encoder`)."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    for path in RESULT_NEUTRAL_KEYS:
        node = plain
        for key in path[:-1]:
            node = node.get(key, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(path[-1], None)
    model = plain.get("model")
    if isinstance(model, dict) and "name" in model and not uses_frozen_encoder(model["name"]):
        plain.pop("encoder", None)
    return plain


def _checkpoint_stamp(out: Path) -> list[int] | None:
    path = out / "checkpoints" / LAST
    if not path.exists():
        return None
    stat = path.stat()
    return [stat.st_size, stat.st_mtime_ns]


def _record(out: Path) -> dict | None:
    try:
        return json.loads((out / CELL_FILE).read_text())
    except (OSError, ValueError):
        return None


def _training_part(config: dict) -> dict:
    return {k: config.get(k) for k in TRAINING_KEYS}


def _finished(out: Path, record: dict | None, config: dict) -> dict | None:
    if record is None or record.get("config") != config or record.get("checkpoint") != _checkpoint_stamp(out):
        return None
    try:
        return json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        return None


def finished_results(out: Path, config: dict) -> dict | None:
    """The cell's ``results.json`` if ``cell.json`` says it came from ``config`` and the present
    checkpoint; else ``None``."""
    return _finished(Path(out), _record(Path(out)), config)


def run_cell(run_recipe: Callable, compose: Callable, overrides: list[str], out: Path) -> dict:
    """Run (or reuse, see the module doc) the main recipe with ``overrides`` in ``out``; returns
    its results. ``overrides`` must set ``out_dir`` to ``out`` for a real recipe run."""
    out = Path(out)
    config = result_config(compose(overrides))
    record = _record(out)
    done = _finished(out, record, config)
    if done is not None:
        log.info("reusing %s: %s records this config and checkpoint", out / "results.json", CELL_FILE)
        return done
    check_replaceable(out, RUN_KIND, "out_dir", ignore=HYDRA_FILES)  # ours, before anything in it moves
    trained = _checkpoint_stamp(out) is not None
    same_training = record is not None and _training_part(record["config"]) == _training_part(config)
    if trained and same_training and record.get("state") == "training":
        overrides = [*overrides, "train.resume=true"]
        log.info("%s: its training stopped part-way: resuming from its last checkpoint", out)
    elif trained and (record is None or same_training):  # no record: left by a table run before cells
        overrides = [*overrides, "stages=[evaluate]"]  # trained by an earlier run: re-plan only
    elif (out / "checkpoints").exists():  # trained under other settings: kept aside, then retrained
        if record is not None:
            changed = [k for k in TRAINING_KEYS if record["config"].get(k) != config.get(k)]
            log.info("%s: %s changed since its checkpoint was trained: retraining", out, ", ".join(changed))
        stale = out / "checkpoints.stale"
        if stale.exists():
            shutil.rmtree(stale)
        os.replace(out / "checkpoints", stale)
        log.info("%s: its earlier checkpoints moved to %s", out, stale)
    cfg = compose(overrides)
    if "train" in cfg.stages:  # a crash from here on resumes (state "training" above)
        out.mkdir(parents=True, exist_ok=True)
        mark_owned(out, RUN_KIND)  # the run's folder, as the recipe marks it: cell.json is ours
        write_json_atomic(out / CELL_FILE, {"config": config, "checkpoint": None, "state": "training"})
    results = run_recipe(cfg)
    if results:
        write_json_atomic(out / CELL_FILE, {"config": config, "checkpoint": _checkpoint_stamp(out)})
    return results
