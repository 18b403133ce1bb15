"""Final planning cost against seconds and FLOPs, per planner and budget (iterations).

On a fixed set of planning states every planner gets a range of budgets (``optim_steps``); for
each run it records the final cost of its plan (the plan rolled out through the model in fp32,
final latent distance to the goal, averaged over the states), the seconds and the FLOPs. The
target is the final cost TorchRL's ``CEMPlanner`` reaches at the anchor config (64 samples x 2
iterations x horizon 5); per planner, ``seconds_to_match_cem`` is the seconds of the smallest
budget in the sweep whose cost is at most that target (null if none), and
``speedup_at_equal_cost`` = CEM-anchor seconds / ``seconds_to_match_cem``. The anchor is timed
before and after the sweep, and its seconds are the mean of the two (``--no-anchor-after``: the
first only), so that a machine whose speed drifts during the run moves both sides alike;
``flops_speedup_at_equal_cost`` is the same ratio in FLOPs, which does not depend on the machine.

States:
* default: the model itself (random weights) from random start latents; each goal is where a
  known action sequence (drawn from CEM's N(0, 1) prior) leads through the model, so a
  zero-cost plan exists;
* ``--checkpoint runs/.../last.pt``: the trained model; start histories are windows of its
  dataset's latents (train/val split ignored), goals are reached by known action sequences
  through the trained model, as above.

The defaults are CPU-feasible (a reduced predictor: 16 patches, depth 2, 4 heads, MLP 512; the
JSON's ``config.cpu_feasible_default`` says whether they were used); the full anchor predictor is

    python benchmarks/plan_quality.py --num-patches 64 --depth 6 --heads 16 --mlp-dim 2048

Prints one line per run, then one JSON object on the last line.
"""
from __future__ import annotations

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig  # noqa: E402
from dinowm_rl.model_env import latent_goal_distance  # noqa: E402
from dinowm_rl.planners import make_planner  # noqa: E402
from dinowm_rl.planners.registry import planner_config  # noqa: E402
from dinowm_rl.runtime import malloc_tuned  # noqa: E402
from plan_speed import count_flops, parse_option, planner_options  # noqa: E402  (also registers the CPU attention FLOPs)

DEFAULTS = {"num_patches": 16, "depth": 2, "heads": 4, "dim_head": 64, "mlp_dim": 512}


class LastRollout:
    """Records the last ``env.rollout`` of a planner (its candidates and summed rewards): torchrl's
    CEMPlanner returns only the first action, its plan is the mean of the last rollout's elites."""

    def __init__(self, env):
        self.env, self.original = env, env.rollout
        self.actions = self.returns = None

    def __enter__(self):
        self.env.rollout = self._rollout
        return self

    def __exit__(self, *exc):
        del self.env.rollout  # back to the class's method

    def _rollout(self, *args, policy=None, **kwargs):
        out = self.original(*args, policy=policy, **kwargs)
        self.actions = getattr(policy, "actions", None)
        self.returns = out["next", "reward"].sum(-2).squeeze(-1)  # (*B, N)
        return out

    def cem_plan(self, top_k: int) -> torch.Tensor:
        k_dim = self.returns.dim() - 1
        idx = self.returns.topk(top_k, dim=k_dim).indices
        idx = idx[..., None, None].expand(*idx.shape, *self.actions.shape[k_dim + 1:])
        return self.actions.gather(k_dim, idx).mean(dim=k_dim)  # (*B, T, A)


@torch.no_grad()
def final_cost(env, state, plan: torch.Tensor) -> torch.Tensor:
    """Final latent distance to the goal of ``plan`` ``(E, T, A)`` rolled out in fp32: ``(E,)``."""
    precision, env.transition.precision = env.transition.precision, "fp32"
    td = state.clone()
    plan = env.action_spec.project(plan)
    for t in range(plan.shape[-2]):
        td = env.step(td.set("action", plan[..., t, :]))["next"]
    env.transition.precision = precision
    return td["goal_distance"].squeeze(-1)


@torch.no_grad()
def with_reachable_goals(env, state, horizon: int, generator: torch.Generator):
    """``state`` with each goal replaced by where a known action sequence leads: ``(state, actions)``."""
    e, a = state.batch_size[0], env.action_spec.shape[-1]
    known = env.action_spec.project(torch.randn(e, horizon, a, generator=generator).to(env.device))
    td = state.clone()
    for t in range(horizon):
        td = env.step(td.set("action", known[:, t]))["next"]
    idx = (td["history_len"] - 1).squeeze(-1)
    rows = torch.arange(e, device=env.device)
    state["goal_visual"] = td["visual_history"][rows, idx]
    state["goal_proprio"] = td["proprio_history"][rows, idx]
    idx0 = (state["history_len"] - 1).squeeze(-1)
    state["goal_distance"] = latent_goal_distance(state["visual_history"][rows, idx0],
                                                  state["proprio_history"][rows, idx0],
                                                  state["goal_visual"], state["goal_proprio"], env.alpha)
    return state, known


def random_states(args, generator, device):
    cfg = WorldModelConfig(emb_dim=args.emb_dim, num_patches=args.num_patches, history=args.history,
                           action_dim=10, proprio_dim=4, depth=args.depth, heads=args.heads,
                           dim_head=args.dim_head, mlp_dim=args.mlp_dim)
    model = DinoWorldModel(cfg).eval().to(device)  # initialised on the CPU: the same weights on any device
    env = DinoWMEnv(model, -3 * torch.ones(10), 3 * torch.ones(10), precision=args.precision, device=device)
    s, h = args.states, args.history
    visual = torch.randn(s, h, cfg.num_patches, cfg.emb_dim, generator=generator).to(device)
    proprio = torch.randn(s, h, 4, generator=generator).to(device)
    actions = env.action_spec.project(torch.randn(s, h - 1, 10, generator=generator).to(device))
    state = env.make_state(visual, proprio, actions, visual[:, -1], proprio[:, -1])
    return env, state, cfg


def checkpoint_states(args, generator, device):
    from dinowm_rl.config import validate_config
    from dinowm_rl.data.dataset import TrajectoryDataset
    from dinowm_rl.data.normalization import Normalizer
    from dinowm_rl.data.windows import FrameskipWindows
    from dinowm_rl.pipeline import build_encoder, load_world_model, make_eval_env, normalized_action_bounds, open_latents

    model, payload = load_world_model(args.checkpoint, device=device)
    tree = dict(payload["config"])  # asdict(RunConfig): fold the groups' options back in
    for group in ("env", "encoder", "model"):
        tree[group] = {**tree[group], **tree.pop(f"{group}_options", {})}
    cfg = validate_config(tree)
    wm_cfg = model.config
    action_norm, proprio_norm = (Normalizer.from_dict(payload["normalizers"][k]) for k in ("action", "proprio"))
    real_env = make_eval_env(cfg)
    low, high = normalized_action_bounds(real_env, cfg.env.frameskip, action_norm)
    real_env.close()
    env = DinoWMEnv(model, low, high, alpha=cfg.env.alpha, precision=args.precision, device=device)
    dataset = TrajectoryDataset(cfg.data.dir)
    latents = open_latents(cfg, dataset, build_encoder(cfg))
    h, fs = wm_cfg.history, cfg.env.frameskip
    windows = FrameskipWindows(dataset.episode_starts, dataset.episode_len, torch.arange(len(dataset.episode_starts)),
                               history=h - 1, frameskip=fs)
    starts = windows.starts[torch.randperm(len(windows.starts), generator=generator)[: args.states]]
    frame_rows = windows.frame_rows(starts)  # (S, H)
    action_rows = windows.action_rows(starts)  # (S, H-1, fs)
    visual = latents[frame_rows].float()  # (S, H, P, E)
    proprio = proprio_norm.normalize(dataset.proprio[frame_rows].float())
    actions = action_norm.normalize(dataset.actions[action_rows].float()).flatten(-2)
    visual, proprio, actions = visual.to(device), proprio.to(device), actions.to(device)
    state = env.make_state(visual, proprio, actions, visual[:, -1], proprio[:, -1])
    return env, state, wm_cfg


def run_one(env, state, name, options, seed, top_k, device, count=True):
    """One planner at one budget: FLOPs (a counted warm-up plan, unless ``count=False``), then
    one timed plan and its final cost."""
    planner = make_planner(name, env, options)

    def plan():
        if hasattr(planner, "reset"):
            planner.reset()
        torch.manual_seed(seed)
        with torch.no_grad(), LastRollout(env) as record:
            planner(state)
        return planner.last_plan if hasattr(planner, "last_plan") else record.cem_plan(top_k)

    flops = count_flops(plan) if count else None  # also warms the allocator up
    t = time.perf_counter()
    plan_actions = plan()
    if device.type == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - t
    cost = final_cost(env, state, plan_actions)
    return {"planner": name, "iterations": options.get("optim_steps"), "seconds": round(seconds, 4),
            "flops": flops, "final_cost": float(cost.mean()), "final_cost_per_state": [round(float(c), 6) for c in cost]}


def build_parser():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="a trained last.pt (default: random-weight model)")
    p.add_argument("--planners", default="cem,icem,mppi,gd", help="comma-separated registered planners")
    p.add_argument("--budgets", default="1,2,4,8", help="comma-separated iteration budgets (optim_steps)")
    p.add_argument("--states", type=int, default=4, help="planning states (planned together as one batch)")
    p.add_argument("--samples", type=int, default=64, help="candidates per iteration")
    p.add_argument("--gd-restarts", type=int, default=8, help="restarts of gd (its default)")
    p.add_argument("--option", action="append", default=[], metavar="PLANNER.KEY=VALUE",
                   help="extra option (JSON value) of one planner, e.g. --option mppi.temperature_scale=spread; "
                        "repeatable (the CEM anchor takes none)")
    p.add_argument("--top-k", type=int, default=None, help="default: samples // 10, at least 2")
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--anchor-iterations", type=int, default=2, help="CEM iterations of the anchor target")
    p.add_argument("--no-anchor-after", dest="anchor_after", action="store_false",
                   help="do not time the anchor again after the sweep (its seconds are then the first timing's)")
    p.add_argument("--emb-dim", type=int, default=384)
    p.add_argument("--num-patches", type=int, default=DEFAULTS["num_patches"], help="anchor: 64")
    p.add_argument("--history", type=int, default=3)
    p.add_argument("--depth", type=int, default=DEFAULTS["depth"], help="anchor: 6")
    p.add_argument("--heads", type=int, default=DEFAULTS["heads"], help="anchor: 16")
    p.add_argument("--dim-head", type=int, default=DEFAULTS["dim_head"])
    p.add_argument("--mlp-dim", type=int, default=DEFAULTS["mlp_dim"], help="anchor: 2048")
    p.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu or cuda[:N] (weights, states and goals are drawn on the CPU)")
    return p


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    planners = [n.strip() for n in args.planners.split(",") if n.strip()]
    extra = {}
    for text in args.option:
        key, value = parse_option(text)
        name, dot, field = key.partition(".")
        if not dot or not field or name not in planners:
            sys.exit(f"plan_quality: --option {text!r} must read PLANNER.KEY=VALUE with PLANNER one of --planners "
                     f"({', '.join(planners)})")
        extra.setdefault(name, {})[field] = value
    for name, opts in extra.items():  # a misspelt key or a bad value fails here, before any planning
        planner_config(name, planner_options(name, args.samples, 1, args.horizon, args.top_k, opts))

    device = torch.device(args.device)
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    env, state, cfg = (checkpoint_states if args.checkpoint else random_states)(args, generator, device)
    state, known = with_reachable_goals(env, state, args.horizon, generator)
    top_k = args.top_k or max(2, args.samples // 10)
    budgets = sorted({int(b) for b in args.budgets.split(",")})

    def options(name, iterations, anchor=False):
        samples = args.gd_restarts if name == "gd" else args.samples
        return planner_options(name, samples, iterations, args.horizon, args.top_k, None if anchor else extra.get(name))

    anchor = run_one(env, state, "cem", options("cem", args.anchor_iterations, anchor=True), args.seed, top_k, device)
    print(json.dumps({"anchor": anchor}), flush=True)
    runs, summary = [], {}
    for name in planners:
        rows = []
        for b in budgets:
            row = anchor if name == "cem" and b == args.anchor_iterations and "cem" not in extra else \
                run_one(env, state, name, options(name, b), args.seed, top_k, device)
            rows.append(row)
            print(json.dumps(row), flush=True)
        runs += rows
    anchor_seconds = [anchor["seconds"]]
    if args.anchor_after:
        # the anchor timed again after the sweep: a machine whose speed drifts during the run
        # (up to 2x here) then moves the anchor's seconds as it moved the planners'
        again = run_one(env, state, "cem", options("cem", args.anchor_iterations, anchor=True), args.seed, top_k,
                        device, count=False)
        print(json.dumps({"anchor_after": again}), flush=True)
        anchor_seconds.append(again["seconds"])
    anchor_time = sum(anchor_seconds) / len(anchor_seconds)
    for name in planners:
        rows = [r for r in runs if r["planner"] == name]
        match = next((r for r in rows if r["final_cost"] <= anchor["final_cost"]), None)
        summary[name] = {
            "seconds_to_match_cem": match["seconds"] if match else None,
            "flops_to_match_cem": match["flops"] if match else None,
            "iterations_to_match_cem": match["iterations"] if match else None,
            # the anchor's seconds: the mean of its timings before and after the sweep
            "speedup_at_equal_cost": round(anchor_time / match["seconds"], 3) if match else None,
            "flops_speedup_at_equal_cost": round(anchor["flops"] / match["flops"], 3) if match else None,
            "best_final_cost": min(r["final_cost"] for r in rows),
        }
    defaults = not args.checkpoint and all(getattr(args, k) == v for k, v in DEFAULTS.items())
    result = {
        "config": {**vars(args), "top_k": top_k, "planner_options": extra, "model": cfg.to_dict(), "cpu_feasible_default": defaults,
                   "anchor_predictor": (cfg.num_patches, cfg.depth, cfg.heads, cfg.dim_head, cfg.mlp_dim) == (64, 6, 16, 64, 2048),
                   "states_source": "checkpoint" if args.checkpoint else "random-weight model, random start latents",
                   "goals": "reached by known action sequences through the model (a zero-cost plan exists)",
                   "final_cost": "mean over states of the plan's final latent goal distance, rolled out in fp32",
                   "malloc_tuned": malloc_tuned(), "threads": torch.get_num_threads(), "torch": torch.__version__,
                   "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None},
        "initial_cost": float(state["goal_distance"].mean()),
        "known_sequence_cost": float(final_cost(env, state, known).mean()),
        "cem_anchor": {**{k: anchor[k] for k in ("iterations", "seconds", "flops", "final_cost")},
                       "seconds_before_after": anchor_seconds, "seconds_mean": round(anchor_time, 4)},
        "planners": summary,
        "runs": [{k: r[k] for k in ("planner", "iterations", "seconds", "flops", "final_cost")} for r in runs],
    }
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
