"""Frames per second of every registered encoder at its default resolution, random weights.

Prints one JSON line per encoder and device as it goes, and one JSON object on its last line:
``{"cpu": {name: {...}}, "cuda": {...}, ...}`` where each entry gives ``frames_per_s``, the
resolution, tokens ``N`` x width ``E`` and the parameter count. Frames are uint8 at the
encoder's own resolution (no resize), encoded in batches of ``--batch`` after one warm-up batch;
weights are random (``encoder.weights=random``: speed does not depend on them). CPU runs use
``--threads`` threads (2: the CI machines); CUDA runs when a GPU is visible (fp32 and, with
``--bf16``, also bf16 autocast).

    python benchmarks/encode_speed.py                                  # every encoder, CPU (+ CUDA)
    python benchmarks/encode_speed.py --encoders dinov2_vits14,resnet18,r3m --frames 64
    python benchmarks/encode_speed.py --encoders timm:vit_small_patch16_224 --devices cpu
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import torch

from dinowm_rl.encoders import ENCODERS, make_encoder
from dinowm_rl.encoders.registry import MODEL_SLOT

#: the model a bare ``timm:<model>`` entry is measured with
TIMM_EXAMPLE = "timm:vit_small_patch16_224"


def default_encoders() -> list[str]:
    return [TIMM_EXAMPLE if name.endswith(MODEL_SLOT) else name for name in ENCODERS.names()]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--encoders", default=",".join(default_encoders()), help="comma-separated names (default: all)")
    p.add_argument("--frames", type=int, default=16, help="frames timed per encoder and device")
    p.add_argument("--batch", type=int, default=8, help="frames per forward")
    p.add_argument("--threads", type=int, default=2, help="CPU threads (torch.set_num_threads)")
    p.add_argument("--devices", default="auto", help="cpu, cuda, or auto (cpu, plus cuda when visible)")
    p.add_argument("--resolution", type=int, default=None, help="override every encoder's default resolution")
    p.add_argument("--bf16", action="store_true", help="on CUDA, also time bf16 autocast")
    return p


def frames_per_second(encoder, device: torch.device, frames: int, batch: int, bf16: bool = False) -> float:
    r = encoder.info.resolution
    x = torch.randint(0, 256, (batch, r, r, 3), dtype=torch.uint8, device=device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
        encoder(x)  # warm-up: allocator, kernels
        sync()
        done, start = 0, time.perf_counter()
        while done < frames:
            encoder(x[: min(batch, frames - done)])
            done += min(batch, frames - done)
        sync()
    return frames / (time.perf_counter() - start)


def measure(name: str, device: torch.device, args) -> dict:
    encoder = make_encoder(name, resolution=args.resolution, weights="random").to(device)
    info = encoder.info
    row = {"encoder": name, "device": str(device), "resolution": info.resolution, "tokens": info.num_patches,
           "emb_dim": info.emb_dim, "feature": info.feature,
           "params": sum(p.numel() for p in encoder.parameters()),
           "frames_per_s": frames_per_second(encoder, device, args.frames, args.batch)}
    if args.bf16 and device.type == "cuda":
        row["frames_per_s_bf16"] = frames_per_second(encoder, device, args.frames, args.batch, bf16=True)
    del encoder
    if device.type == "cuda":
        torch.cuda.empty_cache()
    return row


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    names = [n.strip() for n in args.encoders.split(",") if n.strip()]
    devices = ["cpu", "cuda"] if args.devices == "auto" else [d.strip() for d in args.devices.split(",")]
    devices = [d for d in devices if d != "cuda" or torch.cuda.is_available()]
    result: dict = {"threads": args.threads, "frames": args.frames, "batch": args.batch, "weights": "random",
                    "torch": torch.__version__, "processor": platform.processor() or platform.machine()}
    if torch.cuda.is_available():
        result["gpu"] = torch.cuda.get_device_name()
    for d in devices:
        per_device = {}
        for name in names:
            row = measure(name, torch.device(d), args)
            print(json.dumps(row), flush=True)
            per_device[name] = {k: v for k, v in row.items() if k not in ("encoder", "device")}
        result[d] = per_device
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
