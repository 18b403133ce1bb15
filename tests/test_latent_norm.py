"""model.latent_norm=standardize (per feature) and scale (one shared scale): normalised latents in
training, decoding and planning."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from dinowm_rl import pipeline
from dinowm_rl.data import Normalizer, StandardizedLatents, fit_latent_normalizer
from dinowm_rl.data.latent_cache import open_latent_cache
from dinowm_rl.errors import ConfigError
from helpers import tiny_settings, train_tiny


def test_fit_is_the_mean_and_std_over_frames_and_patches_per_feature():
    g = torch.Generator().manual_seed(0)
    latents = torch.randn(50, 3, 4, generator=g) * torch.tensor([1.0, 2.0, 0.5, 3.0]) + torch.tensor([5.0, -1.0, 0.0, 2.0])
    rows = torch.arange(10, 40)
    norm = fit_latent_normalizer(latents, rows, batch=7)  # several read batches
    flat = latents[rows].reshape(-1, 4).double()
    assert torch.allclose(norm.mean.double(), flat.mean(0), atol=1e-5)
    assert torch.allclose(norm.std.double(), flat.std(0), atol=1e-5)
    z = StandardizedLatents(latents, norm)[rows].reshape(-1, 4)
    assert torch.allclose(z.mean(0), torch.zeros(4), atol=1e-4) and torch.allclose(z.std(0), torch.ones(4), atol=1e-4)
    assert StandardizedLatents(latents, norm).shape == latents.shape


def test_fit_subsamples_evenly_and_deterministically():
    latents = torch.arange(1000.0).view(1000, 1, 1)
    norm = fit_latent_normalizer(latents, torch.arange(1000), max_frames=11)  # rows 0, 99.9, ..., 999
    assert norm.mean.item() == pytest.approx(499.5, abs=1.0)
    assert torch.equal(norm.mean, fit_latent_normalizer(latents, torch.arange(1000), max_frames=11).mean)


def test_a_constant_feature_gets_a_floor_std_not_a_division_by_zero():
    latents = torch.ones(8, 2, 2)
    out = StandardizedLatents(latents, fit_latent_normalizer(latents, torch.arange(8)))[torch.arange(8)]
    assert torch.isfinite(out).all() and torch.equal(out, torch.zeros_like(out))


def test_a_dead_feature_that_moves_later_is_not_blown_up():
    g = torch.Generator().manual_seed(0)
    latents = torch.randn(20, 3, 2, generator=g)
    latents[:, :, 1] = 0.0  # a dead channel in every fitted frame
    norm = fit_latent_normalizer(latents, torch.arange(20))
    assert norm.std[1] == pytest.approx(0.01 * float(norm.std[0]) / 2, rel=1e-4)  # 1 % of the mean of (std0, 0)
    assert norm.normalize(torch.tensor([0.0, 0.05])).abs().max() < 20  # not 0.05 / 1e-6


@pytest.mark.parametrize("mode", ["standardize", "scale"])
def test_trained_model_plans_on_latents_standardised_as_in_training(tmp_path, mode):
    settings = tiny_settings(tmp_path, "env=point", f"model.latent_norm={mode}")
    trainer = train_tiny(settings)
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=False)
    saved = Normalizer.from_dict(payload["normalizers"]["latent"])
    dataset = pipeline.open_dataset(settings)
    encoder = pipeline.build_encoder(settings)
    raw = open_latent_cache(dataset, encoder)
    rows = torch.arange(5)
    # training read the standardised cache ...
    assert torch.allclose(trainer.train_batches.frames[rows], saved.normalize(raw[rows]))
    assert saved.std.min() > 0 and not torch.allclose(saved.mean, torch.zeros_like(saved.mean))
    assert torch.all(saved.std == saved.std[0]) == (mode == "scale")  # scale: one std shared by every feature
    # ... and the model env standardises what the encoder sees in the same way
    model, payload = pipeline.load_world_model(tmp_path / "run" / "checkpoints" / "last.pt", encoder=encoder)
    env = pipeline.make_eval_env(settings)
    model_env = pipeline.make_model_env(payload, model, encoder, env, settings, "cpu")
    obs = TensorDict({"pixels": dataset.pixels[rows], "proprio": dataset.proprio[rows]}, batch_size=[5])
    frame, _ = model_env.encode_observations(obs)
    assert torch.allclose(frame, saved.normalize(encoder(dataset.pixels[rows]).float()), atol=1e-4)
    check_env_specs(model_env, return_contiguous=False)


def test_latent_norm_none_keeps_the_encoders_latents(tmp_path):
    settings = tiny_settings(tmp_path, "env=point")
    trainer = train_tiny(settings)
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=False)
    assert "latent" not in payload["normalizers"]
    assert not isinstance(trainer.train_batches.frames, StandardizedLatents)


def test_an_unknown_latent_norm_is_refused_by_name(tmp_path):
    with pytest.raises(ConfigError, match="model.latent_norm"):
        pipeline.model_options(tiny_settings(tmp_path, "env=point", "model.latent_norm=whiten"))
