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


def _tiny_joint(into_predictor: bool):
    from tensordict import TensorDict

    from dinowm_rl import DinoWorldModel, WorldModelConfig
    from dinowm_rl.models.decoder import JointDecoderLoss
    from dinowm_rl.models.dinowm import DINOWM

    torch.manual_seed(0)
    wm = DinoWorldModel(WorldModelConfig(emb_dim=8, num_patches=4, history=2, action_dim=2, proprio_dim=2, depth=1,
                                         heads=1, dim_head=4, mlp_dim=8, dropout=0.0))
    joint = JointDecoderLoss(DINOWM, wm, TransposedConvDecoder(4, 8, 8, channels=8), into_predictor=into_predictor)
    batch = TensorDict({"frames": torch.randn(3, 3, 4, 8), "proprio": torch.randn(3, 3, 2),
                        "action": torch.randn(3, 2, 2),
                        "pixels": torch.randint(0, 256, (3, 3, 8, 8, 3), dtype=torch.uint8)}, batch_size=[3])
    return wm, joint, batch


@pytest.mark.parametrize("into_predictor", [False, True])
def test_joint_decoder_loss_reaches_the_predictor_only_when_asked(into_predictor):
    wm, joint, batch = _tiny_joint(into_predictor)
    wm.loss(batch["frames"], batch["proprio"], batch["action"])["loss"].backward()
    alone = {k: p.grad.clone() for k, p in wm.predictor.named_parameters()}
    wm.zero_grad()
    out = joint(batch)
    out["loss"].backward()
    same = all(torch.equal(alone[k], p.grad) for k, p in wm.predictor.named_parameters())
    assert same is (not into_predictor)
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in joint.decoder.parameters())
    assert out["decoder_loss"] > 0 and torch.isclose(out["loss"], out["world_model_loss"] + out["decoder_loss"])


def test_joint_training_keeps_the_predictor_as_without_a_decoder_unless_its_loss_flows_in(tmp_path):
    recipe = load_recipe("dinowm")
    common = ("env=point", "eval.oracle=false", "eval.random_baseline=false", "eval.video_episodes=0",
              "decoder.channels=16", "decoder.steps=2", "decoder.trajectories=1", "stages=[generate,encode,train]",
              f"data.dir={tmp_path}/data")
    recipe.run(tiny_config(tmp_path / "off", *common))
    recipe.run(tiny_config(tmp_path / "kept_out", *common, "decoder=transposed_conv", "decoder.joint=true"))
    recipe.run(tiny_config(tmp_path / "flows_in", *common, "decoder=transposed_conv", "decoder.joint=true",
                           "decoder.loss_into_predictor=true"))
    off, kept, flows = (_model_state(tmp_path / name) for name in ("off", "kept_out", "flows_in"))
    assert all(torch.equal(off[k], kept[k]) for k in off)
    assert not all(torch.equal(off[k], flows[k]) for k in off)
    saved = torch.load(tmp_path / "flows_in" / "run" / "checkpoints" / "decoder.pt", weights_only=True)
    assert saved["report"]["joint"] is True and saved["report"]["loss_into_predictor"] is True
    assert saved["report"]["val_reconstruction"]["frames"] > 0
    last = torch.load(tmp_path / "kept_out" / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert "decoder" in last and last["epoch_log"][-1]["val_decoder_loss"] > 0


@pytest.mark.parametrize("overrides, key", [(("decoder=transposed_conv", "decoder.loss_into_predictor=true"),
                                             "decoder.loss_into_predictor"),
                                            (("decoder.joint=true",), "decoder.joint")])
def test_joint_options_without_what_they_need_name_the_key(tmp_path, overrides, key):
    from dinowm_rl.errors import ConfigError

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_recipe("dinowm").run(tiny_config(tmp_path, *overrides))
