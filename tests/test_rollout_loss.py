"""model.rollout_steps (training frames predicted open loop from the model's own predictions) and
model.proprio_loss_weight."""
import dataclasses

import pytest
import torch

from dinowm_rl.models import DinoWorldModel
from helpers import tiny_settings, train_tiny


def model_with(config, **changes) -> DinoWorldModel:
    torch.manual_seed(0)
    return DinoWorldModel(dataclasses.replace(config, **changes)).eval()


def window(frames: int):
    g = torch.Generator().manual_seed(1)
    return (torch.randn(2, frames, 4, 8, generator=g), torch.randn(2, frames, 2, generator=g),
            torch.randn(2, frames - 1, 4, generator=g))


@pytest.mark.parametrize("history", [1, 3])
def test_rollout_terms_are_the_open_loop_predictions_errors(tiny_wm_config, history):
    r = 2
    wm = model_with(tiny_wm_config, history=history, rollout_steps=r)
    z, p, a = window(history + 1 + r)
    out = wm.loss(z, p, a)
    # the same open loop by hand, through the planning path (predict_next on a sliding history)
    pe = wm.embed_proprio(p)
    hist_v, hist_p = z[:, :history], pe[:, :history]
    teacher = model_with(tiny_wm_config, history=history)  # the same weights (same seed), no rollout
    assert all(torch.equal(x, y) for x, y in zip(teacher.parameters(), wm.parameters()))
    tf = teacher.loss(z[:, : history + 1], p[:, : history + 1], a[:, :history])  # the teacher-forced term
    terms = []
    e, k = 8, 10
    with torch.no_grad():
        v, q = wm.predict_next(hist_v, hist_p, a[:, :history])
        for j in range(1, r + 1):
            hist_v = torch.cat([hist_v, v[:, None]], 1)[:, -history:]
            hist_p = torch.cat([hist_p, q[:, None]], 1)[:, -history:]
            acts = a[:, j : j + history]
            step = wm.predictor(wm.tokens(hist_v, hist_p, acts), last_frame_only=True)[:, 0]  # (B, P, D)
            v, q = wm.predict_next(hist_v, hist_p, acts)  # what planning feeds back: the same numbers
            torch.testing.assert_close(v, step[..., :e])
            torch.testing.assert_close(q, step[:, 0, e : e + k])
            visual = ((v - z[:, history + j]) ** 2).mean()
            proprio = ((step[..., e : e + k] - pe[:, history + j, None]) ** 2).mean()  # every patch's slot
            terms.append((visual * e + proprio * k) / (e + k))
    torch.testing.assert_close(out["rollout_loss"], torch.stack(terms).mean(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out["loss"], (tf["loss"] + r * torch.stack(terms).mean()) / (1 + r), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out["visual_loss"], tf["visual_loss"])


def test_gradients_flow_through_the_fed_back_predictions(tiny_wm_config):
    wm, teacher = model_with(tiny_wm_config, history=1, rollout_steps=1), model_with(tiny_wm_config, history=1)
    z, p, a = window(3)
    z.requires_grad_(True)
    wm.loss(z, p, a)["loss"].backward()
    rolled = z.grad.clone()
    z.grad = None
    teacher.loss(z[:, :2], p[:, :2], a[:, :1])["loss"].backward()
    # frames 2 and 3 are only targets (frame 2's input slot is its prediction) ...
    assert rolled[:, 1:].abs().sum() == 0
    # ... and frame 1 reaches the rollout term through the prediction of frame 2 fed back as input
    assert not torch.allclose(rolled[:, 0], z.grad[:, 0] * 0.5)  # (teacher term) / (1 + r) alone


def test_zero_rollout_steps_is_the_papers_loss_and_windows_are_checked(tiny_wm_config):
    plain, rolled = model_with(tiny_wm_config), model_with(tiny_wm_config, rollout_steps=2)
    z, p, a = window(4)
    assert "rollout_loss" not in plain.loss(z, p, a) and plain.window_frames == 4 and rolled.window_frames == 6
    with pytest.raises(ValueError, match="history \\+ 1 \\+ rollout_steps = 6"):
        rolled.loss(z, p, a)


def test_training_reads_longer_windows_and_the_checkpoint_keeps_the_setting(tmp_path):
    settings = tiny_settings(tmp_path, "env=point", "model.rollout_steps=1")
    trainer = train_tiny(settings)
    batch = trainer.train_batches(trainer.train_batches.windows.starts[:3])
    history = settings.model.history
    assert batch["frames"].shape[1] == history + 2 and batch["action"].shape[1] == history + 1
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=False)
    assert payload["world_model_config"]["rollout_steps"] == 1


def test_proprio_loss_weight_weighs_the_two_parts_whatever_their_widths(tiny_wm_config):
    z, p, a = window(4)
    paper = model_with(tiny_wm_config).loss(z, p, a)
    weighted = model_with(tiny_wm_config, proprio_loss_weight=3.0).loss(z, p, a)
    e, k = 8, 10  # visual and proprio feature widths of the tiny config
    torch.testing.assert_close(paper["loss"], (paper["visual_loss"] * e + paper["proprio_loss"] * k) / (e + k))
    torch.testing.assert_close(weighted["loss"], (weighted["visual_loss"] + 3.0 * weighted["proprio_loss"]) / 4.0)
    torch.testing.assert_close(weighted["visual_loss"], paper["visual_loss"])  # same weights, same predictions
