"""Training samples/s: our step (cached latents, no decoder) against a reference-style step.

DINO-WM's reference training loop encodes every frame of every window with the frozen encoder
in each step and trains its image decoder in the same step. Ours reads the frames' latents
from the on-disk cache (encoded once) and trains the decoder, when asked for, afterwards on
detached latents. This script times both on random data at the same model size:

* **ours**: a batch of cached latents ``(B, H+1, P, E)`` -> the world model's teacher-forced
  loss -> backward -> AdamW step (what ``Trainer`` does per step, with ``train.precision``);
  with ``--no-cache`` the step first encodes the window's frames (no grad), as training with
  ``encoder.cache=false`` (the paper preset's choice) does;
* **reference style** (``--reference-decoder authors``, the default): what the authors' training
  step computes, at the same model size: the same batch as uint8 frames ``(B, H+1, S, S, 3)`` ->
  frozen encoder forward (no grad) -> the same loss with explicit masked attention
  (``reference_style.reference_predictor``) -> the reference's image decoder
  (``reference_style.AuthorsStyleDecoder``: 384 channels, 4 residual blocks, 16x upsampling)
  reconstructing the ``H + 1`` observed frames from their latents, back-propagated with the
  predictor's loss in one step, and the ``H`` predicted frames from the (detached) predictions,
  forward only (the reference computes that reconstruction loss every step but leaves it out of
  the loss it back-propagates). Frames whose side is not 16x the patch grid's are resized to the
  decoder's output for its loss;
* ``--reference-decoder ours``: the step this benchmark timed before (our small
  :class:`~dinowm_rl.models.decoder.TransposedConvDecoder` of ``--decoder-channels`` on the
  observed frames only); ``--reference-attention fused`` keeps our fused attention in the
  reference step. Together they reproduce the earlier figures of docs/scale.md.

The two steps alternate (one of each per round, ``--steps`` rounds after a warm-up step of each)
and each figure is the median of its rounds, so a change of machine load hits both alike.
Prints one JSON object on its last line with ``samples_per_s``, ``reference_samples_per_s``,
``speedup_vs_reference``, ``peak_memory_bytes`` (ours: ru_maxrss on CPU read before the reference
runs, torch.cuda.max_memory_allocated on CUDA) and ``reference_peak_memory_bytes``, the FLOPs of a
training sample (``flops_per_sample``, ``reference_flops_per_sample``, their ratio, and the
reference's split into encoder, predictor and decoder; ``torch.utils.flop_counter``'s count of
matmuls, convolutions and attention, forward and backward; null with ``--compile``); with
``--with-decoder`` also ``joint_samples_per_s`` and ``joint_decoder_cost`` (the extra time of our
step with ``decoder.joint=true``, as a fraction). The default
is the paper's size (224 px frames, encoder input 196 px = 196 patches, depth 6, 16 heads x 64,
MLP 2048, H = 3); ``--size quick`` is the quick preset's (64 px frames, ResNet-18 at 64 px = one
token of 512, depth 2); ``--size quick_dinov2`` the earlier quick preset's (84 px = 36 DINOv2 patches).

    python benchmarks/train_speed.py                         # paper size, CPU, fp32
    python benchmarks/train_speed.py --size quick --steps 20
    python benchmarks/train_speed.py --device cuda --precision bf16 --batch 32 --steps 50
    python benchmarks/train_speed.py --device cuda --precision bf16 --compile   # torch.compile'd predictor
"""
from __future__ import annotations

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # plan_speed.py, also when imported by tests

from dinowm_rl import DinoWorldModel, WorldModelConfig  # noqa: E402
from dinowm_rl.encoders import make_encoder  # noqa: E402
from dinowm_rl.models.decoder import TransposedConvDecoder, to_unit  # noqa: E402
from dinowm_rl.pipeline import compile_model  # noqa: E402
from dinowm_rl.runtime import malloc_tuned  # noqa: E402
from plan_speed import peak_memory_bytes, sync  # noqa: E402
from reference_style import AuthorsStyleDecoder, reference_predictor  # noqa: E402

from dinowm_rl.evaluation.flops import count_flops  # noqa: E402

#: model and frame sizes of the two presets (the paper's: REFERENCE.md section 4; quick: preset/quick.yaml)
SIZES = {
    "paper": {"encoder": "dinov2_vits14", "resolution": 196, "frame": 224, "depth": 6, "heads": 16, "dim_head": 64,
              "mlp_dim": 2048, "history": 3},
    "quick": {"encoder": "resnet18", "resolution": 64, "frame": 64, "depth": 2, "heads": 4, "dim_head": 32,
              "mlp_dim": 256, "history": 3},
    # the quick preset before it moved to ResNet-18 (docs/evaluation.md section 7c): 36 DINOv2 patches
    "quick_dinov2": {"encoder": "dinov2_vits14", "resolution": 84, "frame": 64, "depth": 2, "heads": 4, "dim_head": 32,
                     "mlp_dim": 256, "history": 3},
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--size", choices=sorted(SIZES), default="paper")
    p.add_argument("--encoder", help="registered encoder name (default: the size's)")
    p.add_argument("--resolution", type=int, help="encoder input side (default: the size's)")
    p.add_argument("--frame", type=int, help="rendered frame side the decoder reconstructs (default: the size's)")
    for name in ("depth", "heads", "dim-head", "mlp-dim", "history"):
        p.add_argument(f"--{name}", type=int, help="predictor option (default: the size's)")
    p.add_argument("--batch", type=int, default=8, help="windows per step")
    p.add_argument("--steps", type=int, default=3, help="timed steps of each, alternating (after one warm-up step each)")
    p.add_argument("--precision", choices=("fp32", "bf16"), default="fp32", help="autocast of both steps' forward")
    p.add_argument("--reference-decoder", choices=("authors", "ours"), default="authors",
                   help="the reference step's decoder: the authors' (AuthorsStyleDecoder on observed and predicted "
                        "frames) or our TransposedConvDecoder on the observed frames (the earlier benchmark)")
    p.add_argument("--reference-attention", choices=("explicit", "fused"), default="explicit",
                   help="the reference step's attention: explicit masked scores, as the authors', or our fused kernel")
    p.add_argument("--decoder-channels", type=int, default=64, help="our TransposedConvDecoder's width")
    p.add_argument("--device", default="cpu")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the predictor as train.compile=true does (every variant uses it; the warm-up "
                        "step compiles, untimed)")
    p.add_argument("--threads", type=int, default=0, help="CPU threads (0: torch's default)")
    p.add_argument("--no-reference", action="store_true", help="time our step only")
    p.add_argument("--no-cache", action="store_true",
                   help="our step encodes its windows' frames itself, as encoder.cache=false (the paper preset's "
                        "choice) trains; by default it reads cached latents")
    p.add_argument("--with-decoder", action="store_true",
                   help="also time our step with the decoder trained in it (decoder.joint=true): joint_samples_per_s")
    return p


def resolved(args) -> dict:
    size = dict(SIZES[args.size])
    for key in ("encoder", "resolution", "frame", "depth", "heads", "dim_head", "mlp_dim", "history"):
        if getattr(args, key) is not None:
            size[key] = getattr(args, key)
    return size


def timed_step(step, device) -> float:
    sync(device)
    t = time.perf_counter()
    step()
    sync(device)
    return time.perf_counter() - t


def median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else (ordered[mid - 1] + ordered[mid]) / 2


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    size = resolved(args)
    torch.manual_seed(0)
    encoder = make_encoder(size["encoder"], resolution=size["resolution"], weights="random").to(device).eval()
    h, b, p, e = size["history"], args.batch, encoder.num_patches, encoder.emb_dim
    cfg = WorldModelConfig(emb_dim=e, num_patches=p, history=h, action_dim=10, proprio_dim=4, depth=size["depth"],
                           heads=size["heads"], dim_head=size["dim_head"], mlp_dim=size["mlp_dim"])
    model = DinoWorldModel(cfg).to(device).train()
    if args.compile:
        compile_model(model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=5e-5)
    autocast = lambda: torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.precision == "bf16")  # noqa: E731
    latents = torch.randn(b, h + 1, p, e, device=device)
    proprio = torch.randn(b, h + 1, 4, device=device)
    action = torch.randn(b, h + 1, 10, device=device)

    frames = torch.randint(0, 256, (b, h + 1, size["frame"], size["frame"], 3), dtype=torch.uint8, device=device)

    def encode():
        with torch.no_grad():  # the frozen encoder on every frame of every window
            return encoder(frames.flatten(0, 1)).view(b, h + 1, p, e)

    def ours():
        with autocast():
            loss = model.loss(encode() if args.no_cache else latents, proprio, action)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    counting = not args.compile  # the FLOP counter's dispatch mode and torch.compile do not mix
    if counting:
        flops = count_flops(ours)  # the warm-up step, counted
    else:
        ours()  # warm-up (compiles)
    ours_times = []
    result = {
        "size": args.size, **size, "patches": p, "batch": b, "steps": args.steps, "precision": args.precision,
        "compile": args.compile, "cached_latents": not args.no_cache,
        "device": str(device), "threads": torch.get_num_threads(), "torch": torch.__version__,
        "processor": platform.processor(), "malloc_tuned": malloc_tuned(),
        "peak_memory_bytes": peak_memory_bytes(device),
        "flops_per_sample": flops / b if counting else None,
        "reference_decoder": None if args.no_reference else args.reference_decoder,
        "reference_attention": None if args.no_reference else args.reference_attention,
    }
    reference_times, joint_times = [], []
    if args.with_decoder:  # decoder.joint=true: the decoder trained in our step, on cached latents
        from tensordict import TensorDict

        from dinowm_rl.models.decoder import JointDecoderLoss
        from dinowm_rl.models.dinowm import DINOWM

        joint_decoder = TransposedConvDecoder(p, e, size["frame"], args.decoder_channels).to(device).train()
        joint_loss = JointDecoderLoss(DINOWM, model, joint_decoder, into_predictor=False)
        joint_optimizer = torch.optim.AdamW([*model.parameters(), *joint_decoder.parameters()], lr=5e-5)
        pixels = torch.randint(0, 256, (b, h + 1, size["frame"], size["frame"], 3), dtype=torch.uint8, device=device)
        batch = TensorDict({"frames": latents, "proprio": proprio, "action": action[:, :h], "pixels": pixels},
                           batch_size=[b])

        def joint():
            with autocast():
                loss = joint_loss(batch)["loss"]
            joint_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            joint_optimizer.step()

        joint()  # warm-up
    if not args.no_reference:
        authors = args.reference_decoder == "authors"
        if authors:
            decoder = AuthorsStyleDecoder(e).to(device).train()
            side = AuthorsStyleDecoder.upsampling * math.isqrt(p)
        else:
            decoder = TransposedConvDecoder(p, e, size["frame"], args.decoder_channels).to(device).train()
        ref_optimizer = torch.optim.AdamW([*model.parameters(), *decoder.parameters()], lr=5e-5)
        explicit = args.reference_attention == "explicit"
        attention = lambda: reference_predictor(model) if explicit else contextlib.nullcontext()  # noqa: E731
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)

        def reconstruction_loss(latents, images):
            """The authors' decoder's MSE on ``latents`` (B, T, P, E) against uint8 ``images`` (B, T, S, S, 3)."""
            target = to_unit(images.flatten(0, 1)).permute(0, 3, 1, 2) * 2 - 1  # the reference's [-1, 1]
            if target.shape[-1] != side:
                target = F.interpolate(target, size=(side, side), mode="bilinear", align_corners=False)
            return torch.mean((decoder(latents.flatten(0, 1)).float() - target) ** 2)

        def decoder_loss(z, prediction):
            """The decoder's loss that is back-propagated; the authors' predicted-frame reconstruction
            (frames 2..H+1 from the detached predictions) runs too, forward only, as the reference's does."""
            if not authors:  # our decoder, on the observed frames
                return torch.mean((decoder(z.flatten(0, 1)).float() - to_unit(frames.flatten(0, 1))) ** 2)
            # logged, not back-propagated, by the reference; its graph is freed here at once (the reference
            # keeps it to the end of its step), so reference_peak_memory_bytes is a lower bound on the reference's
            reconstruction_loss(prediction.detach(), frames[:, 1:])
            return reconstruction_loss(z, frames)

        def reference():
            with autocast():
                z = encode()
                with attention():
                    out = model.loss(z, proprio, action, return_prediction=True)
                loss = out["loss"] + decoder_loss(z, out["prediction"])
            ref_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            ref_optimizer.step()

        if counting:  # the reference's FLOPs, and its encoder's and decoder's shares
            encoded = []
            prediction = torch.randn(b, h, p, e, device=device)
            with autocast():
                parts = {"encoder": count_flops(lambda: encoded.append(encode()))}
                parts["decoder"] = count_flops(lambda: decoder_loss(encoded[0], prediction).backward())
            ref_flops = count_flops(reference)  # the warm-up step, counted
            parts["predictor"] = ref_flops - parts["encoder"] - parts["decoder"]
            result.update({"reference_flops_per_sample": ref_flops / b,
                           "flops_ratio_reference_over_ours": ref_flops / flops,
                           "reference_flops_split": {k: v / ref_flops for k, v in parts.items()}})
        else:
            reference()  # warm-up
        result["reference_peak_memory_bytes"] = peak_memory_bytes(device)
    # alternate the variants, one step each per round, so that a change of load hits all alike
    for _ in range(args.steps):
        ours_times.append(timed_step(ours, device))
        if args.with_decoder:
            joint_times.append(timed_step(joint, device))
        if not args.no_reference:
            reference_times.append(timed_step(reference, device))
    seconds = median(ours_times)
    result.update({"seconds_per_step": seconds, "samples_per_s": b / seconds, "step_seconds": ours_times})
    if joint_times:
        joint_seconds = median(joint_times)
        result.update({"joint_seconds_per_step": joint_seconds, "joint_samples_per_s": b / joint_seconds,
                       "joint_decoder_cost": joint_seconds / seconds - 1.0})
    if reference_times:
        ref_seconds = median(reference_times)
        result.update({"reference_seconds_per_step": ref_seconds, "reference_samples_per_s": b / ref_seconds,
                       "speedup_vs_reference": ref_seconds / seconds, "reference_step_seconds": reference_times})
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
