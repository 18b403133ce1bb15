import hashlib

import pytest
import torch

from dinowm_rl.data import DatasetSpec, LatentCache, TrajectoryDataset, build_latent_cache, generate_dataset
from dinowm_rl.data import dataset as dataset_module
from dinowm_rl.encoders import make_encoder
from dinowm_rl.errors import DataError

SPEC = DatasetSpec(env="pusht", n_episodes=3, steps=12, seed=5, render_size=28)


def _digest(ds):
    h = hashlib.sha256()
    for key in ("pixels", "action", "proprio", "state", "episode"):
        h.update(ds.data[key].contiguous().numpy().tobytes())
    return h.hexdigest()


def test_generation_is_deterministic_and_well_formed(tmp_path):
    a = generate_dataset(SPEC, tmp_path / "a", progress=False)
    b = generate_dataset(SPEC, tmp_path / "b", progress=False)
    assert _digest(a) == _digest(b)
    assert len(a) == 3 * 13 and a.pixels.dtype == torch.uint8 and a.pixels.shape[1:] == (28, 28, 3)
    assert a.data["episode"].tolist() == sum([[i] * 13 for i in range(3)], [])
    assert (a.actions[12] == 0).all()  # padding row after each episode's last action
    # reopening reads the same bytes; a different seed gives different data
    assert _digest(TrajectoryDataset(tmp_path / "a")) == _digest(a)
    c = generate_dataset(DatasetSpec(**{**SPEC.to_dict(), "seed": 6}), tmp_path / "c", progress=False)
    assert _digest(c) != _digest(a)


def test_two_worker_processes_generate_the_same_dataset(tmp_path):
    spec = DatasetSpec(env="pusht", n_episodes=4, steps=6, seed=2, render_size=16)
    one = generate_dataset(spec, tmp_path / "one", progress=False, workers=1)
    two = generate_dataset(spec, tmp_path / "two", progress=False, workers=2)
    assert _digest(one) == _digest(two)
    assert one.meta["digest"] == two.meta["digest"] and one.meta["episodes_moving_object"] == two.meta["episodes_moving_object"]


def test_interrupted_generation_leaves_nothing_that_looks_complete(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = dataset_module.collect_episode

    def crash_on_second(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(dataset_module, "collect_episode", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(SPEC, tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()
    assert [p.name for p in tmp_path.iterdir()] == [".ds.lock"]  # the staging folder is gone too
    with pytest.raises(DataError, match="ds"):
        TrajectoryDataset(tmp_path / "ds")


def test_reusing_a_folder_with_another_spec_is_refused(tmp_path):
    generate_dataset(SPEC, tmp_path / "ds", progress=False)
    with pytest.raises(DataError, match="different dataset"):
        generate_dataset(DatasetSpec(**{**SPEC.to_dict(), "steps": 10}), tmp_path / "ds", progress=False)


def test_latent_cache_encodes_once_is_keyed_by_encoder_and_detects_corruption(tmp_path, monkeypatch):
    ds = generate_dataset(SPEC, tmp_path / "ds", progress=False)
    enc = make_encoder("dinov2_vits14", resolution=28, weights="random", seed=0)
    cache = build_latent_cache(ds, enc, batch_size=16, progress=False)
    assert cache.shape == (len(ds), 4, 384)
    torch.testing.assert_close(cache[torch.tensor([0, 5])], enc(ds.pixels[[0, 5]]), atol=2e-2, rtol=1e-2)

    # second build reuses the files: the encoder is not called again
    monkeypatch.setattr(type(enc), "forward", lambda *a, **k: (_ for _ in ()).throw(AssertionError("re-encoded")))
    again = build_latent_cache(ds, enc, progress=False)
    assert again.path == cache.path
    monkeypatch.undo()

    other = make_encoder("dinov2_vits14", resolution=28, weights="random", seed=1)
    assert build_latent_cache(ds, other, progress=False).path != cache.path

    with open(cache.path / "latents.memmap", "r+b") as f:
        f.truncate(100)
    with pytest.raises(DataError, match="wrong size"):
        LatentCache(cache.path, ds)


def test_staging_folders_of_killed_runs_are_cleaned_and_never_read(tmp_path):
    # A run killed with SIGKILL leaves its staging folder behind; the next run removes it.
    stale = tmp_path / ".ds.partial-999999999"
    stale.mkdir()
    (stale / "COMPLETE.json").write_text("{}")
    (stale / ".dinowm-rl.json").write_text('{"kind": "dataset"}')
    with pytest.raises(DataError):
        TrajectoryDataset(tmp_path / "ds")
    generate_dataset(SPEC, tmp_path / "ds", progress=False)
    assert not stale.exists() and (tmp_path / "ds" / "COMPLETE.json").exists()


def test_on_the_fly_latents_match_the_cache(tmp_path):
    from dinowm_rl.data.latent_cache import EncodedOnTheFly

    ds = generate_dataset(SPEC, tmp_path / "ds", progress=False)
    enc = make_encoder("dinov2_vits14", resolution=28, weights="random", seed=0)
    cache = build_latent_cache(ds, enc, progress=False)
    rows = torch.tensor([[0, 3], [7, 20]])
    live = EncodedOnTheFly(ds, enc)
    assert live.shape == cache.shape
    torch.testing.assert_close(live[rows], cache[rows], atol=2e-2, rtol=1e-2)


def test_a_kill_between_moving_aside_and_replacing_keeps_the_old_folder(tmp_path):
    """staged_directory moves an old folder aside before renaming the new one in; if a run dies
    in between, the next run puts the old folder back (it is never left with neither)."""
    from dinowm_rl.data.atomic import OWNER_MARKER, staged_directory

    final = tmp_path / "ds"
    with staged_directory(final, "dataset", "data.dir") as tmp:
        (tmp / "v").write_text("old")
    aside = tmp_path / ".ds.replaced-999999999"  # as a killed run leaves it
    final.rename(aside)
    with staged_directory(final, "dataset", "data.dir") as tmp:
        assert (final / "v").read_text() == "old"  # restored before anything else happens
        (tmp / "v").write_text("new")
    assert (final / "v").read_text() == "new" and (final / OWNER_MARKER).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
