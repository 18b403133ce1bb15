"""Parameters and training samples/s of every registered world model at a preset's sizes.

Each model is built exactly as the main recipe builds it for ``env`` at ``preset`` (its
``model/<name>.yaml`` plus ``model_preset/<name>_<preset>.yaml``), then trained for ``--steps``
AdamW steps (after one warm-up step) on random windows of the shape its batches have: cached
latents ``(B, H+1, P, E)`` for ``dinowm`` (the encoder's patch grid at the preset's resolution,
so the frozen encoder's cost is not included: it ran once, in the encode stage), frames
``(B, H+1, S, S, 3)`` for the pixel models (their own encoders are in the step). Prints one JSON
line per model and one JSON object on its last line, ``{name: {"params", "samples_per_s",
"seconds_per_step", ...}}``.

    python benchmarks/model_speed.py                          # dinowm, tdmpc2, iris at quick on pusht
    python benchmarks/model_speed.py --models dinowm,iris --preset paper --batch 8 --steps 2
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
from tensordict import TensorDict  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
from encoder_ablation import compose_config  # noqa: E402

from dinowm_rl import pipeline  # noqa: E402
from dinowm_rl.config import validate_config  # noqa: E402
from dinowm_rl.envs import make_env  # noqa: E402
from dinowm_rl.models.registry import MODELS, ModelDims  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--models", default=",".join(MODELS.names()), help="comma-separated MODELS names")
    p.add_argument("--env", default="pusht")
    p.add_argument("--preset", default="quick")
    p.add_argument("--batch", type=int, default=32, help="windows per step")
    p.add_argument("--steps", type=int, default=5, help="timed steps (after one warm-up step)")
    p.add_argument("--threads", type=int, default=0, help="CPU threads (0: torch's default)")
    p.add_argument("--override", action="append", default=[], help="extra Hydra override for every model")
    return p


def random_batch(entry, dims: ModelDims, history: int, batch: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    shape = (batch, history + 1, *dims.frame_shape)
    frames = (torch.randn(shape, generator=g) if entry.inputs == "latents"
              else torch.randint(0, 256, shape, dtype=torch.uint8, generator=g))
    return TensorDict({"frames": frames, "proprio": torch.randn(batch, history + 1, dims.proprio_dim, generator=g),
                       "action": torch.randn(batch, history, dims.action_dim, generator=g)}, batch_size=[batch])


def measure(name: str, args) -> dict:
    cfg = validate_config(compose_config([f"model={name}", f"env={args.env}", f"preset={args.preset}",
                                          *args.override]))
    entry = MODELS.get(name)
    env = make_env(cfg.env.name, render_size=cfg.env.render_size, seed=0)
    action_dim = cfg.env.frameskip * int(env.action_spec.shape[-1])
    proprio_dim = int(env.observation_spec["proprio"].shape[-1])
    if entry.inputs == "latents":
        encoder = pipeline.build_encoder(cfg, "cpu")
        frame_shape = (encoder.num_patches, encoder.emb_dim)
    else:
        frame_shape = (cfg.env.render_size, cfg.env.render_size, 3)
    dims = ModelDims(frame_shape=frame_shape, action_dim=action_dim, proprio_dim=proprio_dim)
    torch.manual_seed(0)
    model = entry.build(pipeline.model_options(cfg), dims, cfg.model.history).train()
    optimizer = torch.optim.AdamW(entry.param_groups(model, cfg.train), weight_decay=cfg.train.weight_decay)
    batch = random_batch(entry, dims, cfg.model.history, args.batch)

    def step():
        loss = entry.loss(model, batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step()
    t = time.perf_counter()
    for _ in range(args.steps):
        step()
    seconds = (time.perf_counter() - t) / args.steps
    return {"model": name, "inputs": entry.inputs, "frame_shape": list(frame_shape), "history": cfg.model.history,
            "params": sum(p.numel() for p in model.parameters()), "batch": args.batch,
            "seconds_per_step": seconds, "samples_per_s": args.batch / seconds,
            "includes_encoder": entry.inputs != "latents"}


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    out = {}
    for name in [m for m in args.models.split(",") if m]:
        out[name] = measure(name, args)
        print(json.dumps(out[name]))
    summary = {"env": args.env, "preset": args.preset, "threads": torch.get_num_threads(), "models": out}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
