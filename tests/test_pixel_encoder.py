"""The weight-free ``pixels`` encoder (blurred, pooled frames) and ``model.latent_norm=scale``."""
import pytest
import torch

from dinowm_rl.data import StandardizedLatents, fit_latent_normalizer
from dinowm_rl.encoders import make_encoder
from dinowm_rl.encoders.pixels import gaussian_blur
from dinowm_rl.errors import ConfigError


def dot_frame(x: int, size: int = 64, y: int = 32, radius: int = 3) -> torch.Tensor:
    """A white frame with a black square of side ``2 * radius + 1`` centred at column ``x``."""
    frame = torch.full((size, size, 3), 255, dtype=torch.uint8)
    frame[y - radius : y + radius + 1, x - radius : x + radius + 1] = 0
    return frame


def goal_distances(encoder, offsets) -> list[float]:
    goal = encoder(dot_frame(16)[None])
    return [float((encoder(dot_frame(16 + d)[None]) - goal).pow(2).mean()) for d in offsets]


def test_blur_keeps_the_goal_distance_growing_after_the_objects_stop_overlapping():
    offsets = [0, 4, 8, 16, 24, 32]  # the square is 7 px wide: from 8 px on the frames share no black pixel
    sharp = goal_distances(make_encoder("pixels", resolution=64, grid=64, blur=0.0), offsets)
    blurred = goal_distances(make_encoder("pixels", resolution=64, grid=16, blur=8.0), offsets)
    assert sharp[0] == 0 and blurred[0] == 0
    # without blur every non-overlapping displacement costs the same: the distance carries no direction
    assert sharp[3] == pytest.approx(sharp[2]) and sharp[4] == pytest.approx(sharp[2])
    # with blur it keeps growing with the displacement
    assert all(a < b for a, b in zip(blurred, blurred[1:]))


def test_tokens_are_the_normalised_blurred_frame_pooled_channel_major():
    enc = make_encoder("pixels", resolution=32, grid=4, blur=2.0)
    frames = torch.randint(0, 256, (3, 32, 32, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    x = (frames.permute(0, 3, 1, 2).float() / 255 - 0.5) / 0.5
    expected = torch.nn.functional.adaptive_avg_pool2d(gaussian_blur(x, 2.0), 4).reshape(3, 1, 48)
    assert torch.allclose(enc(frames), expected, atol=1e-6)
    assert enc(frames).shape == (3, 1, 3 * 4 * 4)


def test_gaussian_blur_preserves_a_constant_image_and_spreads_a_point():
    flat = torch.full((1, 3, 9, 9), 0.3)
    assert torch.allclose(gaussian_blur(flat, 1.5), flat, atol=1e-6)
    point = torch.zeros(1, 1, 21, 21)
    point[..., 10, 10] = 1.0
    out = gaussian_blur(point, 2.0)
    assert out[..., 10, 10] < 1 and out[..., 10, 12] > 0 and out.sum() == pytest.approx(1.0, rel=1e-5)
    assert torch.equal(gaussian_blur(point, 0.0), point)


def test_pixels_has_no_weights_and_says_so():
    enc = make_encoder("pixels", resolution=32, grid=8)
    assert enc.info.weights_id == "none" and not enc.info.pretrained
    assert list(enc.parameters()) == []
    # random (what the quick preset asks of every encoder) means the same: there is nothing to draw
    assert torch.equal(make_encoder("pixels", resolution=32, grid=8, weights="random", seed=3)(dot_frame(9, 32)[None]),
                       enc(dot_frame(9, 32)[None]))


@pytest.mark.parametrize("options, key", [
    (dict(weights="hub"), "encoder.weights"),
    (dict(weights="/some/file.pth"), "encoder.weights"),
    (dict(grid=0), "encoder.grid"),
    (dict(grid=33), "encoder.grid"),
    (dict(blur=-1.0), "encoder.blur"),
])
def test_bad_options_name_their_key(options, key):
    with pytest.raises(ConfigError, match=key):
        make_encoder("pixels", resolution=32, **options)


def test_grid_and_blur_enter_the_cache_key():
    keys = {make_encoder("pixels", resolution=32, grid=g, blur=b).info.cache_key() for g, b in
            [(8, 2.0), (8, 4.0), (4, 2.0)]}
    assert len(keys) == 3


def test_shared_scale_keeps_distances_up_to_one_factor():
    g = torch.Generator().manual_seed(0)
    latents = torch.randn(50, 1, 6, generator=g) * torch.tensor([0.1, 1.0, 5.0, 0.01, 2.0, 0.5]) + 3.0
    norm = fit_latent_normalizer(latents, torch.arange(50), shared_scale=True)
    assert torch.all(norm.std == norm.std[0])
    out = StandardizedLatents(latents, norm)[torch.arange(50)]
    # per-feature mean removed, mean per-feature variance 1
    assert out.mean((0, 1)).abs().max() < 1e-4 and out.var((0, 1)).mean() == pytest.approx(1.0, rel=1e-3)
    def distances(z):
        return (z[:, None, 0] - z[None, :, 0]).norm(dim=-1)

    raw = distances(latents)
    assert torch.allclose(distances(out) * norm.std[0], raw, atol=1e-4)  # geometry kept: one factor for every pair
    # per-feature standardisation does not keep it
    per_feature = StandardizedLatents(latents, fit_latent_normalizer(latents, torch.arange(50)))[torch.arange(50)]
    ratio = distances(per_feature)[raw > 0] / raw[raw > 0]
    assert ratio.std() > 0.1


def test_patch_tokens_are_blocks_of_the_single_token_grid():
    frames = torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(2))
    whole = make_encoder("pixels", resolution=32, grid=8, blur=1.0)(frames)[:, 0].view(2, 3, 8, 8)
    patches = make_encoder("pixels", resolution=32, grid=8, blur=1.0, patch=4)(frames)  # (2, 4, 48)
    assert patches.shape == (2, 4, 48)
    # token 1 is the top-right 4 x 4 block of cells, channel-major
    torch.testing.assert_close(patches[:, 1], whole[:, :, :4, 4:].reshape(2, 48))
    with pytest.raises(ConfigError, match="encoder.patch"):
        make_encoder("pixels", resolution=32, grid=8, patch=3)
