"""Frame-causal attention: one masked call against frame by frame, per patch count.

The predictor's attention is block lower-triangular over frames. ``CausalFramePredictor`` computes
it frame by frame (``dinowm_rl.models.predictor.frame_causal_attention``: no mask, no masked
blocks) for frames of at least ``FRAMEWISE_MIN_PATCHES`` patches, and with one masked call below.
This script times both on the same inputs, in inference (the planners' forward) and in training
(forward and backward, dropout 0.1 on the attention weights), for a range of patches per frame at
a fixed number of tokens per call, and checks that they agree. Prints one line per size, then one
JSON object on the last line.

``--backward`` adds, per size, bf16 forward + backward without dropout (GD planning's case, and
bf16 training's without dropout) in the predictor's form (frame by frame from
``FRAMEWISE_MIN_PATCHES``, else one masked call): torch's fused kernel against the library's
``attention``, which on CPU takes the explicit form with an fp32 softmax for bf16 inputs that
need gradients (``dinowm_rl.models.dropout.attention``), with the largest gradient difference.

    python benchmarks/attention_speed.py
    python benchmarks/attention_speed.py --backward --patches 16,64,196
    python benchmarks/attention_speed.py --patches 1,16,196 --tokens 4704 --device cuda
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))  # train_speed.py, also when imported by tests

from dinowm_rl.models.dropout import attention  # noqa: E402
from dinowm_rl.models.predictor import (FRAMEWISE_MIN_PATCHES, frame_causal_attention, frame_causal_mask,  # noqa: E402
                                        framewise_patches, predictor_attention)
from train_speed import median, timed_step  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--patches", default="1,4,16,36,64,196", help="patches per frame, comma-separated")
    p.add_argument("--frames", type=int, default=3, help="frames per window (the history H)")
    p.add_argument("--heads", type=int, default=16)
    p.add_argument("--dim-head", type=int, default=64)
    p.add_argument("--tokens", type=int, default=4704, help="batch x frames x patches of each call (about constant)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls of each (after one warm-up); the median")
    p.add_argument("--backward", action="store_true",
                   help="also time bf16 forward + backward without dropout: torch's fused kernel against ours")
    p.add_argument("--device", default="cpu")
    return p


def fused(q, k, v, mask, p=0.0, training=False):
    """torch's fused kernel, whatever the inputs (no dropout)."""
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


def backward_row(q, k, v, patches: int, mask: torch.Tensor, repeats: int, device: torch.device) -> dict:
    """bf16 forward + backward of the predictor's form (``predictor_attention``, frame by frame
    where ``framewise_patches`` says so), torch's fused kernel against ours."""
    inputs = [t.to(torch.bfloat16).requires_grad_() for t in (q, k, v)]
    grad_out = torch.randn_like(inputs[0])
    grads = {}

    def step(kernel, name):
        def run():
            out = predictor_attention(*inputs, mask, framewise_patches(patches), kernel=kernel)
            grads[name] = torch.autograd.grad(out, inputs, grad_out)
        return run

    seconds = {name: median_seconds(step(kernel, name), repeats, device)
               for name, kernel in (("fused", fused), ("ours", attention))}
    diff = max((a.float() - b.float()).abs().max().item() for a, b in zip(grads["fused"], grads["ours"]))
    return {"backward_bf16_fused_s": seconds["fused"], "backward_bf16_ours_s": seconds["ours"],
            "backward_bf16_speedup": seconds["fused"] / seconds["ours"], "backward_bf16_max_grad_difference": diff}


def median_seconds(fn, repeats: int, device: torch.device) -> float:
    """The median of ``repeats`` timed calls of ``fn``, after one untimed call."""
    fn()
    return median([timed_step(fn, device) for _ in range(repeats)])


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    device = torch.device(args.device)
    torch.manual_seed(0)
    rows = []
    for patches in (int(x) for x in args.patches.split(",")):
        n = args.frames * patches
        batch = max(1, args.tokens // n)
        q, k, v = (torch.randn(batch, args.heads, n, args.dim_head, device=device) for _ in range(3))
        mask = frame_causal_mask(args.frames, patches, device=device)
        masked = lambda: attention(q, k, v, mask)  # noqa: E731
        framewise = lambda: frame_causal_attention(q, k, v, patches)  # noqa: E731
        with torch.no_grad():
            diff = (masked() - framewise()).abs().max().item()
            infer = (median_seconds(masked, args.repeats, device), median_seconds(framewise, args.repeats, device))
        qg, kg, vg = (t.clone().requires_grad_() for t in (q, k, v))

        def train(fn):
            return lambda: fn(qg, kg, vg).square().mean().backward()

        train_masked = train(lambda a, b, c: attention(a, b, c, mask, p=0.1, training=True))
        train_framewise = train(lambda a, b, c: frame_causal_attention(a, b, c, patches, p=0.1, training=True))
        trained = (median_seconds(train_masked, args.repeats, device),
                   median_seconds(train_framewise, args.repeats, device))
        row = {"patches": patches, "batch": batch, "inference_masked_s": infer[0], "inference_framewise_s": infer[1],
               "inference_speedup": infer[0] / infer[1], "training_masked_s": trained[0],
               "training_framewise_s": trained[1], "training_speedup": trained[0] / trained[1],
               "max_abs_difference": diff, "predictor_uses_framewise": patches >= FRAMEWISE_MIN_PATCHES}
        rows.append(row)
        print(f"patches {patches:4d} batch {batch:5d}: inference {infer[0] * 1e3:8.2f} ms masked, "
              f"{infer[1] * 1e3:8.2f} ms frame by frame ({row['inference_speedup']:.2f}x); training "
              f"{trained[0] * 1e3:8.2f} / {trained[1] * 1e3:8.2f} ms ({row['training_speedup']:.2f}x); "
              f"max |difference| {diff:.1e}", file=sys.stderr)
        if args.backward:
            row.update(backward_row(q, k, v, patches, mask, args.repeats, device))
            print(f"  bf16 forward + backward: fused {row['backward_bf16_fused_s'] * 1e3:8.2f} ms, ours "
                  f"{row['backward_bf16_ours_s'] * 1e3:8.2f} ms ({row['backward_bf16_speedup']:.2f}x); max |grad "
                  f"difference| {row['backward_bf16_max_grad_difference']:.1e}", file=sys.stderr)
    result = {"frames": args.frames, "heads": args.heads, "dim_head": args.dim_head, "tokens": args.tokens,
              "device": str(device), "threads": torch.get_num_threads(), "torch": torch.__version__,
              "framewise_min_patches": FRAMEWISE_MIN_PATCHES, "rows": rows}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
