"""Seconds per CEM plan and per predictor forward, with FLOPs, for a given model/planner size.

Prints one JSON object. The default is the anchor config of REFERENCE.md section 4: the paper's
predictor (404-d tokens, depth 6, 16 heads x 64, MLP 2048), 112 px = 64 patches, H = 3,
CEM 64 samples x 2 iterations x horizon 5, random weights, one episode, full history.
A "plan" is what one MPC step costs: encode the new observation (and the goal) once, then run
torchrl's CEMPlanner in DinoWMEnv.

    python benchmarks/plan_speed.py                       # anchor, fp32
    python benchmarks/plan_speed.py --precision bf16      # same model, bf16 autocast
    DINOWM_DEFAULT_MALLOC=1 python benchmarks/plan_speed.py   # glibc's default allocator settings
    python benchmarks/plan_speed.py --resolution 196 --samples 300 --iterations 30 --device cuda  # paper plan
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import time

import torch
from torch.utils.flop_counter import FlopCounterMode, register_flop_formula, sdpa_flop_count
from torchrl.modules import CEMPlanner

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
from dinowm_rl.encoders import make_encoder
from dinowm_rl.runtime import malloc_tuned, reexec_with_tuned_malloc


# FlopCounterMode knows the CUDA fused-attention ops but not the CPU one: count it the same way.
if not hasattr(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu, "_dinowm_flops"):
    @register_flop_formula(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu, get_raw=True)
    def _cpu_flash_attention_flops(query, key, value, *args, out_val=None, **kwargs):
        return sdpa_flop_count(query.shape, key.shape, value.shape)

    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu._dinowm_flops = True


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, device, repeats):
    fn()  # warm-up (allocations, kernel selection)
    sync(device)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t)
    return min(times), sum(times) / len(times)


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


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resolution", type=int, default=112, help="encoder input px (112 -> 64 patches)")
    p.add_argument("--history", type=int, default=3)
    p.add_argument("--depth", type=int, default=6)
    p.add_argument("--heads", type=int, default=16)
    p.add_argument("--dim-head", type=int, default=64)
    p.add_argument("--mlp-dim", type=int, default=2048)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--top-k", type=int, default=None, help="default: samples // 10, at least 2")
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--episodes", type=int, default=1, help="episodes planned together in one batch")
    p.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--no-shared-prefix", action="store_true",
                   help="recompute history frames shared by all candidates for every candidate (for comparison)")
    p.add_argument("--forward-batch", type=int, default=32, help="batch of the single-forward timing")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)

    encoder = make_encoder("dinov2_vits14", resolution=args.resolution, weights="random").to(device)
    cfg = WorldModelConfig(emb_dim=encoder.emb_dim, num_patches=encoder.num_patches, history=args.history,
                           action_dim=10, proprio_dim=4, depth=args.depth, heads=args.heads,
                           dim_head=args.dim_head, mlp_dim=args.mlp_dim)
    model = DinoWorldModel(cfg).to(device).eval()
    env = DinoWMEnv(model, -3 * torch.ones(10), 3 * torch.ones(10), precision=args.precision, device=device)
    env.transition.share_prefix = not args.no_shared_prefix
    top_k = args.top_k or max(2, args.samples // 10)
    planner = CEMPlanner(env, planning_horizon=args.horizon, optim_steps=args.iterations,
                         num_candidates=args.samples, top_k=top_k)
    e, h, s = args.episodes, args.history, args.resolution
    frames = torch.randint(0, 256, (e, h, s, s, 3), dtype=torch.uint8, device=device)
    goal = torch.randint(0, 256, (e, s, s, 3), dtype=torch.uint8, device=device)
    with torch.no_grad():
        past = encoder(frames[:, :-1].flatten(0, 1)).view(e, h - 1, cfg.num_patches, -1)

    @torch.no_grad()
    def plan_state():
        # One MPC step: only the newest observation and the goal are encoded, once each.
        newest = encoder(frames[:, -1])
        goal_latent = encoder(goal)
        return env.make_state(torch.cat([past, newest[:, None]], 1), torch.zeros(e, h, 4, device=device),
                              torch.zeros(e, h - 1, 10, device=device), goal_latent, torch.zeros(e, 4, device=device))

    @torch.no_grad()
    def plan():
        return planner(plan_state())["action"]

    tokens = torch.randn(args.forward_batch, h, cfg.num_patches, cfg.token_dim, device=device)

    @torch.no_grad()
    def forward():
        from dinowm_rl.model_env import precision_context

        with precision_context(args.precision, device):
            return model.predictor(tokens)

    with FlopCounterMode(display=False) as counter:
        plan()
    plan_flops = counter.get_total_flops()
    with FlopCounterMode(display=False) as counter:
        forward()
    fwd_flops = counter.get_total_flops()
    plan_best, plan_mean = timed(plan, device, args.repeats)
    fwd_best, fwd_mean = timed(forward, device, max(args.repeats, 3))
    fidelity = bf16_fidelity(env, plan_state(), args.samples, args.horizon, top_k) if args.precision == "bf16" else None
    peak = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB (Linux)
    print(json.dumps({
        "config": {**vars(args), "top_k": top_k, "num_patches": cfg.num_patches, "token_dim": cfg.token_dim,
                   "predictor_params_M": round(sum(p.numel() for p in model.predictor.parameters()) / 1e6, 2)},
        "seconds_per_plan": round(plan_best, 3),
        "seconds_per_plan_mean": round(plan_mean, 3),
        "seconds_per_plan_per_episode": round(plan_best / e, 3),
        "plan_flops": plan_flops,
        "plan_tflop": round(plan_flops / 1e12, 3),
        "achieved_gflops_plan": round(plan_flops / plan_best / 1e9, 1),
        "seconds_per_forward": round(fwd_best, 4),
        "forward_batch": args.forward_batch,
        "forward_flops": fwd_flops,
        "achieved_gflops_forward": round(fwd_flops / fwd_best / 1e9, 1),
        "bf16_fidelity": fidelity,
        "peak_gpu_memory_gib": peak,
        "peak_process_rss_gib": round(peak_rss, 2),
        "machine": {"device": str(device), "malloc_tuned": malloc_tuned(), "torch": torch.__version__, "threads": torch.get_num_threads(),
                    "cpu": platform.processor() or platform.machine(),
                    "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None},
    }, indent=2))


if __name__ == "__main__":
    reexec_with_tuned_malloc()  # see dinowm_rl/runtime.py; DINOWM_DEFAULT_MALLOC=1 to compare without
    main()
