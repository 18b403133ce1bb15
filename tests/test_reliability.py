"""Fault injection through the real entry points: every fault is refused (or survived) cleanly.

Each test injects one fault (a truncated or flipped file, a foreign folder, a stale cache, a
concurrent run, a bad option ...) and checks three things: the exit code or exception type, that
the message names the file or config key at fault, and that nothing else on disk changed.

One tiny run (generate, encode, train, evaluate) is made once per module (``trained``); tests
that damage it work on a copy. Only a few cases go through ``python recipes/dinowm_pusht.py``
in a subprocess (exit code 2, one line, no traceback); the rest call the recipe's ``run``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import torch

from dinowm_rl import pipeline
from dinowm_rl.data import DatasetSpec, TrajectoryDataset, generate_dataset
from dinowm_rl.data import dataset as dataset_module
from dinowm_rl.data.atomic import BLOCK, OWNER_MARKER, SAMPLED_BLOCKS, folder_lock
from dinowm_rl.errors import (CheckpointError, ConfigError, DataError, DinoWMError, StaleLatentsError,
                              UnknownNameError)
from helpers import DINOWM_ONLY, TINY, load_recipe, tiny_config, tiny_settings

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "dinowm_pusht.py"


# -- helpers ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recipe():
    return load_recipe("dinowm_pusht")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, recipe):
    """A finished tiny run: ``<root>/data`` (dataset + latents) and ``<root>/run`` (all outputs)."""
    root = tmp_path_factory.mktemp("trained")
    recipe.run(tiny_config(root))
    assert (root / "run" / "results.json").is_file()
    return root


@pytest.fixture
def work(trained, tmp_path):
    """A private copy of the finished run, to damage."""
    shutil.copytree(trained, tmp_path / "w", symlinks=True)
    return tmp_path / "w"


#: files whose rewrite with the same content is expected (locks record the holder, markers are re-stamped)
_RESTAMPED = (".lock", OWNER_MARKER)


def snapshot(root: Path) -> dict:
    """``{relative path: (size, sha256, mtime_ns)}`` of every file under ``root`` (hidden ones too);
    lock files and ownership markers are compared by content only."""
    root = Path(root)
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            st = p.stat()
            mtime = None if p.name.endswith(_RESTAMPED) else st.st_mtime_ns
            out[str(p.relative_to(root))] = (st.st_size, hashlib.sha256(p.read_bytes()).hexdigest(), mtime)
        elif p.is_dir():
            out[str(p.relative_to(root)) + "/"] = None
    return out


def one_line(err: BaseException) -> str:
    text = str(err)
    assert "\n" not in text.strip(), f"message is not one line: {text!r}"
    return text


def cli(tmp: Path, *overrides: str) -> subprocess.CompletedProcess:
    """``python recipes/dinowm_pusht.py`` on the tiny config (output in ``tmp``)."""
    args = [sys.executable, str(RECIPE), *TINY, f"out_dir={tmp}/run", f"data.dir={tmp}/data", *overrides]
    return subprocess.run(args, capture_output=True, text=True, timeout=300)


def assert_user_error(done: subprocess.CompletedProcess, *names: str) -> str:
    """Exit code 2, no traceback, exactly one ERROR line, naming every one of ``names``."""
    text = done.stdout + done.stderr
    assert done.returncode == 2, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    errors = [line for line in text.splitlines() if "ERROR" in line or "Error" in line]
    assert len(errors) == 1, text[-3000:]
    for name in names:
        assert name in errors[0], errors[0]
    return errors[0]


def flip_byte(path: Path, offset: int) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        b = f.read(1)
        f.seek(offset)
        f.write(bytes([b[0] ^ 0xFF]))


# -- 1. damaged dataset files -------------------------------------------------------------------
def test_truncated_memmap_is_refused_and_never_re_extended(work, recipe):
    pixels = work / "data" / "pixels.memmap"
    with open(pixels, "r+b") as f:
        f.truncate(pixels.stat().st_size // 2)
    short = pixels.stat().st_size
    before = snapshot(work)
    with pytest.raises(DataError) as err:
        TrajectoryDataset(work / "data")
    msg = one_line(err.value)
    assert "pixels.memmap" in msg and "delete" in msg and "truncated" in msg
    # the recipe, generate stage included, refuses it the same way instead of reusing or patching it
    for stages in ("[generate,encode,train,evaluate]", "[encode]"):
        with pytest.raises(DataError, match="pixels.memmap"):
            recipe.run(tiny_config(work, f"stages={stages}", "train.resume=true"))
    assert pixels.stat().st_size == short
    assert snapshot(work) == before


def test_train_refusing_its_data_leaves_earlier_outputs_current(work, recipe):
    (work / "data" / "state.memmap").unlink()
    before = snapshot(work / "run")
    with pytest.raises(DataError, match="state.memmap"):
        recipe.run(tiny_config(work, "stages=[train,evaluate]", "train.resume=true", "train.epochs=2"))
    assert snapshot(work / "run") == before  # nothing was retrained: results.json still describes last.pt


@pytest.mark.parametrize("where", ["small file", "sampled block of a big file"])
def test_a_flipped_byte_is_detected(tmp_path, where):
    if where == "small file":
        spec = DatasetSpec(env="pusht", n_episodes=2, steps=10, seed=0, render_size=28)
        name = "action.memmap"
    else:  # 2 x 61 frames of 64 x 64 x 3 = 1.5 MB: above the whole-file limit, so sampled
        spec = DatasetSpec(env="pusht", n_episodes=2, steps=60, seed=0, render_size=64)
        name = "pixels.memmap"
    generate_dataset(spec, tmp_path / "ds", progress=False)
    path = tmp_path / "ds" / name
    size = path.stat().st_size
    if where == "small file":
        offset = size // 2
    else:
        assert size > (SAMPLED_BLOCKS + 2) * BLOCK  # really the sampled case
        offset = (size - BLOCK) * 8 // (SAMPLED_BLOCKS + 1) + 123  # inside the 8th sampled block
    flip_byte(path, offset)
    before = snapshot(tmp_path)
    with pytest.raises(DataError) as err:
        TrajectoryDataset(tmp_path / "ds")
    msg = one_line(err.value)
    assert name in msg and "digest" in msg and "delete" in msg
    # generating again on the folder neither reuses nor silently overwrites it
    with pytest.raises(DataError, match=name):
        generate_dataset(spec, tmp_path / "ds", progress=False)
    assert snapshot(tmp_path) == before


def test_a_deleted_storage_file_is_one_line_exit_2(work):
    (work / "data" / "state.memmap").unlink()
    before = snapshot(work / "data")
    done = cli(work, "stages=[generate,encode]")
    assert_user_error(done, "state.memmap", "missing")
    assert snapshot(work / "data") == before


# -- 2. folders this project did not write ------------------------------------------------------
def test_data_dir_holding_a_foreign_file_is_refused(tmp_path, recipe):
    data = tmp_path / "mine"
    data.mkdir()
    (data / "thesis.tex").write_text("precious")
    before = snapshot(tmp_path)
    with pytest.raises(DataError) as err:
        recipe.run(tiny_config(tmp_path, f"data.dir={data}", f"out_dir={tmp_path}/elsewhere/run"))
    msg = one_line(err.value)
    assert "data.dir" in msg and "thesis.tex" in msg
    after = snapshot(tmp_path)
    # the data folder, the foreign file and the folder holding them are as they were (no lock file)
    assert {k: v for k, v in after.items() if not k.startswith("elsewhere")} == before


def test_out_dir_holding_a_foreign_file_is_refused(tmp_path, recipe):
    out = tmp_path / "results"
    out.mkdir()
    (out / "paper.pdf").write_bytes(b"%PDF precious")
    before = snapshot(tmp_path)
    with pytest.raises(DataError) as err:
        recipe.run(tiny_config(tmp_path, f"out_dir={out}"))
    msg = one_line(err.value)
    assert "out_dir" in msg and "paper.pdf" in msg
    assert snapshot(tmp_path) == before  # nothing in out_dir, and data.dir never created
    assert not (tmp_path / "data").exists()


def test_data_dir_dot_in_a_folder_with_files_is_refused(tmp_path, recipe, monkeypatch):
    cwd = tmp_path / "project"
    cwd.mkdir()
    (cwd / "setup.py").write_text("print('mine')")
    (cwd / ".git").mkdir()
    monkeypatch.chdir(cwd)
    before = snapshot(tmp_path)
    with pytest.raises(DataError) as err:
        recipe.run(tiny_config(tmp_path, "data.dir=.", f"out_dir={tmp_path}/elsewhere/run"))
    assert "data.dir" in one_line(err.value)
    after = snapshot(tmp_path)
    assert {k: v for k, v in after.items() if not k.startswith("elsewhere")} == before


def test_own_staging_leftovers_are_cleaned_foreign_look_alikes_are_not(tmp_path, recipe):
    ours = tmp_path / ".data.partial-999999999"  # a killed run's staging folder (no such pid)
    ours.mkdir()
    (ours / OWNER_MARKER).write_text('{"kind": "dataset", "created_by": "dinowm-rl"}')
    (ours / "pixels.memmap").write_bytes(b"\0" * 100)
    foreign = tmp_path / ".data.partial-999999998"  # same name pattern, but not ours
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    odd = tmp_path / ".data.partial-backup"
    odd.mkdir()
    (odd / "old.tar").write_bytes(b"tar")
    keep = {**snapshot(foreign.parent)}
    keep = {k: v for k, v in keep.items() if k.startswith((foreign.name, odd.name))}
    assert recipe.run(tiny_config(tmp_path, "stages=[generate]")) == {}
    assert not ours.exists()
    after = snapshot(tmp_path)
    assert {k: v for k, v in after.items() if k.startswith((foreign.name, odd.name))} == keep
    TrajectoryDataset(tmp_path / "data")


# -- 3. a latent cache of another dataset -------------------------------------------------------
def test_latent_cache_of_another_dataset_is_refused_then_rebuilt(trained, tmp_path, recipe):
    over = ("data.n_episodes=7",)  # dataset B: same encoder (same cache key path), other data
    assert recipe.run(tiny_config(tmp_path, *over, "stages=[generate]")) == {}
    src = next(p for p in (trained / "data" / "latents").iterdir() if p.is_dir())
    dst = tmp_path / "data" / "latents" / src.name
    shutil.copytree(src, dst)  # A's cache where B's would be
    before = snapshot(tmp_path / "data")
    with pytest.raises(StaleLatentsError) as err:
        recipe.run(tiny_config(tmp_path, *over, "stages=[train]"))
    assert isinstance(err.value, DataError)
    msg = one_line(err.value)
    assert str(dst) in msg and "encode" in msg
    assert snapshot(tmp_path / "data") == before
    assert not (tmp_path / "run" / "checkpoints" / "last.pt").exists()

    recipe.run(tiny_config(tmp_path, *over, "stages=[encode,train]"))
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()
    from dinowm_rl.data.latent_cache import LatentCache

    assert LatentCache(dst, TrajectoryDataset(tmp_path / "data")).shape[0] == 7 * 31


# -- 4. concurrent runs -------------------------------------------------------------------------
def test_two_concurrent_generations_take_turns(tmp_path, monkeypatch, caplog):
    spec = DatasetSpec(env="pusht", n_episodes=3, steps=10, seed=1, render_size=28)
    real, calls = dataset_module._generate_into, []

    def counted(*args, **kwargs):
        calls.append(threading.get_ident())
        return real(*args, **kwargs)

    monkeypatch.setattr(dataset_module, "_generate_into", counted)
    results, errors = [], []

    def worker():
        try:
            results.append(generate_dataset(spec, tmp_path / "ds", progress=False))
        except BaseException as err:  # noqa: BLE001 - reported below
            errors.append(err)

    caplog.set_level(logging.INFO, logger="dinowm_rl.data.dataset")
    threads = [threading.Thread(target=worker) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors, errors
    assert len(results) == 2 and len(calls) == 1
    assert sum("reusing dataset" in r.getMessage() for r in caplog.records) == 1
    TrajectoryDataset(tmp_path / "ds")  # verifies sizes and digests
    assert sorted(p.name for p in tmp_path.iterdir()) == [".ds.lock", "ds"]  # no staging folder left


def test_a_held_lock_times_out_naming_the_holder(tmp_path):
    target = tmp_path / "ds"
    with folder_lock(target, "dataset generation"):
        with pytest.raises(DataError) as err:
            with folder_lock(target, "dataset generation", timeout_s=0.5):
                pass
    msg = one_line(err.value)
    assert f"pid {os.getpid()}" in msg and str(target) in msg
    assert sorted(p.name for p in tmp_path.iterdir()) == [".ds.lock"]  # the folder itself untouched


# -- 5. a dataset generated with other settings -------------------------------------------------
def test_dataset_of_another_spec_is_refused_without_generate(trained, tmp_path, recipe):
    before = snapshot(trained / "data")
    for stages in ("[encode,train,evaluate]", "[train]"):
        with pytest.raises(DataError) as err:
            recipe.run(tiny_config(tmp_path, f"data.dir={trained}/data", "data.n_episodes=7", f"stages={stages}"))
        msg = one_line(err.value)
        assert "data.n_episodes" in msg and "dataset 6" in msg and "config 7" in msg
    assert snapshot(trained / "data") == before


def test_results_report_the_dataset_actually_used(trained, tmp_path, recipe):
    saved = json.loads((trained / "run" / "results.json").read_text())
    assert saved["sizes"]["dataset_episodes"] == TrajectoryDataset(trained / "data").n_episodes == 6
    assert saved["sizes"]["trained_epochs"] == 1  # from the checkpoint's training log (train.epochs=1)
    # planning on random goals reads no dataset: the sizes come from the checkpoint, not the config
    results = recipe.run(tiny_config(tmp_path, "stages=[evaluate]", "data.n_episodes=9", "env.goal_source=random",
                                     f"eval.checkpoint={trained}/run/checkpoints/last.pt",
                                     "eval.random_baseline=false", "eval.video_episodes=0"))
    assert results["sizes"]["dataset_episodes"] == 6 and results["sizes"]["dataset_steps"] == 30


# -- 6./7. stages alone -------------------------------------------------------------------------
def test_generate_alone_and_encode_alone_succeed_without_results(tmp_path, recipe):
    assert recipe.run(tiny_config(tmp_path, "stages=[generate]")) == {}
    assert (tmp_path / "data" / "COMPLETE.json").is_file() and not (tmp_path / "data" / "latents").exists()
    assert recipe.run(tiny_config(tmp_path, "stages=[encode]")) == {}
    assert len([p for p in (tmp_path / "data" / "latents").iterdir() if p.is_dir()]) == 1
    assert not (tmp_path / "run" / "results.json").exists() and not (tmp_path / "run" / "checkpoints").exists()


def test_evaluate_alone_works_without_the_latent_cache(work, recipe):
    shutil.rmtree(work / "data" / "latents")
    data_before = snapshot(work / "data")
    results = recipe.run(tiny_config(work, "stages=[evaluate]"))
    assert results["n_episodes"] == 2 and (work / "run" / "results.json").is_file()
    assert snapshot(work / "data") == data_before  # no cache rebuilt, nothing written into data.dir


def test_generate_and_encode_on_a_finished_run_leave_its_outputs_alone(work, recipe):
    before = snapshot(work)
    results = (work / "run" / "results.json").read_bytes()
    assert recipe.run(tiny_config(work, "stages=[generate,encode]")) == {}
    assert (work / "run" / "results.json").read_bytes() == results
    assert snapshot(work) == before


# -- 8. a retrain that fails in evaluate --------------------------------------------------------
def test_retrain_then_failing_evaluate_leaves_no_current_looking_results(work, recipe, monkeypatch):
    out = work / "run"
    old_results, old_gif = (out / "results.json").read_bytes(), (out / "planning.gif").read_bytes()

    def broken(*args, **kwargs):
        raise RuntimeError("simulated evaluation crash")

    monkeypatch.setattr(pipeline, "load_world_model", broken)
    with pytest.raises(RuntimeError, match="simulated evaluation crash"):
        recipe.run(tiny_config(work, "stages=[train,evaluate]", "train.resume=true", "train.epochs=2"))
    assert not (out / "results.json").exists() and not (out / "planning.gif").exists()
    assert (out / "results.stale.json").read_bytes() == old_results
    assert (out / "planning.stale.gif").read_bytes() == old_gif
    assert torch.load(out / "checkpoints" / "last.pt", weights_only=True)["epoch"] == 2  # the retrain did happen


# -- 9. retraining over a checkpoint ------------------------------------------------------------
def test_training_over_a_checkpoint_without_resume_is_refused(work, recipe):
    before = snapshot(work)
    with pytest.raises(ConfigError) as err:
        recipe.run(tiny_config(work))
    msg = one_line(err.value)
    assert "out_dir" in msg and "last.pt" in msg and "train.resume" in msg
    assert snapshot(work) == before  # checkpoint bytes (and everything else) unchanged


# -- 10. data-free checks first -----------------------------------------------------------------
@pytest.mark.parametrize("override, key", [
    ("planner.num_candidates=0", "planner.num_candidates"), ("planner.top_k=1", "planner.top_k"),
    ("planner.name=nonexistent", "nonexistent"), ("+planner.precision=bf16", "planner.precision"),
])
def test_bad_planner_options_fail_before_any_folder_is_made(tmp_path, recipe, override, key):
    with pytest.raises(ConfigError) as err:
        recipe.run(tiny_config(tmp_path, override))
    assert key in one_line(err.value)
    assert list(tmp_path.iterdir()) == []  # neither data.dir nor out_dir (nor a lock) was created


def test_planner_precision_is_not_a_planner_key(tmp_path):
    """``planner.precision`` moved to ``eval.precision``: the old spelling is refused at composition."""
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match="planner.precision"):
        tiny_config(tmp_path, "planner.precision=bf16")
    assert list(tmp_path.iterdir()) == []


def test_unknown_group_option_on_the_command_line_is_one_line_exit_2(tmp_path):
    done = cli(tmp_path, "planner=nonexistent")
    assert_user_error(done, "planner")
    assert not (tmp_path / "data").exists()
    done = cli(tmp_path, "planner.precision=bf16")  # a key that no longer exists, without `+`
    assert_user_error(done, "planner.precision")


@pytest.mark.parametrize("script", ["dinowm.py", "dinowm_pusht.py", "planner_comparison.py", "diagnose.py"])
def test_a_bad_command_line_fails_before_torch_is_imported(script):
    """The recipes check their command line first (dinowm_rl/command_line.py): a typo costs a second,
    not the 10-15 s of importing torch, tensordict and TorchRL."""
    code = ("import runpy, sys\n"
            f"sys.argv = [{str(RECIPE.parent / script)!r}, 'train.batch_size=0']\n"
            "try:\n    runpy.run_path(sys.argv[0], run_name='__main__')\n"
            "except SystemExit as done:\n"
            "    print('exit', done.code, sorted(m for m in ('torch', 'tensordict', 'torchrl') if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "DINOWM_DEFAULT_MALLOC": "1"})
    assert done.stdout.strip() == "exit 2 []", done.stdout + done.stderr[-2000:]  # exit code 2, none imported
    assert done.stderr.strip().splitlines() == ["[dinowm][ERROR] - config key 'train.batch_size' must be > 0, got 0."]


def test_a_new_env_without_a_quick_encoder_file_is_told_which_file_to_add(tmp_path, monkeypatch, capsys):
    # a user registers env `mine` (its conf/env file) but adds no encoder/quick/mine.yaml
    recipe = load_recipe("dinowm")
    conf = tmp_path / "conf"
    shutil.copytree(recipe.CONF, conf)
    shutil.copy(conf / "env" / "point.yaml", conf / "env" / "mine.yaml")
    monkeypatch.setattr(recipe, "CONF", str(conf))
    with pytest.raises(SystemExit) as done:
        recipe.check_overrides(["env=mine"])
    error = capsys.readouterr().err.strip()
    assert done.value.code == 2 and "\n" not in error
    wanted = conf / "encoder" / "quick" / "mine.yaml"
    assert f"env=mine has none. Create {wanted}" in error and "or pass encoder=NAME" in error
    recipe.check_overrides(["env=mine", "encoder=resnet18"])  # the other way out: it composes
    # following the message's instructions word for word makes it compose
    lines = error.split("with the lines ")[1].split(" (the untrained")[0]
    wanted.write_text("\n".join(line.strip("'") for line in lines.split(", ")) + "\n")
    recipe.check_overrides(["env=mine"])
    assert recipe.quick_encoder_hint("In 'config': Could not find 'planner/nope'") is None


# -- 11. unknown registry names -----------------------------------------------------------------
@pytest.mark.parametrize("override", ["env.name=nope", "encoder.name=nope", "planner.name=nope"])
def test_unknown_names_are_config_errors(tmp_path, recipe, override):
    with pytest.raises(UnknownNameError) as err:
        recipe.run(tiny_config(tmp_path, override))
    assert isinstance(err.value, ConfigError)
    msg = one_line(err.value)
    assert "'nope'" in msg and override.split(".")[0] in msg
    assert list(tmp_path.iterdir()) == []


def test_unknown_env_name_on_the_command_line_is_one_line_exit_2(tmp_path):
    assert_user_error(cli(tmp_path, "env.name=nope"), "env", "nope")
    assert not (tmp_path / "data").exists()


# -- 12. encoder weights of another shape -------------------------------------------------------
def test_encoder_weights_of_another_shape_name_the_file(tmp_path, recipe):
    import timm

    vit = timm.create_model("vit_small_patch14_dinov2", pretrained=False, img_size=28, num_classes=0)
    state = vit.state_dict()
    state["blocks.0.mlp.fc1.weight"] = torch.zeros(100, 384)  # resized tensor
    weights = tmp_path / "weights" / "dinov2_wrong.pth"
    weights.parent.mkdir()
    torch.save(state, weights)
    before = snapshot(tmp_path / "weights")
    with pytest.raises(CheckpointError) as err:
        recipe.run(tiny_config(tmp_path, f"encoder.weights={weights}"))
    msg = one_line(err.value)
    assert str(weights) in msg and "blocks.0.mlp.fc1.weight" in msg
    assert snapshot(tmp_path / "weights") == before
    assert not (tmp_path / "data").exists()  # the encoder is built before any generation


# -- 13. checkpoints trained with other settings ------------------------------------------------
@pytest.mark.parametrize("overrides, key", [
    (("stages=[evaluate]", "model.depth=2"), "model.depth"),
    (("stages=[train,evaluate]", "train.resume=true", "train.epochs=2", "env.frameskip=2"), "env.frameskip"),
])
def test_checkpoint_of_another_model_config_names_the_key(work, recipe, overrides, key):
    before = snapshot(work)
    with pytest.raises(CheckpointError) as err:
        recipe.run(tiny_config(work, *overrides))
    msg = one_line(err.value)
    assert key in msg and "last.pt" in msg, msg
    assert snapshot(work) == before


def test_checkpoint_from_before_an_option_existed_loads_at_its_default_only(work):
    """A checkpoint written before ``model.predict_residual`` existed was trained without it: the
    option at its default matches; the option switched on does not."""
    from dinowm_rl.pipeline import check_checkpoint_matches
    from dinowm_rl.train.checkpoint import load_checkpoint, save_checkpoint

    path = work / "run" / "checkpoints" / "last.pt"
    payload = load_checkpoint(path)
    del payload["config"]["model_options"]["predict_residual"]
    old = work / "old.pt"
    save_checkpoint(old, payload)
    check_checkpoint_matches(old, tiny_settings(work), for_resume=False)
    with pytest.raises(CheckpointError, match="model.predict_residual: checkpoint '<absent>', config True"):
        check_checkpoint_matches(old, tiny_settings(work, "model.predict_residual=true"), for_resume=False)


def test_checkpoint_from_before_an_encoder_option_existed_loads_at_its_default_only(work):
    """A ResNet-18 checkpoint written before ``encoder.layer``/``encoder.grid`` existed read the
    pooled trunk: those options at their defaults match; another grid does not."""
    import dataclasses

    from dinowm_rl.pipeline import check_checkpoint_matches
    from dinowm_rl.train.checkpoint import load_checkpoint, save_checkpoint

    settings = tiny_settings(work, "encoder=resnet18")
    assert settings.encoder_options == {"layer": 4, "grid": 1}
    payload = load_checkpoint(work / "run" / "checkpoints" / "last.pt")
    payload["config"]["encoder"] = dataclasses.asdict(settings)["encoder"]
    payload["config"]["encoder_options"] = {}  # as written before the options existed
    old = work / "old_resnet.pt"
    save_checkpoint(old, payload)
    check_checkpoint_matches(old, settings, for_resume=False)
    with pytest.raises(CheckpointError, match="encoder.grid: checkpoint '<absent>', config 2"):
        check_checkpoint_matches(old, tiny_settings(work, "encoder=resnet18", "encoder.grid=2"), for_resume=False)


# -- 14. paths that cannot be created -----------------------------------------------------------
@pytest.mark.parametrize("key", ["out_dir", "data.dir"])
def test_paths_under_a_regular_file_name_the_key(tmp_path, recipe, key):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    other = "data.dir" if key == "out_dir" else "out_dir"
    with pytest.raises(DinoWMError) as err:
        recipe.run(tiny_config(tmp_path, f"{key}={blocker}/sub/x", f"{other}={tmp_path}/ok/x"))
    msg = one_line(err.value)
    assert key in msg and str(blocker) in msg
    assert blocker.read_text() == "not a folder"


def test_a_refused_data_dir_creates_no_out_dir(tmp_path, recipe):
    data = tmp_path / "mine"
    data.mkdir()
    (data / "thesis.tex").write_text("precious")
    with pytest.raises(DataError, match="data.dir"):
        recipe.run(tiny_config(tmp_path, f"data.dir={data}"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


# -- 15. unknown +keys --------------------------------------------------------------------------
@pytest.mark.parametrize("override, key", [("+train.epoch=5", "train.epoch"), ("+foo=1", "foo")])
def test_unknown_plus_keys_are_refused_naming_the_key(tmp_path, recipe, override, key):
    with pytest.raises(ConfigError) as err:
        recipe.run(tiny_config(tmp_path, override))
    assert f"'{key}'" in one_line(err.value)
    assert list(tmp_path.iterdir()) == []


def test_unknown_plus_key_on_the_command_line_is_one_line_exit_2(tmp_path):
    assert_user_error(cli(tmp_path, "+train.epoch=5"), "train.epoch")
    assert not (tmp_path / "data").exists()


# -- 16. pickled or corrupt files ---------------------------------------------------------------
class _NotATensor:
    pass


@pytest.mark.parametrize("as_what", ["eval.checkpoint", "encoder.weights"])
def test_pickled_files_are_refused_without_unsafe_advice(tmp_path, recipe, as_what):
    bad = tmp_path / "given" / "pickled.pt"
    bad.parent.mkdir()
    torch.save({"model": _NotATensor(), "config": {}, "world_model_config": {}}, bad)
    before = snapshot(tmp_path / "given")
    stages = "stages=[evaluate]" if as_what == "eval.checkpoint" else "stages=[encode]"  # the encoder loads first
    with pytest.raises(CheckpointError) as err:
        recipe.run(tiny_config(tmp_path, stages, f"{as_what}={bad}"))
    msg = one_line(err.value)
    assert str(bad) in msg and "weights_only" not in msg and "\x1b" not in msg
    assert snapshot(tmp_path / "given") == before


def test_truncated_checkpoint_message_is_one_line(work, recipe):
    last = work / "run" / "checkpoints" / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])
    with pytest.raises(CheckpointError) as err:
        recipe.run(tiny_config(work, "stages=[evaluate]"))
    msg = one_line(err.value)
    assert str(last) in msg and "weights_only" not in msg


# -- 17./18. progress bars and file modes ---------------------------------------------------------
# (the command line's own run: tests/test_recipe_smoke.py::test_the_command_line_entry_point)
def test_in_process_outputs_share_one_mode(trained):
    out = trained / "run"
    umask = os.umask(0)
    os.umask(umask)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in [*out.iterdir(), *(out / "checkpoints").iterdir()]
             if p.is_file()}
    assert modes == {name: 0o666 & ~umask for name in modes}


def test_a_marker_another_rank_is_writing_is_not_a_foreign_file(tmp_path):
    """Under torchrun, rank 1 may list ``out_dir`` while rank 0 writes its ownership marker
    atomically (a ``.dinowm-rl.json.tmp-<pid>`` file): that temp file is ours, any other is not."""
    from dinowm_rl.data.atomic import OWNER_MARKER, check_replaceable
    from dinowm_rl.errors import DataError

    (tmp_path / f".{OWNER_MARKER}.tmp-12345").write_text("{")
    check_replaceable(tmp_path, "run", "out_dir")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="notes.txt"):
        check_replaceable(tmp_path, "run", "out_dir")


def test_a_marker_another_rank_publishes_between_the_two_looks_is_not_a_foreign_file(tmp_path, monkeypatch):
    """The other window of the same race: rank 0 renames its marker into place after rank 1 read
    "no marker" and before rank 1 lists the folder, which then shows only our marker."""
    from dinowm_rl.data import atomic
    from dinowm_rl.errors import DataError

    real, reads = atomic.owner_kind, []

    def owner_kind_while_rank_0_publishes(folder):
        reads.append(folder)
        if len(reads) == 1:  # rank 1's first read: no marker yet; rank 0 publishes it right after
            atomic.mark_owned(folder, "run")
            return None
        return real(folder)

    monkeypatch.setattr(atomic, "owner_kind", owner_kind_while_rank_0_publishes)
    atomic.check_replaceable(tmp_path, "run", "out_dir")
    assert len(reads) == 2
    (tmp_path / atomic.OWNER_MARKER).unlink()
    atomic.mark_owned(tmp_path, "dataset")  # a marker of another kind stays a refusal
    reads.clear()
    reads.append("done")  # no more publishing
    with pytest.raises(DataError, match="already holds files"):
        atomic.check_replaceable(tmp_path, "run", "out_dir")


@pytest.mark.parametrize("model", ["dreamerv3", "iris", "tdmpc2"])
def test_a_frame_decoder_for_a_model_without_frame_latents_is_refused_before_any_data(tmp_path, model):
    # the decoder decodes frozen-encoder latents; these models learn their own encoder from pixels
    with pytest.raises(ConfigError, match=f"'decoder'=transposed_conv .* model={model} learns its own encoder"):
        load_recipe("dinowm").run(tiny_config(tmp_path, "env=point", f"model={model}", "decoder=transposed_conv",
                                              drop=DINOWM_ONLY))
    assert not (tmp_path / "data").exists()
