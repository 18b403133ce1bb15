"""The optional frame decoder: shapes, its separation from the predictor, image metrics, outputs."""
import pytest
import torch

from dinowm_rl.models.decoder import TransposedConvDecoder, image_metrics
from helpers import load_recipe, tiny_config


@pytest.mark.parametrize("patches, frame", [(36, 64), (16, 28), (256, 224), (1, 64), (4, 96)])
def test_decoder_output_shape_and_range_for_each_encoder_grid(patches, frame):
    dec = TransposedConvDecoder(num_patches=patches, emb_dim=12, frame_size=frame, channels=16)
    out = dec(torch.randn(3, patches, 12))
    assert out.shape == (3, frame, frame, 3)
    assert out.min() >= 0 and out.max() <= 1


def test_decoder_refuses_a_non_square_patch_grid():
    with pytest.raises(ValueError, match="square patch grid"):
        TransposedConvDecoder(num_patches=6, emb_dim=4, frame_size=32)


def test_ssim_of_a_frame_with_itself_is_one_and_noise_lowers_both_metrics():
    x = torch.rand(2, 32, 32, 3, generator=torch.Generator().manual_seed(0))
    same = image_metrics(x, x)
    noisy = image_metrics((x + 0.2 * torch.randn(x.shape, generator=torch.Generator().manual_seed(1))).clamp(0, 1), x)
    assert same["ssim"] == pytest.approx(1.0, abs=1e-5)
    assert noisy["ssim"] < 0.9 and noisy["psnr"] < 20 < same["psnr"]


def _model_state(tmp_path):
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    return payload["model"]


def test_decoder_on_leaves_the_predictor_training_identical_and_draws_what_it_imagines(tmp_path):
    recipe = load_recipe("dinowm")
    common = ("env=point", "eval.oracle=false", "eval.random_baseline=false", "eval.video_episodes=1",
              "decoder.epochs=1", "decoder.channels=16", "decoder.steps=3", "decoder.trajectories=1")
    off = recipe.run(tiny_config(tmp_path / "off", *common))
    on = recipe.run(tiny_config(tmp_path / "on", *common, "decoder=transposed_conv"))
    a, b = _model_state(tmp_path / "off"), _model_state(tmp_path / "on")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert off["imagination"] is None and off["success_rate"] == on["success_rate"]
    run = tmp_path / "on" / "run"
    assert not (tmp_path / "off" / "run" / "planning_imagined.gif").exists()
    assert "decoder ceiling" in (run / "image_metrics.md").read_text()
    for name in ("imagination.png", "latent_error.png", "planning_imagined.gif", "checkpoints/decoder.pt"):
        assert (run / name).stat().st_size > 0, name
    metrics = on["imagination"]["image_metrics"]
    assert 0 < metrics["decoder_ceiling"]["psnr"] and -1 <= metrics["ssim"] <= 1
    assert metrics["lpips"] is None and "unavailable offline" in metrics["lpips_status"]
    assert on["imagination"]["steps_ahead"] == [1, 2, 3] and len(on["imagination"]["latent_mse"]) == 3
