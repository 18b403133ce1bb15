"""model=dreamerv3, the DreamerV3-style baseline from TorchRL's RSSM pieces: its loss trains, its
model env is a valid TorchRL env, CEM lowers its goal distance, its checkpoint rebuilds it."""
import logging

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs
from torchrl.modules import CEMPlanner

from dinowm_rl.errors import CheckpointError, ConfigError
from dinowm_rl.models.dreamerv3 import DreamerV3Env, DreamerV3WorldModel
from helpers import DINOWM_ONLY, adam_steps, load_recipe, tiny_config


def tiny_model(seed=0):
    torch.manual_seed(seed)
    return DreamerV3WorldModel(frame_size=16, proprio_dim=2, action_dim=3, depth=4, stages=2, rnn_hidden_dim=16,
                               hidden_dim=16, categoricals=4, classes=4)


def test_training_steps_reduce_the_loss():
    model = tiny_model()
    g = torch.Generator().manual_seed(1)
    pixels = torch.randint(0, 256, (6, 3, 16, 16, 3), dtype=torch.uint8, generator=g)
    proprio, action = torch.randn(6, 3, 2, generator=g), torch.randn(6, 2, 3, generator=g)
    first = model.loss(pixels, proprio, action)
    adam_steps(model, lambda: model.loss(pixels, proprio, action), 40, lr=3e-3)
    last = model.loss(pixels, proprio, action)
    assert last["reconstruction_loss"] < 0.7 * first["reconstruction_loss"] and last["loss"] < first["loss"]


def test_the_loss_is_dreamerv3s_summed_reconstruction_and_kl_terms():
    """The reconstruction error is summed over a frame's pixels and the KL over the categoricals
    before the free-nats floor: a per-pixel mean or a per-categorical floor (what left the quick
    model's latent empty) would fail here."""
    model = DreamerV3WorldModel(frame_size=16, proprio_dim=2, action_dim=3, depth=4, stages=2, rnn_hidden_dim=16,
                                hidden_dim=16, categoricals=4, classes=4, free_nats=0.05, unimix=0.0)
    g = torch.Generator().manual_seed(2)
    pixels = torch.randint(0, 256, (2, 3, 16, 16, 3), dtype=torch.uint8, generator=g)
    proprio, action = torch.randn(2, 3, 2, generator=g), torch.randn(2, 2, 3, generator=g)
    torch.manual_seed(0)  # the posterior samples its state: replay the same draws by hand
    out = model.loss(pixels, proprio, action)
    torch.manual_seed(0)
    with torch.no_grad():
        embeddings = model.embed(pixels, proprio)
        state, belief = model.initial((2,), "cpu")
        actions = torch.cat([torch.zeros_like(action[:, :1]), action], 1)
        kls, features = [], []
        for i in range(3):
            prior_logits, _, belief = model.prior(state, belief, actions[:, i])
            posterior_logits, state = model.posterior(belief, embeddings[:, i])
            q, p = posterior_logits.softmax(-1), prior_logits.softmax(-1)
            kls.append((q * (q.log() - p.log())).sum((-1, -2)))  # (B,): summed over the categoricals
            features.append(torch.cat([state, belief], -1))
        kl = torch.stack(kls).clamp_min(0.05).mean()
        decoded = model.decoder(torch.stack(features, 1))
        squared = (decoded - pixels.movedim(-1, -3).float() / 255).pow(2)
    per_categorical = torch.stack(kls).mean() / 4
    assert per_categorical < 0.05 < kl  # a per-categorical floor would have clamped every term
    assert torch.allclose(out["kl_dynamics"], kl, rtol=1e-4) and torch.allclose(out["kl_representation"], kl, rtol=1e-4)
    assert torch.allclose(out["kl_loss"], 0.6 * kl, rtol=1e-4)
    assert torch.allclose(out["reconstruction_loss"], squared.sum((-3, -2, -1)).mean(), rtol=1e-4)
    assert out["reconstruction_loss"] > 100 * squared.mean()


def test_a_checkpoint_of_the_old_loss_is_refused_with_the_reason():
    from dinowm_rl.models.registry import MODELS

    config = dict(tiny_model().dims)
    config.pop("kl_dynamics")
    config.update(kl_alpha=0.8, free_bits=1.0)
    with pytest.raises(ConfigError, match="Retrain"):
        MODELS.get("dreamerv3").from_config(config)


def test_model_env_passes_check_env_specs():
    check_env_specs(DreamerV3Env(tiny_model(), observer=None, low=-torch.ones(3), high=torch.ones(3)))


def test_cem_lowers_the_goal_distance_to_a_reachable_goal():
    model = tiny_model().eval()
    env = DreamerV3Env(model, observer=None, low=-torch.ones(3), high=torch.ones(3))
    stoch, belief = model.initial((1,), "cpu")
    with torch.no_grad():
        goal_stoch, goal_belief = stoch, belief
        for a in (0.9, -0.8, 0.7):  # the goal: the prior's mode three known tokens away
            logits, _, goal_belief = model.prior(goal_stoch, goal_belief, torch.full((1, 3), a))
            goal_stoch = model.one_hot_mode(logits)
        goal = model.probabilities(logits)
        start_logits, _, start_belief = model.prior(stoch, belief, torch.zeros(1, 3))
    state = TensorDict({"stoch": model.one_hot_mode(start_logits), "belief": start_belief, "goal_probs": goal,
                        "goal_distance": (model.probabilities(start_logits) - goal).pow(2).mean(-1, keepdim=True)},
                       batch_size=[1])
    assert state["goal_distance"].item() > 0
    planner = CEMPlanner(env, planning_horizon=3, optim_steps=5, num_candidates=64, top_k=8)
    torch.manual_seed(0)
    best = state["goal_distance"].item()
    with torch.no_grad():
        after = state.clone()
        for _ in range(3):
            action = planner(after.clone())["action"]
            after = env.step(after.clone().set("action", action))["next"].select(*state.keys())
            best = min(best, after["goal_distance"].item())
    assert best < 0.7 * state["goal_distance"].item()


def test_frames_that_the_stages_cannot_halve_are_refused():
    with pytest.raises(ConfigError, match="model.stages"):
        DreamerV3WorldModel(frame_size=28, proprio_dim=2, action_dim=3, stages=3)


def test_a_frame_size_the_stages_cannot_halve_is_refused_before_any_data(tmp_path):
    with pytest.raises(ConfigError, match="env.render_size=28"):
        load_recipe("dinowm").run(tiny_config(tmp_path, "env=point", "model=dreamerv3", "model.stages=3",
                                              drop=DINOWM_ONLY))
    assert not (tmp_path / "data").exists()


def test_trains_and_plans_through_the_recipe_and_rebuilds_from_its_checkpoint(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="dinowm")
    recipe = load_recipe("dinowm")
    overrides = ["env=point", "model=dreamerv3", "model.depth=4", "model.stages=2", "model.rnn_hidden_dim=16",
                 "model.hidden_dim=16", "model.categoricals=4", "model.classes=4", "eval.video_episodes=0"]
    # the frozen encoder's weights are a file this machine lacks: a model that learns its own
    # encoder never builds the frozen one, so it never reads them (as at preset=paper offline)
    missing = f"encoder.weights={tmp_path / 'no_such_dinov2.pth'}"
    results = recipe.run(tiny_config(tmp_path, *overrides, missing, drop=DINOWM_ONLY))
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert payload["model_name"] == "dreamerv3" and payload["world_model_config"]["categoricals"] == 4
    assert "val_kl_loss" in payload["epoch_log"][-1]
    assert results["n_episodes"] == 2 and 0 <= results["success_rate"] <= 1
    # it learns its own encoder: results.json does not claim the preset's frozen encoder
    assert results["encoder"] is None and results["encoder_pretrained"] is False
    assert "model=dreamerv3 learns its own encoder" in results["model_note"]
    # ... nor the sizes the preset note gives DINO-WM's predictor: it points at this model's own
    assert "predictor sizes and epochs do not apply" in results["model_note"]
    assert "sizes.predictor" in results["model_note"] and results["sizes"]["predictor"]["categoricals"] == 4
    # ... nor the frozen encoder's sizes: the frames it reads, without patches
    assert results["sizes"]["resolution"] == 28 and results["sizes"]["patches"] is None
    # and so does the log: the frozen encoder is named as unused and not built, not as the model's
    assert "model=dreamerv3 learns its own encoder from pixels: the frozen encoder (encoder=dinov2_vits14) is " \
           "not used, so it is not built" in caplog.text
    assert not [m for m in caplog.messages if m.startswith("encoder ")]
    # planning with the checkpoint does not depend on encoder.*: another encoder plans the same episodes
    again = recipe.run(tiny_config(tmp_path, *overrides, "stages=[evaluate]", "encoder=resnet18", drop=DINOWM_ONLY))
    assert again["episodes"] == results["episodes"]
    # ... but on the frames' size, which the checkpoint is refused for, by name
    with pytest.raises(CheckpointError, match="env.render_size: checkpoint 28, config 32"):
        recipe.run(tiny_config(tmp_path, *overrides, "stages=[evaluate]", "env.render_size=32", drop=DINOWM_ONLY))
