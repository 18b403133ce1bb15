"""train.logger (TorchRL loggers), train.precision and train.compile."""
import importlib.util

import pytest
import torch

from dinowm_rl.errors import ConfigError
from helpers import tiny_settings, train_tiny


def _read_scalars(path):
    return [tuple(float(x) for x in line.split(",")) for line in path.read_text().splitlines()]


def test_csv_logger_records_every_step_and_every_epochs_validation(tmp_path):
    settings = tiny_settings(tmp_path, "env=point", "train.epochs=2")
    trainer = train_tiny(settings)
    scalars = tmp_path / "run" / "logs" / "train" / "scalars"
    steps = _read_scalars(scalars / "train" / "loss.csv")
    assert [s for s, _ in steps] == [s for s, _ in trainer.step_losses]
    assert [v for _, v in steps] == pytest.approx([v for _, v in trainer.step_losses])
    assert [v for _, v in _read_scalars(scalars / "val" / "loss.csv")] == pytest.approx([e["val_loss"] for e in trainer.epoch_log])


def test_logger_none_writes_nothing(tmp_path):
    train_tiny(tiny_settings(tmp_path, "env=point", "train.logger=none"))
    assert not (tmp_path / "run" / "logs").exists()


def test_bf16_training_changes_the_arithmetic_and_stays_finite(tmp_path):
    fp32 = train_tiny(tiny_settings(tmp_path / "a", "env=point"))
    bf16 = train_tiny(tiny_settings(tmp_path / "b", "env=point", "train.precision=bf16"))
    assert all(torch.isfinite(torch.tensor([v for _, v in bf16.step_losses])))
    a, b = fp32.model.state_dict(), bf16.model.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)  # autocast really ran


def test_compile_compiles_the_predictor_in_place_keeping_parameter_names(tmp_path, monkeypatch):
    compiled = []
    monkeypatch.setattr(torch.nn.Module, "compile", lambda self, *a, **k: compiled.append(type(self).__name__))
    trainer = train_tiny(tiny_settings(tmp_path, "env=point", "train.compile=true"))
    assert compiled == ["CausalFramePredictor"]
    assert all(not k.startswith("_orig_mod") for k in trainer.model.state_dict())


@pytest.mark.skipif(importlib.util.find_spec("wandb") is not None, reason="wandb is installed")
def test_a_logger_whose_package_is_missing_names_it(tmp_path):
    with pytest.raises(ConfigError, match="wandb"):
        train_tiny(tiny_settings(tmp_path, "env=point", "train.logger=wandb"))
