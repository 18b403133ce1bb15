"""model=iris, the IRIS-style baseline: its losses train, tokens are predicted one by one, its model
env is a valid TorchRL env, CEM lowers its goal distance, and its checkpoint rebuilds it."""
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs
from torchrl.modules import CEMPlanner

from dinowm_rl.models.iris import IrisEnv, IrisWorldModel
from helpers import DINOWM_ONLY, adam_steps, load_recipe, tiny_config


def tiny_model(seed=0, history=2, depth=1):
    torch.manual_seed(seed)
    return IrisWorldModel(frame_size=16, action_dim=2, history=history, grid=2, codes=16, code_dim=8, channels=8,
                          dim=16, depth=depth, heads=2)


def test_training_steps_reduce_every_loss():
    model = tiny_model()
    g = torch.Generator().manual_seed(1)
    pixels = torch.randint(0, 256, (6, 3, 16, 16, 3), dtype=torch.uint8, generator=g)
    action = torch.randn(6, 2, 2, generator=g)
    first = model.loss(pixels, action)
    adam_steps(model, lambda: model.loss(pixels, action), 40, lr=3e-3)
    last = model.loss(pixels, action)
    assert last["loss"] < 0.7 * first["loss"]
    assert last["reconstruction_loss"] < first["reconstruction_loss"]


def test_next_frame_tokens_are_generated_one_pass_per_token():
    model = tiny_model().eval()
    calls = []
    handle = model.head.register_forward_hook(lambda *args: calls.append(1))
    out = model.generate(torch.zeros(3, 2, 4, dtype=torch.long), torch.zeros(3, 2, 2))
    handle.remove()
    assert out.shape == (3, 4) and len(calls) == 4  # K = grid ** 2 = 4 transformer passes


def test_cached_generation_gives_the_tokens_of_full_recomputation():
    model = tiny_model(seed=3).eval()
    g = torch.Generator().manual_seed(0)
    tokens = torch.randint(0, 16, (5, 2, 4), generator=g)
    actions = torch.randn(5, 2, 2, generator=g)
    assert torch.equal(model.generate(tokens, actions), model.generate(tokens, actions, use_cache=False))


def test_rows_sharing_a_history_share_one_pass_and_get_the_tokens_of_full_recomputation():
    """A planner's candidates from one state differ only in their last action: their history is
    computed once (the head still runs once per token), with the tokens of separate recomputation."""
    model = tiny_model(seed=3).eval()
    g = torch.Generator().manual_seed(0)
    tokens = torch.randint(0, 16, (2, 2, 4), generator=g).repeat_interleave(6, 0)  # 2 states x 6 candidates
    actions = torch.randn(2, 2, 2, generator=g).repeat_interleave(6, 0)
    actions[:, -1] = 3 * torch.randn(12, 2, generator=g)  # each candidate's own first action
    passes = []
    handle = model.blocks[0].register_forward_hook(lambda module, args, out: passes.append(args[0].shape[:2]))
    shared = model.generate(tokens, actions)
    handle.remove()
    # per distinct prefix: [frame 0, action 0], frame 1; then each row's own action
    assert passes[:3] == [(2, 5), (2, 4), (12, 1)]
    assert torch.equal(shared, model.generate(tokens, actions, use_cache=False))
    assert len({tuple(row) for row in shared.tolist()}) > 2  # the candidates' actions do change the frame


def test_rows_sharing_only_their_oldest_frame_get_the_tokens_of_full_recomputation():
    """At later rollout steps the candidates share the oldest (observed) frames only: that part is
    computed once, the rest per row, with a causal mask across the cached and new positions."""
    model = tiny_model(seed=4, depth=2).eval()  # with 2 blocks a wrong mask would change the output
    g = torch.Generator().manual_seed(2)
    tokens = torch.randint(0, 16, (2, 2, 4), generator=g).repeat_interleave(5, 0)
    tokens[:, 1] = torch.randint(0, 16, (10, 4), generator=g)  # each row's own newest (imagined) frame
    actions = torch.randn(2, 2, 2, generator=g).repeat_interleave(5, 0)
    actions[:, -1] = torch.randn(10, 2, generator=g)
    passes = []
    handle = model.blocks[0].register_forward_hook(lambda module, args, out: passes.append(args[0].shape[:2]))
    shared = model.generate(tokens, actions)
    handle.remove()
    assert passes[:2] == [(2, 5), (10, 4)]
    assert torch.equal(shared, model.generate(tokens, actions, use_cache=False))
    with torch.no_grad():  # the last position's features, not only their argmax, are those of one full pass
        sequence = model._sequence(tokens, actions)
        _, last = model._shared_prefix_pass(tokens, actions, sequence)
        assert torch.allclose(last, model._blocks(sequence)[:, -1:], atol=1e-5)


def test_the_token_mask_is_causal():
    """Changing a later sequence element never changes an earlier position's logits."""
    model = tiny_model().eval()
    seq = torch.randn(1, 7, 16)
    changed = seq.clone()
    changed[0, 5] += torch.randn(16, generator=torch.Generator().manual_seed(1))  # not a constant: LayerNorm
    with torch.no_grad():
        a, b = model._logits(seq), model._logits(changed)
    assert torch.allclose(a[0, :5], b[0, :5], atol=1e-6) and not torch.allclose(a[0, 5:], b[0, 5:])


def test_model_env_passes_check_env_specs():
    check_env_specs(IrisEnv(tiny_model(), observer=None, low=-torch.ones(2), high=torch.ones(2)))


def test_cem_lowers_the_goal_distance_to_a_reachable_goal():
    model = tiny_model(history=1).eval()
    with torch.no_grad():
        model.action_embedding.weight.mul_(20.0)  # an untrained model barely reads actions: make it
    env = IrisEnv(model, observer=None, low=-torch.ones(2), high=torch.ones(2))
    with torch.no_grad():
        start = torch.zeros(1, 1, 4, dtype=torch.long)
        moves = {tuple(model.generate(start, torch.full((1, 1, 2), a)).flatten().tolist()) for a in (-0.9, 0.0, 0.9)}
        assert len(moves) > 1  # actions change the predicted frame: there is something to plan
        goal = model.generate(start, torch.full((1, 1, 2), 0.9))
        for a in (-0.7,):
            goal = model.generate(goal[:, None], torch.full((1, 1, 2), a))
        goal_vectors = model.code_vectors(goal)
    state = TensorDict({"tokens": start, "actions": torch.zeros(1, 1, 2), "goal_vectors": goal_vectors,
                        "goal_distance": (model.code_vectors(start[:, -1]) - goal_vectors).pow(2).mean((-2, -1))[:, None]},
                       batch_size=[1])
    assert state["goal_distance"].item() > 0  # seeded: the goal is two generated frames away from the start
    planner = CEMPlanner(env, planning_horizon=2, optim_steps=4, num_candidates=32, top_k=4)
    torch.manual_seed(0)
    best = state["goal_distance"].item()
    with torch.no_grad():
        after = state.clone()
        for _ in range(2):
            action = planner(after.clone())["action"]
            after = env.step(after.clone().set("action", action))["next"].select(*state.keys())
            best = min(best, after["goal_distance"].item())
    assert best < state["goal_distance"].item()


def test_trains_and_plans_through_the_recipe_and_rebuilds_from_its_checkpoint(tmp_path):
    recipe = load_recipe("dinowm")
    overrides = ["env=point", "model=iris", "model.grid=2", "model.codes=16", "model.code_dim=8", "model.channels=8",
                 "model.dim=16", "model.depth=1", "model.heads=2", "eval.video_episodes=0"]
    results = recipe.run(tiny_config(tmp_path, *overrides, drop=DINOWM_ONLY))
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert payload["model_name"] == "iris" and payload["world_model_config"]["grid"] == 2
    assert "val_token_accuracy" in payload["epoch_log"][-1]
    assert results["n_episodes"] == 2 and 0 <= results["success_rate"] <= 1
    again = recipe.run(tiny_config(tmp_path, *overrides, "stages=[evaluate]", drop=DINOWM_ONLY))
    assert again["episodes"] == results["episodes"]


def test_codes_stop_moving_after_restart_until_steps_and_the_count_survives_a_checkpoint():
    """Restarts rename tokens under the transformer: after `restart_until` training steps the
    codebook only moves by its gradient, and a resumed model keeps counting from its checkpoint."""
    def build():
        torch.manual_seed(0)
        return IrisWorldModel(frame_size=16, action_dim=2, history=2, grid=2, codes=32, code_dim=8, channels=8,
                              dim=16, depth=1, heads=2, restart_dead_codes=1, restart_until=3).train()

    model = build()
    g = torch.Generator().manual_seed(0)
    pixels = torch.randint(0, 256, (4, 3, 16, 16, 3), dtype=torch.uint8, generator=g)
    action = torch.randn(4, 2, 2, generator=g)
    moved = []
    with torch.no_grad():
        for _ in range(5):
            before = model.codebook.weight.clone()
            model.loss(pixels, action)
            moved.append(not torch.equal(model.codebook.weight, before))
    assert moved == [True, True, True, False, False]
    assert int(model._training_steps) == 5
    resumed = build()
    resumed.load_state_dict(model.state_dict())
    assert int(resumed._training_steps) == 5
    with torch.no_grad():
        before = resumed.codebook.weight.clone()
        resumed.loss(pixels, action)
    assert torch.equal(resumed.codebook.weight, before)
    old = {k: v for k, v in model.state_dict().items() if k != "_training_steps"}  # an older checkpoint
    resumed.load_state_dict(old)
    assert int(resumed._training_steps) == 0


def test_codes_no_frame_uses_are_restarted_onto_encoder_vectors():
    """A plain VQ collapsed to one code on PushT quick; every `restart_dead_codes` training steps
    the unused codes move onto this batch's encoder vectors, the used ones stay."""
    torch.manual_seed(0)
    model = IrisWorldModel(frame_size=16, action_dim=2, history=2, grid=2, codes=32, code_dim=8, channels=8,
                           dim=16, depth=1, heads=2, restart_dead_codes=2).train()
    g = torch.Generator().manual_seed(0)
    pixels = torch.randint(0, 256, (4, 3, 16, 16, 3), dtype=torch.uint8, generator=g)
    action = torch.randn(4, 2, 2, generator=g)
    with torch.no_grad():
        z = model._encode(pixels.flatten(0, 1)).flatten(0, 1)
        ids = model._quantise(z).tolist()
        used = set(ids)
        before = model.codebook.weight.clone()
        first = model.loss(pixels, action)
        assert torch.equal(model.codebook.weight, before)  # step 1 of 2: counted only
        model.loss(pixels, action)
        changed = {i for i in range(32) if not torch.equal(model.codebook.weight[i], before[i])}
    assert changed == set(range(32)) - used and len(used) < 32
    moved = model.codebook.weight[sorted(changed)].detach()
    assert (moved[:, None] - z).norm(dim=-1).min(1).values.max() < 1e-6  # each one an encoder vector
    shares = [ids.count(code) / len(ids) for code in used]  # the batch's codebook use, counted here
    assert first["code_perplexity"].item() == pytest.approx(math.exp(-sum(p * math.log(p) for p in shares)))
    model.eval()
    with torch.no_grad():
        weight = model.codebook.weight.clone()
        model.loss(pixels, action)
        model.loss(pixels, action)
    assert torch.equal(model.codebook.weight, weight)  # never outside training
