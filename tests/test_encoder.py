import pytest
import torch

from dinowm_rl.encoders import make_encoder
from dinowm_rl.errors import CheckpointError, ConfigError, WeightsUnavailableError

FRAMES = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)


def test_random_weights_are_reproducible_and_reported():
    a = make_encoder("dinov2_vits14", resolution=56, weights="random", seed=1)
    b = make_encoder("dinov2_vits14", resolution=56, weights="random", seed=1)
    assert a.info.weights_id == "random:seed=1" and not a.info.pretrained
    assert a(FRAMES).shape == (2, 16, 384)
    torch.testing.assert_close(a(FRAMES), b(FRAMES))


def test_loads_a_timm_layout_checkpoint_the_test_writes(tmp_path):
    src = make_encoder("dinov2_vits14", resolution=56, weights="random", seed=7)
    path = tmp_path / "vits14.pt"
    torch.save(src.vit.state_dict(), path)
    loaded = make_encoder("dinov2_vits14", resolution=56, weights=str(path), seed=0)
    assert loaded.info.weights_id.startswith(f"file:{path}@")
    assert loaded.info.pretrained
    torch.testing.assert_close(loaded(FRAMES), src(FRAMES))
    other = make_encoder("dinov2_vits14", resolution=56, weights="random", seed=0)
    assert (other(FRAMES) - src(FRAMES)).abs().max() > 1e-3  # loading really replaced the init


def test_loads_the_official_layout_and_resamples_position_embedding(tmp_path):
    # The official release: 518 px grid (37 x 37 + cls), and a mask_token; safetensors also accepted.
    from safetensors.torch import save_file

    big = make_encoder("dinov2_vits14", resolution=518, weights="random", seed=3)
    state = {k: v.clone() for k, v in big.vit.state_dict().items()}
    state["mask_token"] = torch.zeros(1, 384)
    path = tmp_path / "dinov2_vits14_pretrain.safetensors"
    save_file(state, str(path))
    small = make_encoder("dinov2_vits14", resolution=112, weights=str(path))
    assert small.num_patches == 64
    torch.testing.assert_close(small.vit.blocks[3].attn.qkv.weight, big.vit.blocks[3].attn.qkv.weight)


def test_bad_files_and_values_name_the_problem(tmp_path):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="broken.pt"):
        make_encoder("dinov2_vits14", resolution=56, weights=str(bad))
    with pytest.raises(CheckpointError, match="does not exist"):
        make_encoder("dinov2_vits14", resolution=56, weights=str(tmp_path / "missing.pth"))
    wrong = tmp_path / "wrong.pt"
    torch.save({"foo.weight": torch.zeros(3)}, wrong)
    with pytest.raises(CheckpointError, match="do not fit"):
        make_encoder("dinov2_vits14", resolution=56, weights=str(wrong))
    with pytest.raises(ConfigError, match="encoder.resolution"):
        make_encoder("dinov2_vits14", resolution=50, weights="random")
    with pytest.raises(KeyError, match="dinov2_vits14"):
        make_encoder("no_such_encoder")


def test_offline_hub_error_names_both_ways_out(monkeypatch):
    def offline(*args, **kwargs):
        raise OSError("network unreachable")

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", offline)
    with pytest.raises(WeightsUnavailableError) as err:
        make_encoder("dinov2_vits14", resolution=56, weights="hub")
    msg = str(err.value)
    assert "encoder.weights=/path/to/dinov2_vits14_pretrain.pth" in msg and "encoder.weights=random" in msg


def test_preprocess_scales_to_minus_one_one():
    enc = make_encoder("dinov2_vits14", resolution=56, weights="random")
    x = enc.preprocess(torch.full((1, 56, 56, 3), 255, dtype=torch.uint8))
    torch.testing.assert_close(x, torch.ones_like(x))
