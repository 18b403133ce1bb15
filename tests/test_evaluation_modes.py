"""Evaluation modes and limits: open loop executes exactly the plan, chunked planning equals
unchunked, the oracle row, and the `auto` precision."""
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
from dinowm_rl.envs import make_env
from dinowm_rl.evaluation.closed_loop import MPCController, RandomActionPolicy
from dinowm_rl.runtime import native_bf16, resolve_precision

FRAMESKIP = 2


class StubModelEnv:
    """Only what the closed loop calls; tokens are raw point-env displacements."""

    def initial_state(self, observations, goal):
        return TensorDict({"goal_distance": torch.zeros(observations.shape[0], 1)}, batch_size=observations.shape)

    def observe(self, state, action, observations):
        return state

    def to_env_actions(self, tokens):
        return tokens.view(tokens.shape[0], FRAMESKIP, 2)


def _run(mode, actions_per_plan, budget_tokens=5, episodes=3):
    envs = SerialEnv(episodes, lambda: make_env("point", render_size=8))
    box = 0.05 * torch.ones(2 * FRAMESKIP)
    policy = RandomActionPolicy(-box, box, torch.Generator().manual_seed(0))
    goal = TensorDict({"pixels": torch.zeros(episodes, 8, 8, 3, dtype=torch.uint8), "proprio": torch.zeros(episodes, 2)},
                      batch_size=[episodes])
    record = MPCController(StubModelEnv(), mode=mode).run(envs, torch.zeros(episodes, 2), goal, budget_tokens, policy,
                                                           record=True, actions_per_plan=actions_per_plan)
    envs.close()
    return record


def test_open_loop_executes_exactly_the_plan_and_stops():
    record = _run("open_loop", actions_per_plan=3)
    plan = RandomActionPolicy(-0.05 * torch.ones(4), 0.05 * torch.ones(4), torch.Generator().manual_seed(0))
    expected = plan.plan_actions(TensorDict({}, batch_size=[3]), 3)  # the one plan: (E, 3 tokens, f * 2)
    final = np.stack(record.final_states)
    np.testing.assert_allclose(final, expected.view(3, -1, 2).sum(1).double().numpy(), atol=1e-6)
    assert len(record.frames[0]) == 1 + 3 * FRAMESKIP  # the episode ends with the plan


def test_mpc_mode_uses_the_whole_budget():
    record = _run("mpc", actions_per_plan=1)
    assert len(record.frames[0]) == 1 + 5 * FRAMESKIP


def _tiny_env(max_batch):
    torch.manual_seed(0)
    cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=3, action_dim=4, proprio_dim=2, depth=2, heads=2,
                           dim_head=4, mlp_dim=16, dropout=0.0)
    return DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(4), torch.ones(4), max_batch=max_batch)


def test_chunked_planning_equals_unchunked():
    g = torch.Generator().manual_seed(1)
    b, c, p, e = 3, 7, 4, 8
    base = _tiny_env(0)
    state = base.make_state(torch.randn(b, 2, p, e, generator=g), torch.randn(b, 2, 2, generator=g),
                            torch.randn(b, 1, 4, generator=g), torch.randn(b, p, e, generator=g), torch.randn(b, 2, generator=g))
    cands = state.unsqueeze(-1).expand(b, c).clone()  # shared history: the shared-prefix path
    actions = torch.randn(b, c, 4, 4, generator=g)
    outs = {}
    for max_batch in (0, 5, 1):  # no cap; 5 rows per call (groups of 7 candidates: one group per call); 1
        env = _tiny_env(max_batch)
        calls = []
        original = env.transition.world_model.predict_next_shared
        env.transition.world_model.predict_next_shared = lambda *a, **k: calls.append(a[0].shape[0]) or original(*a, **k)
        td, dists = cands.clone(), []
        with torch.no_grad():
            for t in range(4):
                td = env.step(td.set("action", actions[..., t, :]))["next"]
                dists.append(td["goal_distance"])
        outs[max_batch] = torch.stack(dists)
        if max_batch:
            assert max(calls) <= max(1, max_batch // c)  # groups per call
    torch.testing.assert_close(outs[5], outs[0], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(outs[1], outs[0], atol=1e-6, rtol=1e-6)
    flat = cands.reshape(-1).clone()  # one batch dim: the unshared path, chunked by rows
    for max_batch in (0, 4):
        env = _tiny_env(max_batch)
        td = flat.clone()
        with torch.no_grad():
            for t in range(4):
                td = env.step(td.set("action", actions.reshape(b * c, 4, 4)[:, t]))["next"]
        outs[("flat", max_batch)] = td["goal_distance"]
    torch.testing.assert_close(outs[("flat", 4)], outs[("flat", 0)], atol=1e-6, rtol=1e-6)


def test_auto_precision():
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    assert resolve_precision("auto", "cpu") == ("bf16" if native_bf16("cpu") else "fp32")


def test_bf16_planning_picks_the_same_elites_as_fp32_on_a_trained_model(tmp_path):
    """The `auto` precision (bf16 where native) on a trained tiny PushT model: the candidates' final
    costs agree within 2 % and the top-10 elites of 64 candidates overlap by >= 80 %."""
    from dinowm_rl import pipeline
    from helpers import tiny_settings, train_tiny

    settings = tiny_settings(tmp_path, "train.max_steps_per_epoch=20", "train.epochs=2")
    train_tiny(settings)
    encoder = pipeline.build_encoder(settings)
    model, payload = pipeline.load_world_model(pipeline.checkpoint_path(settings), encoder=encoder)
    probe = pipeline.make_eval_env(settings)
    env = pipeline.make_model_env(payload, model, encoder, probe, settings, "cpu")
    obs = probe.reset()
    goal = probe.rollout(5, auto_reset=False, tensordict=obs)[-1]["next"]
    state = env.initial_state(obs.unsqueeze(0), goal.unsqueeze(0))
    g = torch.Generator().manual_seed(0)
    actions = env.action_spec.project(torch.randn(1, 64, 2, env.action_spec.shape[-1], generator=g))
    costs = {}
    for precision in ("fp32", "bf16"):
        env.transition.precision = precision
        td = state.unsqueeze(-1).expand(1, 64).clone()
        with torch.no_grad():
            for t in range(2):
                td = env.step(td.set("action", actions[:, :, t]))["next"]
        costs[precision] = td["goal_distance"].squeeze(-1)[0]
    rel = ((costs["bf16"] - costs["fp32"]).abs() / costs["fp32"].abs().clamp_min(1e-8)).max()
    assert rel < 0.02, rel
    top = {p: set(c.topk(10, largest=False).indices.tolist()) for p, c in costs.items()}
    assert len(top["fp32"] & top["bf16"]) >= 8
