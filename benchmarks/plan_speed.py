"""Seconds, FLOPs and peak memory per plan for a given model/planner size, against the machine's
dense matmul peak and (optionally) the authors' planner costs on the same weights.

Prints one JSON object on its last line. The default is the anchor config of REFERENCE.md section 4:
the paper's predictor (404-d tokens, depth 6, 16 heads x 64, MLP 2048), 112 px = 64 patches,
H = 3, CEM 64 samples x 2 iterations x horizon 5, random weights, one episode, full history.
A "plan" is what one MPC step costs: encode the new observation (and the goal) once, then run
the planner (``--planner``, default torchrl's CEMPlanner) in DinoWMEnv.

In the same run it measures the dense matmul peak (large square matmuls, fp32 and bf16), before
and after the plans, and keeps the higher of the two, so ``fraction_of_matmul_peak`` = achieved
plan FLOP/s / peak in the run's precision is not flattered by a slow moment. With
``--reference-style`` it also plans with the authors' costs (benchmarks/reference_style.py:
explicit masked attention, every window slot predicted, the start image re-encoded for every
sample and iteration) in fp32 on the same weights, and reports ``speedup_vs_reference_style``
(best of ours in ``--precision`` vs best of the reference style in fp32). The timed plans of the
two alternate, ours then the reference's, ``--repeats`` times: the JSON also gives each pair's
ratio and their median, which a machine whose speed drifts during the run moves less.
``speedup_vs_reference_style_at_peak`` is the ceiling of that ratio on the machine: the reference's
seconds over the time our FLOPs would take at the matmul peak of ``--precision``.
``peak_memory_bytes`` is ours (ru_maxrss on CPU, read after our warm-up plan and before any
reference plan; torch.cuda.max_memory_allocated on CUDA).

    python benchmarks/plan_speed.py                       # anchor, fp32
    python benchmarks/plan_speed.py --precision bf16 --reference-style
    python benchmarks/plan_speed.py --planner icem        # any registered planner
    python benchmarks/plan_speed.py --episodes 50         # peak memory of 50 episodes x 64 candidates
    python benchmarks/plan_speed.py --episodes 50 --max-batch 640  # ... at most 640 rows per predictor call
    DINOWM_DEFAULT_MALLOC=1 python benchmarks/plan_speed.py   # glibc's default allocator settings
    python benchmarks/plan_speed.py --resolution 196 --samples 300 --iterations 30 --device cuda  # paper plan
"""
from __future__ import annotations

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()  # DINOWM_DEFAULT_MALLOC=1 to compare without

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # reference_style.py, also when imported by tests

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig  # noqa: E402
from dinowm_rl.encoders import make_encoder  # noqa: E402
from dinowm_rl.evaluation.flops import count_flops  # noqa: E402
from dinowm_rl.model_env import precision_context  # noqa: E402
from dinowm_rl.planners import PLANNERS, make_planner  # noqa: E402
from dinowm_rl.runtime import malloc_tuned  # noqa: E402
from reference_style import ReferenceStyleEnv  # noqa: E402


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, device, repeats, warmup=True):
    """Best and mean seconds of ``repeats`` calls (after one warm-up call unless ``warmup=False``)."""
    if warmup:
        fn()  # allocations, kernel selection
    sync(device)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t)
    return min(times), sum(times) / len(times)


@torch.no_grad()
def matmul_peak(device, size: int, repeats: int = 3) -> dict[str, float]:
    """Dense matmul FLOP/s of ``size x size`` square matmuls, fp32 and bf16 (best of ``repeats``)."""
    out = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        a = torch.randn(size, size, device=device, dtype=dtype)
        b = torch.randn(size, size, device=device, dtype=dtype)
        best, _ = timed(lambda a=a, b=b: torch.mm(a, b), device, repeats)
        out[name] = 2 * size**3 / best
    return out


def peak_memory_bytes(device) -> int:
    if device.type == "cuda":
        return int(torch.cuda.max_memory_allocated(device))
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)  # KiB on Linux


def parse_option(text: str) -> tuple[str, object]:
    key, _, value = text.partition("=")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def planner_options(name: str, samples: int, iterations: int, horizon: int, top_k: int | None,
                    extra: dict | None = None) -> dict:
    """The registry options of planner ``name`` for this size: ``samples`` -> num_candidates (gd: restarts),
    ``iterations`` -> optim_steps; ``top_k`` (default samples // 10, at least 2) where the planner has
    one that is not optional."""
    fields = {f.name: f for f in dataclasses.fields(PLANNERS.get(name).config)}
    opts = {}
    if "horizon" in fields:
        opts["horizon"] = horizon
    if "optim_steps" in fields:
        opts["optim_steps"] = iterations
    if "num_candidates" in fields:
        opts["num_candidates"] = samples
    elif "restarts" in fields:
        opts["restarts"] = samples
    if "top_k" in fields and (top_k is not None or fields["top_k"].default is not None):
        opts["top_k"] = top_k or max(2, samples // 10)
    opts.update(extra or {})
    return opts


@torch.no_grad()
def bf16_fidelity(env, state, samples: int, horizon: int, top_k: int) -> dict:
    """Same candidates rolled out in fp32 and bf16: how much do costs and elite sets differ?"""
    transition = env.transition
    actions = env.action_spec.project(torch.randn(*state.batch_size, samples, horizon, env.action_spec.shape[-1],
                                                  device=env.device))
    start = state.unsqueeze(-1).expand(*state.batch_size, samples).to_tensordict()
    final = {}
    for precision in ("fp32", "bf16"):
        transition.precision = precision
        td = start.clone()
        for t in range(horizon):
            td = env.step(td.set("action", actions[..., t, :]))["next"]
        final[precision] = td["goal_distance"].squeeze(-1)  # (E, N)
    transition.precision = "bf16"
    a, b = final["fp32"], final["bf16"]
    elites_a, elites_b = a.topk(top_k, largest=False).indices, b.topk(top_k, largest=False).indices
    overlap = sum(len(set(x.tolist()) & set(y.tolist())) for x, y in zip(elites_a, elites_b)) / elites_a.numel()
    return {"final_cost_max_relative_error": float(((a - b).abs() / a.abs()).max()),
            "elite_overlap": round(overlap, 3)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resolution", type=int, default=112, help="encoder input px (112 -> 64 patches)")
    p.add_argument("--history", type=int, default=3)
    p.add_argument("--depth", type=int, default=6)
    p.add_argument("--heads", type=int, default=16)
    p.add_argument("--dim-head", type=int, default=64)
    p.add_argument("--mlp-dim", type=int, default=2048)
    p.add_argument("--planner", default="cem", help="registered planner (cem = torchrl's CEMPlanner, cem_plan, "
                                                    "icem, mppi, gd)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra planner option (JSON value), e.g. --option temperature=0.01; repeatable")
    p.add_argument("--samples", type=int, default=64, help="candidates per iteration (gd: restarts)")
    p.add_argument("--top-k", type=int, default=None, help="default: samples // 10, at least 2")
    p.add_argument("--iterations", type=int, default=2, help="optim_steps")
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--episodes", type=int, default=1, help="episodes planned together in one batch")
    p.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    p.add_argument("--max-batch", type=int, default=0,
                   help="episodes x candidates per predictor call (eval.max_batch; 0: no cap)")
    p.add_argument("--reference-style", action="store_true",
                   help="also plan with the authors' costs (fp32) and report speedup_vs_reference_style")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    p.add_argument("--repeats", type=int, default=2, help="timed plans (after the FLOP-counted warm-up plan)")
    p.add_argument("--matmul-size", type=int, default=None, help="square matmul size of the peak (default: "
                                                                 "2048 on CPU, 8192 on CUDA)")
    p.add_argument("--no-shared-prefix", action="store_true",
                   help="recompute history frames shared by all candidates for every candidate (for comparison)")
    p.add_argument("--forward-batch", type=int, default=32, help="batch of the single-forward timing")
    p.add_argument("--no-forward", action="store_true", help="skip the single-forward timing")
    return p


def main(argv: list[str] | None = None) -> dict:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.max_batch < 0:
        parser.error(f"--max-batch must be >= 0 (0: no cap), got {args.max_batch}")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)

    encoder = make_encoder("dinov2_vits14", resolution=args.resolution, weights="random").to(device)
    cfg = WorldModelConfig(emb_dim=encoder.emb_dim, num_patches=encoder.num_patches, history=args.history,
                           action_dim=10, proprio_dim=4, depth=args.depth, heads=args.heads,
                           dim_head=args.dim_head, mlp_dim=args.mlp_dim)
    model = DinoWorldModel(cfg).to(device).eval()
    low, high = -3 * torch.ones(10), 3 * torch.ones(10)
    env = DinoWMEnv(model, low, high, precision=args.precision, device=device, max_batch=args.max_batch)
    env.transition.share_prefix = not args.no_shared_prefix
    options = planner_options(args.planner, args.samples, args.iterations, args.horizon, args.top_k,
                              dict(parse_option(o) for o in args.option))
    planner = make_planner(args.planner, env, options)
    top_k = options.get("top_k") or max(2, args.samples // 10)
    e, h, s = args.episodes, args.history, args.resolution
    frames = torch.randint(0, 256, (e, h, s, s, 3), dtype=torch.uint8, device=device)
    goal = torch.randint(0, 256, (e, s, s, 3), dtype=torch.uint8, device=device)
    with torch.no_grad():
        past = encoder(frames[:, :-1].flatten(0, 1)).view(e, h - 1, cfg.num_patches, -1)

    @torch.no_grad()
    def plan_state(env=env):
        # One MPC step: only the newest observation and the goal are encoded, once each.
        newest = encoder(frames[:, -1])
        goal_latent = encoder(goal)
        return env.make_state(torch.cat([past, newest[:, None]], 1), torch.zeros(e, h, 4, device=device),
                              torch.zeros(e, h - 1, 10, device=device), goal_latent, torch.zeros(e, 4, device=device))

    def reset(p):
        if hasattr(p, "reset"):
            p.reset()  # SequencePlanners: every timed plan starts cold, like the first of an episode

    @torch.no_grad()
    def plan():
        reset(planner)
        return planner(plan_state())["action"]

    peaks_before = matmul_peak(device, args.matmul_size or (8192 if device.type == "cuda" else 2048))
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    plan_flops = count_flops(plan)  # also the warm-up plan
    peak_bytes = peak_memory_bytes(device)  # ours only: read before anything else runs

    reference, reference_plan = None, None  # the reference's timed plan, with --reference-style
    if args.reference_style:
        ref_env = ReferenceStyleEnv(model, low, high, encoder=encoder, device=device)
        ref_planner = make_planner(args.planner, ref_env, options)
        ref_env.start_pixels = frames[:, -1]  # re-encoded for every candidate of every rollout

        @torch.no_grad()
        def ref_plan():
            reset(ref_planner)
            return ref_planner(plan_state(ref_env))["action"]

        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        ref_flops = count_flops(ref_plan)  # also its warm-up plan
        ref_peak_bytes = peak_memory_bytes(device)  # CPU: the process's peak so far (includes ours)
        reference_plan = ref_plan

    # Timed plans; with --reference-style ours and the reference's alternate, so that a machine
    # whose speed drifts during the run (up to 2x here) moves both alike.
    times, ref_times = [], []
    for _ in range(args.repeats):
        times.append(timed(plan, device, 1, warmup=False)[0])
        if reference_plan is not None:
            ref_times.append(timed(reference_plan, device, 1, warmup=False)[0])
    plan_best, plan_mean = min(times), sum(times) / len(times)

    forward_stats = {}
    if not args.no_forward:
        tokens = torch.randn(args.forward_batch, h, cfg.num_patches, cfg.token_dim, device=device)

        @torch.no_grad()
        def forward():
            with precision_context(args.precision, device):
                return model.predictor(tokens)

        fwd_flops = count_flops(forward)
        fwd_best, _ = timed(forward, device, max(args.repeats, 3))
        forward_stats = {"seconds_per_forward": round(fwd_best, 4), "forward_batch": args.forward_batch,
                         "forward_flops": fwd_flops, "achieved_gflops_forward": round(fwd_flops / fwd_best / 1e9, 1)}

    fidelity = None
    if args.precision == "bf16":
        fidelity = bf16_fidelity(env, plan_state(), args.samples, args.horizon, top_k)

    # The peak is measured before and after the plans and the higher kept: a slow moment of the
    # machine would otherwise lower the peak and flatter the fraction of it.
    peaks_after = matmul_peak(device, args.matmul_size or (8192 if device.type == "cuda" else 2048))
    peaks = {k: max(peaks_before[k], peaks_after[k]) for k in peaks_before}
    peak = peaks[args.precision]
    achieved = plan_flops / plan_best

    pairs = None
    if reference_plan is not None:
        ref_best = min(ref_times)
        pairs = [r / o for o, r in zip(times, ref_times)]
        reference = {
            "precision": "fp32",
            "seconds_per_plan": round(ref_best, 3),
            "seconds_per_plan_mean": round(sum(ref_times) / len(ref_times), 3),
            "seconds_per_plan_all": [round(t, 3) for t in ref_times],
            "flops_per_plan": ref_flops,
            "achieved_flops": round(ref_flops / ref_best),
            "fraction_of_matmul_peak": round(ref_flops / ref_best / peaks["fp32"], 4),
            # CPU: the process's peak so far (includes ours); CUDA: this run alone
            "peak_memory_bytes": ref_peak_bytes,
        }

    result = {
        "config": {**vars(args), "planner_options": options, "num_patches": cfg.num_patches,
                   "token_dim": cfg.token_dim,
                   "predictor_params_M": round(sum(p.numel() for p in model.predictor.parameters()) / 1e6, 2)},
        "seconds_per_plan": round(plan_best, 3),
        "seconds_per_plan_mean": round(plan_mean, 3),
        "seconds_per_plan_all": [round(t, 3) for t in times],
        "seconds_per_plan_per_episode": round(plan_best / e, 3),
        "flops_per_plan": plan_flops,
        "plan_tflop": round(plan_flops / 1e12, 3),
        "achieved_flops": round(achieved),
        "matmul_peak_flops": round(peak),
        "matmul_peak_flops_by_precision": {k: round(v) for k, v in peaks.items()},
        "matmul_peak_flops_before_after": {k: [round(peaks_before[k]), round(peaks_after[k])] for k in peaks},
        "fraction_of_matmul_peak": round(achieved / peak, 4),
        "peak_memory_bytes": peak_bytes,
        "peak_memory_source": "torch.cuda.max_memory_allocated" if device.type == "cuda" else "ru_maxrss",
        **forward_stats,
        "bf16_fidelity": fidelity,
        "reference_style": reference,
        "speedup_vs_reference_style": round(min(ref_times) / plan_best, 3) if reference else None,
        # each alternating pair's reference seconds over ours, and their median
        "speedup_vs_reference_style_pairs": [round(x, 3) for x in pairs] if pairs else None,
        "speedup_vs_reference_style_median_pair": round(statistics.median(pairs), 3) if pairs else None,
        "flops_ratio_reference_over_ours": round(reference["flops_per_plan"] / plan_flops, 3) if reference else None,
        # the most our plan could gain here: the reference's best seconds over our FLOPs at the matmul
        # peak of --precision (speedup_vs_reference_style = this x fraction_of_matmul_peak)
        "speedup_vs_reference_style_at_peak": round(min(ref_times) * peak / plan_flops, 3) if reference else None,
        "machine": {"device": str(device), "malloc_tuned": malloc_tuned(), "torch": torch.__version__,
                    "threads": torch.get_num_threads(), "cpu": platform.processor() or platform.machine(),
                    "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None},
    }
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
