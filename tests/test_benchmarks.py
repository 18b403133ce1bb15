"""Smoke runs of the benchmark scripts (tiny sizes; no timing assertions) and the equivalence of
the reference-style predictor with ours, so plan_speed's speedup compares equal computations."""
import importlib.util
import json
from pathlib import Path

import pytest
import torch

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
from dinowm_rl.errors import ConfigError
from dinowm_rl.evaluation.flops import count_flops

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def last_json(capsys) -> dict:
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    return json.loads(lines[-1])


TINY = ["--resolution", "28", "--depth", "1", "--heads", "2", "--dim-head", "8", "--mlp-dim", "32",
        "--samples", "8", "--iterations", "1", "--horizon", "2", "--repeats", "1", "--matmul-size", "128",
        "--forward-batch", "2"]


def test_plan_speed_prints_json(capsys):
    load("plan_speed").main(TINY + ["--reference-style", "--precision", "bf16", "--episodes", "2"])
    out = last_json(capsys)
    for key in ("seconds_per_plan", "flops_per_plan", "matmul_peak_flops", "fraction_of_matmul_peak",
                "peak_memory_bytes"):
        assert out[key] > 0, key
    assert out["speedup_vs_reference_style"] > 0
    assert out["reference_style"]["flops_per_plan"] > out["flops_per_plan"]  # it does strictly more work
    # the timed plans alternate: one ratio per pair, and the best-of ratio is the ratio of the bests
    assert len(out["speedup_vs_reference_style_pairs"]) == len(out["seconds_per_plan_all"]) == 1
    assert out["speedup_vs_reference_style_median_pair"] > 0
    assert out["speedup_vs_reference_style"] == out["speedup_vs_reference_style_pairs"][0]
    # the ceiling at the peak: the measured ratio is the ceiling times our fraction of the peak
    ceiling = out["reference_style"]["seconds_per_plan"] * out["matmul_peak_flops"] / out["flops_per_plan"]
    assert out["speedup_vs_reference_style_at_peak"] == pytest.approx(ceiling, rel=1e-2)
    assert out["speedup_vs_reference_style"] == pytest.approx(
        out["speedup_vs_reference_style_at_peak"] * out["fraction_of_matmul_peak"], rel=1e-2, abs=1e-2)
    # the peak kept is the higher of the measurements before and after the plans
    assert out["matmul_peak_flops"] == max(out["matmul_peak_flops_before_after"]["bf16"])


def test_plan_speed_takes_a_max_batch_and_refuses_a_negative_one(capsys):
    module = load("plan_speed")
    module.main(TINY + ["--planner", "cem_plan", "--episodes", "2", "--max-batch", "4", "--no-forward"])
    out = last_json(capsys)
    assert out["config"]["max_batch"] == 4 and out["seconds_per_plan"] > 0
    with pytest.raises(SystemExit):
        module.main(TINY + ["--max-batch", "-1"])
    assert "--max-batch must be >= 0" in capsys.readouterr().err


def test_plan_quality_prints_json(capsys):
    load("plan_quality").main(["--planners", "cem,gd", "--budgets", "1,2", "--states", "2", "--samples", "8",
                               "--horizon", "2", "--emb-dim", "8", "--num-patches", "4", "--depth", "1",
                               "--heads", "2", "--dim-head", "4", "--mlp-dim", "16"])
    out = last_json(capsys)
    assert out["known_sequence_cost"] < 1e-5  # a zero-cost plan exists
    assert set(out["planners"]) == {"cem", "gd"}
    for entry in out["planners"].values():
        assert {"seconds_to_match_cem", "speedup_at_equal_cost"} <= set(entry)
    assert out["planners"]["cem"]["speedup_at_equal_cost"] is not None  # cem matches its own anchor cost
    # the anchor is timed before and after the sweep, and the speedup divides their mean
    anchor, cem = out["cem_anchor"], out["planners"]["cem"]
    assert len(anchor["seconds_before_after"]) == 2
    assert anchor["seconds_mean"] == pytest.approx(sum(anchor["seconds_before_after"]) / 2, abs=1e-4)
    assert cem["flops_speedup_at_equal_cost"] == pytest.approx(anchor["flops"] / cem["flops_to_match_cem"], rel=1e-3)


def test_plan_quality_passes_options_to_one_planner(capsys):
    tiny = ["--budgets", "2", "--states", "2", "--samples", "8", "--horizon", "2", "--emb-dim", "8",
            "--num-patches", "4", "--depth", "1", "--heads", "2", "--dim-head", "4", "--mlp-dim", "16"]
    module = load("plan_quality")
    module.main(tiny + ["--planners", "mppi", "--no-anchor-after"])
    plain = last_json(capsys)
    assert len(plain["cem_anchor"]["seconds_before_after"]) == 1
    module.main(tiny + ["--planners", "mppi", "--option", "mppi.temperature_scale=reward", "--option", "mppi.update_std=false"])
    other = last_json(capsys)
    assert other["config"]["planner_options"] == {"mppi": {"temperature_scale": "reward", "update_std": False}}
    assert other["cem_anchor"]["final_cost"] == plain["cem_anchor"]["final_cost"]  # the anchor takes none
    assert other["runs"][0]["final_cost"] != plain["runs"][0]["final_cost"]  # mppi took them
    with pytest.raises(SystemExit, match="PLANNER.KEY=VALUE with PLANNER one of --planners"):
        module.main(tiny + ["--planners", "mppi", "--option", "gd.lr=0.1"])
    with pytest.raises(ConfigError, match="planner.temprature"):
        module.main(tiny + ["--planners", "mppi", "--option", "mppi.temprature=1"])


def tiny_model():
    torch.manual_seed(0)
    cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=3, action_dim=10, proprio_dim=4,
                           depth=2, heads=2, dim_head=4, mlp_dim=16)
    return DinoWorldModel(cfg).eval()


def test_reference_predictor_matches_ours():
    ref = load("reference_style")
    model = tiny_model()
    net = model.predictor
    reference = ref.ReferencePredictor(net)
    assert not list(reference.parameters()) or all(
        a is b for a, b in zip(reference.parameters(), net.parameters()))  # the same weights, not copies
    with torch.no_grad():
        for t in (1, 2, 3):
            x = torch.randn(5, t, 4, net.pos_embedding.shape[-1])
            torch.testing.assert_close(reference(x), net(x), atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(reference(x)[:, -1:], net(x, last_frame_only=True), atol=1e-5, rtol=1e-5)
        z, p, a = torch.randn(5, 3, 4, 8), torch.randn(5, 3, 10), torch.randn(5, 3, 10)
        for ours, theirs in zip(model.predict_next(z, p, a), ref.ReferenceWorldModel(model).predict_next(z, p, a)):
            torch.testing.assert_close(theirs, ours, atol=1e-5, rtol=1e-5)


def test_reference_style_env_matches_ours():
    """Same steps from the same state, including the re-encoded start frame (an encoder stub)."""
    ref = load("reference_style")
    model = tiny_model()
    low, high = -torch.ones(10), torch.ones(10)
    ours = DinoWMEnv(model, low, high)
    pixels = torch.randint(0, 256, (2, 6, 6, 3), dtype=torch.uint8)
    weight = torch.randn(6 * 6 * 3, 4 * 8)

    def encoder(x):  # (B, S, S, 3) uint8 -> (B, P, E)
        return (x.flatten(1).float() / 255 @ weight).view(-1, 4, 8)

    theirs = ref.ReferenceStyleEnv(model, low, high, encoder=encoder)
    theirs.start_pixels = pixels
    z = torch.randn(2, 3, 4, 8)
    z[:, -1] = encoder(pixels)
    state = ours.make_state(z, torch.randn(2, 3, 4), torch.randn(2, 2, 10), torch.randn(2, 4, 8), torch.randn(2, 4))
    start = state.unsqueeze(-1).expand(2, 6).to_tensordict()
    actions = torch.rand(2, 6, 3, 10) * 2 - 1

    class Replay:
        t = 0

        def __call__(self, td):
            self.t += 1
            return td.set("action", actions[..., self.t - 1, :])

    results = []
    for env in (ours, theirs):
        with torch.no_grad():
            results.append(env.rollout(3, policy=Replay(), auto_reset=False, tensordict=start.clone(),
                                       break_when_any_done=False))
    torch.testing.assert_close(results[1]["next", "goal_distance"], results[0]["next", "goal_distance"],
                               atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(results[1]["next", "visual_history"], results[0]["next", "visual_history"],
                               atol=1e-5, rtol=1e-4)


def test_generate_speed_prints_json_and_one_dataset_per_seed(capsys):
    out = load("generate_speed").main(["--envs", "point", "--workers", "1", "--episodes", "2", "--steps", "4",
                                       "--render-size", "16"])
    assert last_json(capsys) == out
    assert out["runs"][0]["frames"] == 2 * 5 and out["runs"][0]["frames_per_s"] > 0
    assert out["same_dataset_across_workers"] == {"point": True}


#: train_speed.py at tiny sizes: the quick size's ResNet-18 at 28 px (one 512-d token), 1 block, batch 2, 1 step
TINY_TRAIN = ["--size", "quick", "--resolution", "28", "--frame", "28", "--depth", "1", "--heads", "2", "--dim-head", "8",
              "--mlp-dim", "32", "--batch", "2", "--steps", "1"]


def test_train_speed_prints_json(capsys):
    out = load("train_speed").main([*TINY_TRAIN, "--with-decoder"])
    assert last_json(capsys) == json.loads(json.dumps(out))
    assert out["joint_samples_per_s"] > 0 and out["joint_decoder_cost"] > -1
    for key in ("samples_per_s", "reference_samples_per_s", "speedup_vs_reference", "peak_memory_bytes",
                "reference_peak_memory_bytes"):
        assert out[key] > 0, key
    assert out["patches"] == 1 and out["size"] == "quick" and out["encoder"] == "resnet18"  # the preset's encoder
    assert out["speedup_vs_reference"] == out["reference_seconds_per_step"] / out["seconds_per_step"]


def test_train_speed_reference_step_counts_the_authors_work(capsys):
    """The reference step's FLOPs: the encoder on the H + 1 frames, the authors' decoder forward and
    backward on the H + 1 observed latents and forward only on the H predictions (the reference
    back-propagates only the first reconstruction loss), and the predictor with explicit attention."""
    bench = load("train_speed")
    ref = load("reference_style")
    b, h = 2, 3  # TINY_TRAIN's batch and the quick size's history
    out = bench.main(TINY_TRAIN)
    assert out["reference_decoder"] == "authors" and out["reference_attention"] == "explicit"
    split = out["reference_flops_split"]
    assert set(split) == {"encoder", "decoder", "predictor"} and min(split.values()) > 0
    assert sum(split.values()) == pytest.approx(1.0)
    decoder = ref.AuthorsStyleDecoder(512)  # resnet18 at 28 px: one 512-d token per frame
    expected = (count_flops(lambda: decoder(torch.randn(b * (h + 1), 1, 512)).square().mean().backward())
                + count_flops(lambda: decoder(torch.randn(b * h, 1, 512))))
    assert split["decoder"] * out["reference_flops_per_sample"] * b == pytest.approx(expected, rel=1e-9)
    # the same predictor work as ours, plus the encoder and decoder
    assert split["predictor"] * out["reference_flops_per_sample"] == pytest.approx(out["flops_per_sample"], rel=0.05)
    assert out["flops_ratio_reference_over_ours"] == pytest.approx(out["reference_flops_per_sample"]
                                                                   / out["flops_per_sample"])
    uncached = bench.main([*TINY_TRAIN, "--no-cache", "--no-reference"])
    assert out["cached_latents"] and not uncached["cached_latents"]  # encoder.cache=false: ours encodes too
    assert uncached["flops_per_sample"] == pytest.approx(
        out["flops_per_sample"] + split["encoder"] * out["reference_flops_per_sample"], rel=1e-9)
    earlier = bench.main([*TINY_TRAIN, "--reference-decoder", "ours", "--reference-attention", "fused"])
    assert earlier["reference_flops_per_sample"] < out["reference_flops_per_sample"]
    assert earlier["flops_per_sample"] == out["flops_per_sample"]


def test_attention_speed_prints_json_and_both_ways_agree(capsys):
    out = load("attention_speed").main(["--patches", "1,32", "--tokens", "192", "--heads", "2", "--dim-head", "4",
                                        "--repeats", "1", "--backward"])
    assert last_json(capsys) == json.loads(json.dumps(out))
    assert [row["patches"] for row in out["rows"]] == [1, 32]
    assert [row["predictor_uses_framewise"] for row in out["rows"]] == [False, True]  # FRAMEWISE_MIN_PATCHES = 32
    for row in out["rows"]:
        assert row["max_abs_difference"] < 1e-5 and row["batch"] * 3 * row["patches"] <= 192
        assert min(row["inference_masked_s"], row["inference_framewise_s"], row["training_masked_s"],
                   row["training_framewise_s"], row["backward_bf16_fused_s"], row["backward_bf16_ours_s"]) > 0
        assert row["backward_bf16_max_grad_difference"] < 0.05  # bf16 rounding, not a different function


def test_reference_predictor_trains_like_ours():
    """Without dropout, explicit attention gives our loss and our gradients (train mode)."""
    ref = load("reference_style")
    cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=3, action_dim=10, proprio_dim=3, depth=2, heads=2,
                           dim_head=4, mlp_dim=16, dropout=0.0)
    model = DinoWorldModel(cfg).train()
    z, p, a = torch.randn(5, 4, 4, 8), torch.randn(5, 4, 3), torch.randn(5, 4, 10)
    model.loss(z, p, a)["loss"].backward()
    ours = [q.grad.clone() for q in model.parameters()]
    model.zero_grad()
    with ref.reference_predictor(model):
        assert isinstance(model.predictor, ref.ReferencePredictor)
        model.loss(z, p, a)["loss"].backward()
    assert not isinstance(model.predictor, ref.ReferencePredictor)  # restored
    for mine, theirs in zip(ours, (q.grad for q in model.parameters())):
        torch.testing.assert_close(theirs, mine, atol=1e-5, rtol=1e-4)


def test_model_speed_prints_json_per_model(capsys):
    out = load("model_speed").main(["--models", "tdmpc2,iris", "--env", "point", "--batch", "2", "--steps", "1",
                                    "--override", "env.render_size=16", "--override", "model.history=1"])
    assert last_json(capsys)["models"].keys() == {"tdmpc2", "iris"}
    for row in out["models"].values():
        assert row["params"] > 0 and row["samples_per_s"] > 0 and row["frame_shape"] == [16, 16, 3]


def test_oracle_speed_prints_json_and_the_same_states_in_every_mode(capsys):
    out = load("oracle_speed").main(["--env", "point", "--workers", "1", "2", "--candidates", "8", "--horizon", "2",
                                     "--frameskip", "2", "--repeats", "1"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == out
    assert [(r["mode"], r["workers"]) for r in out["runs"]] == [("processes", 1), ("processes", 2), ("threads", 2)]
    assert out["same_states"] and all(r["tokens_per_s"] > 0 for r in out["runs"])



def test_iris_generate_speed_prints_json(capsys):
    out = load("iris_generate_speed").main(["--episodes", "2", "--candidates", "3", "--history", "2", "--grid", "2",
                                            "--codes", "16", "--dim", "8", "--depth", "1", "--heads", "2",
                                            "--repeats", "1"])
    assert last_json(capsys) == json.loads(json.dumps(out))
    assert set(out["seconds_per_step"]) == {"shared_history", "distinct_histories", "no_cache"}
    assert out["rows"] == 6 and all(s > 0 for s in out["seconds_per_step"].values())


def test_flop_count_includes_the_fused_cpu_attention_backward():
    """GD's FLOPs in fp32: torch's counter knows neither CPU fused-attention op; both are registered."""
    from torch.utils.flop_counter import sdpa_backward_flop_count, sdpa_flop_count
    q, k, v = (torch.randn(2, 2, 8, 4, requires_grad=True) for _ in range(3))

    def forward_backward():
        out = torch.nn.functional.scaled_dot_product_attention(q, k, v)
        torch.autograd.grad(out.sum(), (q, k, v))

    forward = sdpa_flop_count(q.shape, k.shape, v.shape)
    assert count_flops(forward_backward) == forward + sdpa_backward_flop_count(q.shape, q.shape, k.shape, v.shape)
    with torch.no_grad():
        assert count_flops(lambda: torch.nn.functional.scaled_dot_product_attention(q, k, v)) == forward
