import pytest
import torch
from safetensors.torch import load_file

from dinowm_rl import pipeline
from dinowm_rl.errors import CheckpointError
from helpers import tiny_settings, train_tiny


def _train(cfg):
    trainer = train_tiny(cfg)
    return trainer.model, trainer


def tiny_config(tmp_path, *overrides):  # validated settings, under the name these tests use
    return tiny_settings(tmp_path, *overrides)


def test_resume_continues_exactly_where_training_stopped(tmp_path):
    straight, _ = _train(tiny_config(tmp_path / "a", "train.epochs=2"))
    _train(tiny_config(tmp_path / "b", "train.epochs=1"))
    resumed, trainer = _train(tiny_config(tmp_path / "b", "train.epochs=2", "train.resume=true"))
    assert [h["epoch"] for h in trainer.epoch_log] == [1, 2]
    for (name, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)


def test_checkpoint_loads_without_pickled_code_on_any_device_and_as_safetensors(tmp_path):
    cfg = tiny_config(tmp_path)
    model, _ = _train(cfg)
    path = pipeline.checkpoint_path(cfg)
    payload = torch.load(path, weights_only=True, map_location="cpu")
    assert payload["config"]["seed"] == cfg.seed and "normalizers" in payload
    loaded, _ = pipeline.load_world_model(path, device="cpu")
    for a, b in zip(model.state_dict().values(), loaded.state_dict().values()):
        torch.testing.assert_close(a, b)
    tensors = load_file(str(path.parent / "world_model.safetensors"))
    torch.testing.assert_close(tensors["predictor.pos_embedding"], model.predictor.pos_embedding.detach())


def test_truncated_or_missing_checkpoint_names_the_file(tmp_path):
    cfg = tiny_config(tmp_path)
    _train(cfg)
    path = pipeline.checkpoint_path(cfg)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="last.pt"):
        pipeline.load_world_model(path)
    with pytest.raises(CheckpointError, match="does not exist"):
        pipeline.load_world_model(tmp_path / "nothing.pt")


@pytest.mark.parametrize("schedule", [(), ("train.lr_schedule=cosine", "train.warmup_steps=2")],
                         ids=["constant_lr", "cosine_lr"])
def test_crash_mid_epoch_loses_only_the_steps_since_the_last_checkpoint(tmp_path, monkeypatch, schedule):
    from dinowm_rl.train import trainer as trainer_module

    over = ("train.epochs=1", "train.max_steps_per_epoch=5", "train.checkpoint_every=2", "model.dropout=0.1", *schedule)
    straight, _ = _train(tiny_config(tmp_path / "a", *over))

    real_call = trainer_module.WindowBatcher.__call__
    calls = {"n": 0}

    def crash_at_fourth_train_batch(self, starts):
        calls["n"] += 1
        if calls["n"] == 4:
            raise RuntimeError("simulated crash")
        return real_call(self, starts)

    monkeypatch.setattr(trainer_module.WindowBatcher, "__call__", crash_at_fourth_train_batch)
    with pytest.raises(RuntimeError, match="simulated crash"):
        _train(tiny_config(tmp_path / "b", *over))
    monkeypatch.undo()
    saved = torch.load(tmp_path / "b" / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert (saved["epoch"], saved["step_in_epoch"]) == (0, 2)  # the step-2 checkpoint survived

    resumed, trainer = _train(tiny_config(tmp_path / "b", *over, "train.resume=true"))
    assert trainer.global_step == 5
    for (name, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)


def test_training_without_a_latent_cache(tmp_path):
    cfg = tiny_config(tmp_path, "encoder.cache=false")
    _, trainer = _train(cfg)
    assert len(trainer.epoch_log) == 1 and trainer.epoch_log[0]["val_loss"] > 0
    assert not (tmp_path / "data" / "latents").exists()


def test_a_checkpoint_refuses_latents_of_another_encoder(tmp_path):
    cfg = tiny_config(tmp_path)
    _train(cfg)
    other = pipeline.build_encoder(tiny_config(tmp_path, "seed=3"))  # random weights with another seed
    with pytest.raises(CheckpointError, match="trained on encoder latents"):
        pipeline.load_world_model(pipeline.checkpoint_path(cfg), encoder=other)
    pipeline.load_world_model(pipeline.checkpoint_path(cfg), encoder=pipeline.build_encoder(cfg))
