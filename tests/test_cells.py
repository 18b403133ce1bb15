"""Table cells (dinowm_rl.evaluation.cells): a stopped table resumes where it stopped."""
import pytest
from omegaconf import OmegaConf

from dinowm_rl.data.atomic import write_json_atomic
from dinowm_rl.evaluation.cells import run_cell


def compose(overrides):
    return OmegaConf.merge({"stages": ["train", "evaluate"], "progress": True, "train": {"epochs": 2, "resume": False},
                            "eval": {"n": 1, "oracle_workers": 0}}, OmegaConf.from_dotlist(list(overrides)))


class FakeRecipe:
    """Stands for recipes/dinowm.py run(): a checkpoint after each epoch, then results.json."""

    def __init__(self, out, crash_after_epoch=None):
        self.out, self.crash_after_epoch, self.calls = out, crash_after_epoch, []

    def __call__(self, cfg):
        self.calls.append((list(cfg.stages), bool(cfg.train.resume)))
        if "train" in cfg.stages:
            (self.out / "checkpoints").mkdir(parents=True, exist_ok=True)
            start = int((self.out / "checkpoints" / "last.pt").read_text()) if cfg.train.resume else 0
            for epoch in range(start + 1, cfg.train.epochs + 1):
                (self.out / "checkpoints" / "last.pt").write_text(str(epoch))
                if epoch == self.crash_after_epoch:
                    self.crash_after_epoch = None
                    raise RuntimeError("killed")
        write_json_atomic(self.out / "results.json", {"epochs": int((self.out / "checkpoints" / "last.pt").read_text())})
        return {"epochs": 2}


def test_a_cell_killed_mid_training_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "cell"
    recipe = FakeRecipe(out, crash_after_epoch=1)
    with pytest.raises(RuntimeError):
        run_cell(recipe, compose, [], out)
    assert run_cell(recipe, compose, [], out) == {"epochs": 2}
    assert recipe.calls == [(["train", "evaluate"], False), (["train", "evaluate"], True)]
    assert run_cell(recipe, compose, ["progress=false", "eval.oracle_workers=2"], out) == {"epochs": 2}
    assert len(recipe.calls) == 2  # finished: read back (progress and worker counts change no result)


def test_a_cell_killed_while_planning_replans_without_retraining(tmp_path):
    out = tmp_path / "cell"
    recipe = FakeRecipe(out)
    run_cell(recipe, compose, [], out)
    (out / "results.json").unlink()  # as if the evaluate stage had died before writing it
    run_cell(recipe, compose, ["eval.n=2"], out)
    assert recipe.calls[-1] == (["evaluate"], False)


def test_a_cell_never_claims_a_folder_it_did_not_write(tmp_path):
    from dinowm_rl.errors import DataError

    out = tmp_path / "cell"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    recipe = FakeRecipe(out)
    with pytest.raises(DataError, match="did not write"):
        run_cell(recipe, compose, [], out)
    assert recipe.calls == [] and sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_the_encoder_group_retrains_a_cell_only_for_a_model_that_reads_it(tmp_path):
    # dreamerv3 learns its own encoder from pixels: encoder.* plays no part in its results
    pixels, latents = tmp_path / "dreamerv3", tmp_path / "dinowm"
    for out, model in ((pixels, "dreamerv3"), (latents, "dinowm")):
        recipe = FakeRecipe(out)
        run_cell(recipe, compose, [f"model.name={model}", "encoder.name=resnet18"], out)
        run_cell(recipe, compose, [f"model.name={model}", "encoder.name=dinov2_vits14"], out)
        expected = ([(["train", "evaluate"], False)] if model == "dreamerv3"  # read back as it was
                    else [(["train", "evaluate"], False)] * 2)  # another encoder: retrained
        assert recipe.calls == expected, model
    assert (latents / "checkpoints.stale").exists() and not (pixels / "checkpoints.stale").exists()
