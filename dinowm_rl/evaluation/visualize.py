"""Pictures of a run: the planned episodes beside their goals, and the training curves."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _label_strip(width: int, text: str, height: int = 14) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (width, height), (30, 30, 30))
    ImageDraw.Draw(img).text((2, 1), text, fill=(255, 255, 255))
    return np.asarray(img)


def write_episode_video(path: Path, episodes: list[list[np.ndarray]], goals: list[np.ndarray],
                        labels: list[str], fps: int = 10) -> Path:
    """GIF (or MP4 by suffix): one row per episode, ``[agent | goal]``, time along frames.

    Args:
        episodes: ``[episode][t]`` frames ``(S, S, 3)`` uint8 (padded with the last frame).
        goals: one goal image per episode; labels: a caption per row (e.g. success flag).
    """
    import imageio.v2 as imageio

    path = Path(path)
    n_t = max(len(f) for f in episodes)
    scale = max(1, -(-128 // goals[0].shape[0]))  # small CPU-preset frames are enlarged to >= 128 px

    def enlarge(img: np.ndarray) -> np.ndarray:
        return img.repeat(scale, axis=0).repeat(scale, axis=1) if scale > 1 else img

    rows_per_t = []
    for t in range(n_t):
        rows = []
        for frames, goal, label in zip(episodes, goals, labels):
            frame = enlarge(frames[min(t, len(frames) - 1)])
            pair = np.concatenate([frame, np.full((frame.shape[0], 4, 3), 255, np.uint8), enlarge(goal)], axis=1)
            rows.append(np.concatenate([_label_strip(pair.shape[1], f"{label} step {t} | goal"), pair], axis=0))
        rows_per_t.append(np.concatenate(rows, axis=0))
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    if path.suffix == ".gif":
        imageio.mimsave(tmp, rows_per_t, duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(tmp, rows_per_t, fps=fps)
    os.replace(tmp, path)
    return path


def plot_losses(path: Path, history: list[dict], steps: list[list[float]]) -> Path:
    """PNG with per-step training loss and per-epoch train/validation loss (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    if steps:
        s = np.asarray(steps)
        axes[0].plot(s[:, 0], s[:, 1], lw=0.6, alpha=0.5, label="step")
        k = max(1, len(s) // 50)
        if len(s) >= k:
            smooth = np.convolve(s[:, 1], np.ones(k) / k, mode="valid")
            axes[0].plot(s[k - 1 :, 0], smooth, lw=1.5, label=f"mean of {k}")
    axes[0].set(xlabel="step", ylabel="train loss (MSE)", yscale="log", title="training")
    axes[0].legend()
    if history:
        ep = [h["epoch"] for h in history]
        axes[1].plot(ep, [h["train_loss"] for h in history], "o-", label="train")
        axes[1].plot(ep, [h.get("val_loss", np.nan) for h in history], "s-", label="validation")
    axes[1].set(xlabel="epoch", ylabel="loss (MSE)", yscale="log", title="per epoch")
    axes[1].legend()
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path
