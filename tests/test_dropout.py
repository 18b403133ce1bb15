"""The cheap CPU dropout: right drop rate, unbiased, seeded, correct gradient, exact attention."""
import pytest
import torch
import torch.nn.functional as F

import dinowm_rl.models.dropout as dropout_module
from dinowm_rl.models.dropout import Dropout, attention, drop_threshold, dropout, keep_mask
from dinowm_rl.models.predictor import CausalFramePredictor


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_drop_rate_and_expectation(p):
    torch.manual_seed(0)
    x = torch.ones(2_000_000)
    y = dropout(x, p)
    dropped = (y == 0).float().mean().item()
    assert abs(dropped - p) < 0.002  # binomial std <= 0.00036
    assert abs(y.mean().item() - 1.0) < 0.01  # kept elements carry 1 / (1 - p)
    assert torch.unique(y).tolist() == [0.0, pytest.approx(65536 / (65536 - drop_threshold(p)))]


def test_masks_follow_the_torch_seed():
    torch.manual_seed(3)
    a = keep_mask((64, 33), 0.3)
    torch.manual_seed(3)
    b = keep_mask((64, 33), 0.3)
    torch.manual_seed(4)
    c = keep_mask((64, 33), 0.3)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.shape == (64, 33) and a.dtype == torch.bool


def test_gradient_is_the_mask_times_the_scale():
    torch.manual_seed(0)
    x = torch.randn(50, 40, requires_grad=True)
    y = dropout(x, 0.25)
    y.sum().backward()
    kept = y != 0
    scale = 65536 / (65536 - drop_threshold(0.25))
    assert torch.allclose(x.grad, kept.float() * scale)
    assert torch.allclose(y[kept], x[kept] * scale)


def test_eval_mode_and_p_zero_are_the_identity():
    x = torch.randn(7, 5)
    assert dropout(x, 0.0) is x and dropout(x, 0.7, training=False) is x
    layer = Dropout(0.4)
    assert isinstance(layer, torch.nn.Dropout) and layer.state_dict() == {}
    assert torch.equal(layer.eval()(x), x)
    assert not torch.equal(layer.train()(x), x)


def test_explicit_attention_path_equals_fused_attention():
    """A drop probability that rounds to no drop takes the explicit path and keeps every weight."""
    torch.manual_seed(0)
    q, k, v = torch.randn(3, 2, 6, 4), torch.randn(3, 2, 6, 4), torch.randn(3, 2, 6, 4)
    mask = torch.ones(6, 6, dtype=torch.bool).tril()
    fused = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    assert drop_threshold(1e-9) == 0
    assert torch.allclose(attention(q, k, v, mask, p=1e-9, training=True), fused, atol=1e-5)
    assert torch.allclose(attention(q, k, v, mask, p=0.5, training=False), fused, atol=1e-6)


def test_bf16_attention_with_gradients_takes_the_explicit_form_and_matches_fp32(monkeypatch):
    """bf16 inputs that need gradients (GD planning) skip torch's fused CPU kernel, whose backward
    is slow; values and gradients stay within bf16 rounding of fp32's, the mask included. fp32,
    and bf16 without gradients, keep the fused call."""
    torch.manual_seed(0)
    q32, k32, v32 = (torch.randn(2, 2, 6, 8, requires_grad=True) for _ in range(3))
    mask = torch.ones(6, 6, dtype=torch.bool).tril()
    reference = F.scaled_dot_product_attention(q32, k32, v32, attn_mask=mask)
    grads32 = torch.autograd.grad(reference.square().sum(), (q32, k32, v32))
    calls = []
    fused = dropout_module.F.scaled_dot_product_attention
    monkeypatch.setattr(dropout_module.F, "scaled_dot_product_attention", lambda *a, **kw: calls.append(1) or fused(*a, **kw))
    qb, kb, vb = (t.detach().bfloat16().requires_grad_() for t in (q32, k32, v32))
    out = attention(qb, kb, vb, mask)
    assert calls == [] and out.dtype == torch.bfloat16
    assert torch.allclose(out.float(), reference, atol=0.03)
    grads = torch.autograd.grad(out.float().square().sum(), (qb, kb, vb))
    for g, g32 in zip(grads, grads32):
        assert torch.allclose(g.float(), g32, atol=0.05 * g32.abs().max().item())
    with torch.no_grad():
        attention(qb, kb, vb, mask)
    attention(q32, k32, v32, mask)
    assert len(calls) == 2  # no gradients, or fp32: the fused call


def test_attention_dropout_respects_the_mask():
    """Dropped or not, a query never reads a masked-out key (frame 0 cannot see frame 1)."""
    torch.manual_seed(0)
    q = torch.randn(1, 1, 2, 4)
    k = torch.randn(1, 1, 2, 4)
    v = torch.tensor([[[[1.0, 0, 0, 0], [0, 1.0, 0, 0]]]])  # value j marks key j
    mask = torch.tensor([[True, False], [True, True]])
    for _ in range(20):
        out = attention(q, k, v, mask, p=0.5, training=True)
        assert out[0, 0, 0, 1] == 0


def test_predictor_with_dropout_trains_deterministically_per_seed():
    def one_step(seed):
        torch.manual_seed(seed)
        net = CausalFramePredictor(dim=8, num_patches=2, num_frames=2, depth=1, heads=2, dim_head=4, mlp_dim=16,
                                   dropout=0.3)
        x = torch.randn(4, 2, 2, 8)
        return net(x)
    assert torch.equal(one_step(0), one_step(0))
    net = CausalFramePredictor(dim=8, num_patches=2, num_frames=2, depth=1, heads=2, dim_head=4, mlp_dim=16, dropout=0.3)
    x = torch.randn(4, 2, 2, 8)
    assert torch.equal(net.eval()(x), net.eval()(x))
    assert not torch.equal(net.train()(x), net.train()(x))
