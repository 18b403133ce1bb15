"""What the world model imagines: open-loop rollouts of validation trajectories.

From each trajectory's first frame, the model env is stepped with the trajectory's own action
tokens and never sees another observation. Per step ahead, the predicted frame latent is
compared with the encoded true frame (``latent_mse``) and with "nothing moves" (the first
latent, ``copy_start_mse``). With a decoder (``decoder=transposed_conv``), the imagined latents
are decoded, drawn under the true frames (``imagination.png``), and scored with SSIM and PSNR;
decoding the *true* latents gives the decoder's own ceiling on those metrics.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dinowm_rl.data import Normalizer
from dinowm_rl.models.decoder import image_metrics, to_unit

#: LPIPS needs pre-trained backbone weights that cannot be fetched offline; never a made-up number
LPIPS_STATUS = "not computed: LPIPS needs pre-trained VGG/AlexNet weights, unavailable offline"


@torch.no_grad()
def openloop_imagination(model_env, latents, dataset, episodes: torch.Tensor, action_norm: Normalizer,
                         proprio_norm: Normalizer, frameskip: int, steps: int, decoder=None) -> dict:
    """Roll ``episodes`` (trajectory indices) out open loop for ``steps`` tokens (see the module doc).

    Returns the per-step errors and, with ``decoder``, ``decoded`` (imagined frames ``(B, steps + 1,
    S, S, 3)``, the first one the decoded start), ``truth`` (the true frames) and image metrics.
    """
    starts = dataset.episode_starts[episodes]
    steps = min(steps, (dataset.episode_len - 1) // frameskip)
    rows = starts[:, None] + torch.arange(steps + 1) * frameskip  # (B, steps + 1) kept frames
    z = latents[rows].to(model_env.device)  # (B, steps + 1, P, E)
    proprio = proprio_norm.normalize(dataset.proprio[rows[:, 0]].float()).to(model_env.device)
    act_rows = starts[:, None, None] + torch.arange(steps)[:, None] * frameskip + torch.arange(frameskip)
    tokens = action_norm.normalize(dataset.actions[act_rows].float()).reshape(len(episodes), steps, -1)
    tokens = tokens.to(model_env.device)
    state = model_env.make_state(z[:, :1], proprio[:, None], tokens[:, :0], z[:, 0], proprio)  # goal unused
    predicted = []
    for t in range(steps):
        state = model_env.step(state.set("action", tokens[:, t]))["next"]
        predicted.append(model_env.latest_visual(state).float())
    pred = torch.stack(predicted, 1)  # (B, steps, P, E)
    out = {"steps_ahead": list(range(1, steps + 1)),
           "latent_mse": ((pred - z[:, 1:]) ** 2).mean(dim=(0, 2, 3)).tolist(),
           "copy_start_mse": ((z[:, :1] - z[:, 1:]) ** 2).mean(dim=(0, 2, 3)).tolist(),
           "n_trajectories": int(len(episodes))}
    if decoder is None:
        return out
    b = len(episodes)
    truth = to_unit(dataset.pixels[rows])  # (B, steps + 1, S, S, 3)
    decoded = decoder(torch.cat([z[:, :1], pred], 1).flatten(0, 1)).cpu().view(b, steps + 1, *truth.shape[2:])
    ceiling = decoder(z[:, 1:].flatten(0, 1)).cpu()
    per_step = [image_metrics(decoded[:, t], truth[:, t]) for t in range(1, steps + 1)]
    out.update({
        "decoded": decoded, "truth": truth,
        "image_metrics": {
            "ssim": float(np.mean([m["ssim"] for m in per_step])), "psnr": float(np.mean([m["psnr"] for m in per_step])),
            "lpips": None, "lpips_status": LPIPS_STATUS,
            "by_step": per_step,
            "decoder_ceiling": image_metrics(ceiling, truth[:, 1:].flatten(0, 1)),  # decoded true latents
        },
    })
    return out


def write_imagination_grid(path: Path, truth: torch.Tensor, decoded: torch.Tensor) -> None:
    """A PNG: for each trajectory, the true frames in one row and the decoded imagined frames
    under it (first column: the start frame and its decoding). Written atomically."""
    from PIL import Image

    from dinowm_rl.data.atomic import publish

    rows = []
    for t_row, d_row in zip(truth, decoded):
        rows.append(np.concatenate(list(t_row.numpy()), axis=1))
        rows.append(np.concatenate(list(d_row.numpy()), axis=1))
    grid = (np.clip(np.concatenate(rows, axis=0), 0, 1) * 255).astype(np.uint8)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    Image.fromarray(grid).save(tmp)
    publish(tmp, path)


def plot_latent_error(path: Path, result: dict) -> None:
    """Latent prediction error against steps ahead, beside "nothing moves" (a PNG, atomic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from dinowm_rl.data.atomic import publish

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(result["steps_ahead"], result["latent_mse"], "o-", label="model (open loop)")
    ax.plot(result["steps_ahead"], result["copy_start_mse"], "s--", label="nothing moves (start latent)")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("tokens ahead")
    ax.set_ylabel("latent MSE")
    ax.set_title(f"open-loop prediction error, {result['n_trajectories']} validation trajectories", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    publish(tmp, path)
