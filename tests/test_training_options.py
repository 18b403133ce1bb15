"""train.logger (TorchRL loggers), train.precision, train.compile and the lr schedule."""
import importlib.util

import pytest
import torch

from dinowm_rl.errors import ConfigError
from dinowm_rl.train.trainer import lr_factor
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


def _lrs_applied(monkeypatch, settings):
    """Train; every optimiser step's lr of each parameter group, and the trainer."""
    applied = []
    real_step = torch.optim.AdamW.step

    def recording_step(self, *args, **kwargs):
        applied.append([group["lr"] for group in self.param_groups])
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", recording_step)
    trainer = train_tiny(settings)
    return torch.tensor(applied), trainer


def test_cosine_schedule_warms_up_then_decays_every_group_to_zero(tmp_path, monkeypatch):
    over = ("env=point", "train.epochs=2", "train.max_steps_per_epoch=6", "train.lr_predictor=1e-3",
            "train.lr_embeddings=2e-3")
    constant, plain = _lrs_applied(monkeypatch, tiny_settings(tmp_path / "a", *over))
    cosine, trainer = _lrs_applied(monkeypatch, tiny_settings(tmp_path / "b", *over, "train.lr_schedule=cosine",
                                                              "train.warmup_steps=3"))
    assert len(cosine) == trainer.global_step == 12
    base = constant[0]
    assert torch.equal(constant, base.expand_as(constant))  # the default keeps every lr as configured
    assert sorted(base.tolist()) != [base[0].item()] * len(base)  # two different group lrs, each scheduled
    factors = torch.tensor([lr_factor(s, 12, "cosine", 3) for s in range(12)])
    torch.testing.assert_close(cosine, base * factors[:, None])
    assert cosine[0].tolist() == pytest.approx((base / 3).tolist())  # warm-up starts at base / warmup_steps
    assert cosine[3].tolist() == pytest.approx(base.tolist())  # then the full lr
    assert cosine[-1].tolist() == pytest.approx([0.0] * len(base))  # and reaches 0 at the last step
    a, b = plain.model.state_dict(), trainer.model.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)


def test_lr_factor_is_monotone_after_warm_up_and_refuses_bad_schedules(tmp_path):
    values = [lr_factor(s, 50, "cosine", 5) for s in range(50)]
    assert values[:5] == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0])
    assert all(a >= b for a, b in zip(values[4:], values[5:]))
    with pytest.raises(ConfigError, match="train.lr_schedule"):
        tiny_settings(tmp_path, "env=point", "train.lr_schedule=linear")
    with pytest.raises(ConfigError, match="train.warmup_steps"):
        tiny_settings(tmp_path, "env=point", "train.warmup_steps=-1")
