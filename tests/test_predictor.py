import pytest
import torch
import torch.nn.functional as F

from dinowm_rl.models import CausalFramePredictor, DinoWorldModel, frame_causal_mask
from dinowm_rl.models import predictor as predictor_module
from dinowm_rl.models.predictor import FRAMEWISE_MIN_PATCHES, frame_causal_attention
from helpers import adam_steps


def test_mask_is_block_lower_triangular():
    m = frame_causal_mask(3, 2)
    frame = torch.arange(6) // 2
    for i in range(6):
        for j in range(6):
            assert bool(m[i, j]) == (frame[j] <= frame[i])


def _net(patches: int = 4, dropout: float = 0.1):
    torch.manual_seed(0)
    return CausalFramePredictor(dim=16, num_patches=patches, num_frames=3, depth=2, heads=2, dim_head=8, mlp_dim=32,
                                dropout=dropout).eval()


@pytest.mark.parametrize("patches", [4, FRAMEWISE_MIN_PATCHES])  # one masked call; frame by frame
def test_later_frames_never_change_earlier_predictions(patches):
    net = _net(patches)
    x = torch.randn(2, 3, patches, 16)
    base = net(x)
    for later in (1, 2):
        y = x.clone()
        y[:, later] = torch.randn_like(y[:, later])
        out = net(y)
        torch.testing.assert_close(out[:, :later], base[:, :later])
        assert (out[:, later] - base[:, later]).abs().max() > 1e-3  # the changed frame itself does change


def test_without_mask_information_would_leak():
    # Guard for the test above: removing the mask makes earlier predictions depend on later frames.
    net = _net()
    net.mask.fill_(True)
    x = torch.randn(1, 3, 4, 16)
    y = x.clone()
    y[:, 2] = torch.randn_like(y[:, 2])
    assert (net(x)[:, 0] - net(y)[:, 0]).abs().max() > 1e-3


def test_last_frame_only_and_short_windows_match_full_computation():
    net = _net()
    x = torch.randn(3, 3, 4, 16)
    full = net(x)
    torch.testing.assert_close(net(x, last_frame_only=True)[:, 0], full[:, -1])
    torch.testing.assert_close(net(x[:, :2]), full[:, :2])


def test_world_model_loss_excludes_action_dims_and_trains(tiny_wm_config):
    torch.manual_seed(0)
    wm = DinoWorldModel(tiny_wm_config)
    z = torch.randn(8, 4, 4, 8)
    p = torch.randn(8, 4, 2)
    a = torch.randn(8, 3, 4)
    first = wm.loss(z, p, a)["loss"].item()
    loss = adam_steps(wm, lambda: wm.loss(z, p, a), 30, lr=1e-2)
    assert loss.item() < 0.5 * first
    # predict_next returns (visual, proprio embedding) of the next frame
    v, pe = wm.predict_next(z[:, :3], wm.embed_proprio(p[:, :3]), a)
    assert v.shape == (8, 4, 8) and pe.shape == (8, tiny_wm_config.proprio_emb_dim)


@pytest.mark.parametrize("patches", [4, FRAMEWISE_MIN_PATCHES])  # one masked call; frame by frame
def test_shared_prefix_forward_equals_independent_forwards(patches):
    net = _net(patches)
    for s, u in [(2, 1), (1, 2), (1, 1)]:
        prefix, suffix = torch.randn(2, s, patches, 16), torch.randn(2, 5, u, patches, 16)
        full = torch.cat([prefix[:, None].expand(-1, 5, -1, -1, -1), suffix], 2).reshape(10, s + u, patches, 16)
        expected = net(full, last_frame_only=True)[:, 0].view(2, 5, patches, 16)
        torch.testing.assert_close(net.forward_shared_prefix(prefix, suffix), expected, atol=1e-5, rtol=1e-5)


def test_causal_mask_off_lets_every_frame_see_the_whole_window_and_refuses_prefix_sharing():
    import pytest

    torch.manual_seed(0)
    net = CausalFramePredictor(dim=16, num_patches=4, num_frames=3, depth=2, heads=2, dim_head=8, mlp_dim=32,
                               causal=False).eval()
    assert bool(net.mask.all())
    x = torch.randn(2, 3, 4, 16)
    y = x.clone()
    y[:, 2] = torch.randn_like(y[:, 2])
    assert (net(x)[:, 0] - net(y)[:, 0]).abs().max() > 1e-3  # frame 0 now sees frame 2
    torch.testing.assert_close(net(x, last_frame_only=True)[:, 0], net(x)[:, -1])  # still exact
    with pytest.raises(ValueError, match="causal mask"):
        net.forward_shared_prefix(x[:, :1], x[:, None, 1:])


def test_with_one_frame_the_causal_mask_changes_nothing():
    """The mask ablation's H = 1 rows train the same model (its table says so)."""
    def net(causal):
        torch.manual_seed(0)
        return CausalFramePredictor(dim=16, num_patches=4, num_frames=1, depth=2, heads=2, dim_head=8, mlp_dim=32,
                                    causal=causal).eval()
    masked, unmasked = net(True), net(False)
    assert bool(masked.mask.all())  # one frame: every patch already sees every patch of it
    x = torch.randn(2, 1, 4, 16)
    torch.testing.assert_close(masked(x), unmasked(x), rtol=0, atol=0)


def test_a_model_env_without_the_causal_mask_plans_without_prefix_sharing():
    from dinowm_rl import DinoWMEnv, WorldModelConfig
    from torchrl.modules import CEMPlanner

    cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16,
                           causal_mask=False)
    env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
    action = CEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=8, top_k=2)(env.reset().expand(2))
    assert torch.isfinite(action["action"]).all()


def test_residual_prediction_adds_the_current_frame_in_every_path(tiny_wm_config):
    import dataclasses

    wm = DinoWorldModel(dataclasses.replace(tiny_wm_config, predict_residual=True)).eval()
    z, p, a = torch.randn(2, 4, 4, 8), torch.randn(2, 4, 2), torch.randn(2, 4, 4)
    pe = wm.embed_proprio(p)
    # a predictor that outputs zeros predicts "nothing moves": the current frame
    wm.predictor.forward = lambda tokens, last_frame_only=False: torch.zeros(
        *tokens.shape[:1], 1 if last_frame_only else tokens.shape[1], *tokens.shape[2:])
    v, q = wm.predict_next(z[:, :3], pe[:, :3], a[:, :3])
    torch.testing.assert_close(v, z[:, 2])
    torch.testing.assert_close(q, pe[:, 2])
    loss = wm.loss(z, p, a)["visual_loss"]
    torch.testing.assert_close(loss, ((z[:, :3] - z[:, 1:]) ** 2).mean())
    # the real predictor: the shared-prefix path adds the same current frame as the plain one
    del wm.predictor.forward
    visual = z[:, None, :3].expand(-1, 3, -1, -1, -1).clone()
    visual[:, :, 2] += torch.randn(2, 3, 4, 8)
    prop, act = pe[:, None, :3].expand(-1, 3, -1, -1), a[:, None, :3].expand(-1, 3, -1, -1)
    shared_v, _ = wm.predict_next_shared(visual, prop, act, shared=2)
    plain_v, _ = wm.predict_next(visual.flatten(0, 1), prop.flatten(0, 1), act.flatten(0, 1))
    torch.testing.assert_close(shared_v, plain_v.view(2, 3, 4, 8), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("frames", [1, 2, 3])
def test_frame_causal_attention_equals_one_masked_call(frames):
    q, k, v = (torch.randn(2, 3, frames * 5, 4, requires_grad=True) for _ in range(3))
    masked = F.scaled_dot_product_attention(q, k, v, attn_mask=frame_causal_mask(frames, 5))
    framewise = frame_causal_attention(q, k, v, patches=5)
    torch.testing.assert_close(framewise, masked, atol=1e-6, rtol=1e-5)
    weights = torch.randn_like(masked)
    grads = [torch.autograd.grad((out * weights).sum(), (q, k, v)) for out in (masked, framewise)]
    for ours, reference in zip(grads[1], grads[0]):
        torch.testing.assert_close(ours, reference, atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="whole frames of 5 patches"):
        frame_causal_attention(q[..., :-1, :], k[..., :-1, :], v[..., :-1, :], patches=5)
    with pytest.raises(ValueError, match="the last of the keys'"):
        frame_causal_attention(q, k[..., :0, :], v[..., :0, :], patches=5)  # fewer keys than queries


def test_predictor_frame_by_frame_equals_one_masked_call(monkeypatch):
    """At FRAMEWISE_MIN_PATCHES patches the predictor goes frame by frame; forcing the masked call
    (a threshold above it) gives the same outputs and, in training without dropout, the same gradients."""
    net = _net(FRAMEWISE_MIN_PATCHES, dropout=0.0)
    x = torch.randn(2, 3, FRAMEWISE_MIN_PATCHES, 16)
    framewise = net(x)
    net.train()
    (net(x) ** 2).mean().backward()
    framewise_grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    monkeypatch.setattr(predictor_module, "FRAMEWISE_MIN_PATCHES", 10**9)
    (net(x) ** 2).mean().backward()
    torch.testing.assert_close(net.eval()(x), framewise, atol=1e-5, rtol=1e-5)
    for ours, masked in zip(framewise_grads, (p.grad for p in net.parameters())):
        torch.testing.assert_close(ours, masked, atol=1e-5, rtol=1e-4)


def test_only_frames_of_enough_patches_go_frame_by_frame(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("frame by frame")

    monkeypatch.setattr(predictor_module, "frame_causal_attention", refuse)
    _net(FRAMEWISE_MIN_PATCHES - 1)(torch.randn(1, 3, FRAMEWISE_MIN_PATCHES - 1, 16))  # one masked call
    with pytest.raises(AssertionError, match="frame by frame"):
        _net(FRAMEWISE_MIN_PATCHES)(torch.randn(1, 3, FRAMEWISE_MIN_PATCHES, 16))
    uncausal = CausalFramePredictor(dim=16, num_patches=FRAMEWISE_MIN_PATCHES, num_frames=3, depth=1, heads=2,
                                    dim_head=8, mlp_dim=32, causal=False)
    uncausal(torch.randn(1, 3, FRAMEWISE_MIN_PATCHES, 16))  # the mask ablation: no frame structure to use
