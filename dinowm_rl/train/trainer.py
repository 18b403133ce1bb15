"""Teacher-forced predictor training on cached latents, with per-epoch validation and resume.

Batches of windows are gathered straight from the latent cache (no image decoding, no encoder
forward); action tokens and proprio are normalised with statistics fitted on training episodes.
A checkpoint is written after every epoch and every ``checkpoint_every`` steps, so a crash loses
at most that much work; ``resume`` continues from ``last.pt`` with the same batch order.
"""
from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

from dinowm_rl.data.latent_cache import LatentCache
from dinowm_rl.data.normalization import Normalizer
from dinowm_rl.data.windows import FrameskipWindows
from dinowm_rl.models.world_model import DinoWorldModel
from dinowm_rl.train.checkpoint import LAST, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    epochs: int = 100
    batch_size: int = 32
    lr_predictor: float = 5e-5
    lr_embeddings: float = 5e-4  # action and proprio encoders
    weight_decay: float = 0.01
    grad_clip: float = 1.0  # 0 disables
    max_steps_per_epoch: int = 0  # 0 = every window once per epoch
    val_max_batches: int = 0  # 0 = the whole validation split
    checkpoint_every: int = 500  # steps; 0 = only at epoch ends
    seed: int = 0
    device: str = "cpu"


class WindowBatcher:
    """Turns window starts into model inputs ``(visual, proprio, action)`` on a device."""

    def __init__(self, windows: FrameskipWindows, latents: LatentCache, actions: torch.Tensor,
                 proprio: torch.Tensor, action_norm: Normalizer, proprio_norm: Normalizer, device):
        self.windows, self.latents, self.device = windows, latents, device
        self.actions = action_norm.normalize(actions.float())  # (N, a), in RAM: small
        self.proprio = proprio_norm.normalize(proprio.float())  # (N, p)

    def __call__(self, starts: torch.Tensor):
        frames = self.windows.frame_rows(starts)  # (B, H+1)
        visual = self.latents[frames]  # (B, H+1, P, E)
        proprio = self.proprio[frames]  # (B, H+1, p)
        action = self.actions[self.windows.action_rows(starts)].flatten(-2)  # (B, H, f*a)
        return visual.to(self.device), proprio.to(self.device), action.to(self.device)


class Trainer:
    """Fits a :class:`DinoWorldModel`; ``fit()`` returns the per-epoch log.

    Examples:
        >>> trainer = Trainer(model, train_batcher, val_batcher, TrainConfig(epochs=1), "ckpt", extra={})  # doctest: +SKIP
        >>> epoch_log = trainer.fit(resume=False)  # doctest: +SKIP
    """

    def __init__(self, model: DinoWorldModel, train: WindowBatcher, val: WindowBatcher,
                 config: TrainConfig, checkpoint_dir: str | Path, extra: dict, progress: bool = True):
        self.model, self.train_batches, self.val_batches = model.to(config.device), train, val
        self.config, self.dir, self.extra, self.progress = config, Path(checkpoint_dir), extra, progress
        embeddings = [*model.action_encoder.parameters(), *model.proprio_encoder.parameters()]
        self.optimizer = torch.optim.AdamW(
            [{"params": model.predictor.parameters(), "lr": config.lr_predictor},
             {"params": embeddings, "lr": config.lr_embeddings}],
            weight_decay=config.weight_decay,
        )
        self.epoch, self.step_in_epoch, self.global_step = 0, 0, 0
        self.epoch_log: list[dict] = []  # one row per epoch: losses and seconds
        self.step_losses: list[list[float]] = []  # [global_step, train loss] every step

    # -- checkpoints -------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "epoch": self.epoch, "step_in_epoch": self.step_in_epoch, "global_step": self.global_step,
            "epoch_log": self.epoch_log, "step_losses": self.step_losses,
            "torch_rng": torch.get_rng_state(),
            "world_model_config": self.model.config.to_dict(),
            "train_config": asdict(self.config),
            **self.extra,
        }

    def save(self) -> Path:
        path = self.dir / LAST
        save_checkpoint(path, self.state())
        return path

    def restore(self) -> bool:
        path = self.dir / LAST
        if not path.exists():
            return False
        payload = load_checkpoint(path, map_location=self.config.device)
        self.model.load_state_dict(payload["model"])
        self.optimizer.load_state_dict(payload["optimizer"])
        self.epoch, self.step_in_epoch = payload["epoch"], payload["step_in_epoch"]
        self.global_step = payload["global_step"]
        self.epoch_log, self.step_losses = payload["epoch_log"], payload["step_losses"]
        torch.set_rng_state(payload["torch_rng"].cpu())
        log.info("resumed from %s at epoch %d step %d", path, self.epoch, self.step_in_epoch)
        return True

    # -- loops -------------------------------------------------------------------------------
    def _epoch_order(self) -> list[torch.Tensor]:
        g = torch.Generator().manual_seed(self.config.seed * 100_003 + self.epoch)
        batches = list(self.train_batches.windows.batches(self.config.batch_size, generator=g))
        if self.config.max_steps_per_epoch:
            batches = batches[: self.config.max_steps_per_epoch]
        return batches

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        self.model.eval()
        totals: dict[str, float] = {}
        n = 0
        for i, starts in enumerate(self.val_batches.windows.batches(self.config.batch_size, shuffle=False)):
            if self.config.val_max_batches and i >= self.config.val_max_batches:
                break
            losses = self.model.loss(*self.val_batches(starts))
            for k, v in losses.items():
                totals[k] = totals.get(k, 0.0) + float(v) * len(starts)
            n += len(starts)
        return {k: v / max(n, 1) for k, v in totals.items()}

    def fit(self, resume: bool = False) -> list[dict]:
        if resume and not self.restore():
            log.info("resume requested but %s has no checkpoint: starting fresh", self.dir)
        cfg = self.config
        while self.epoch < cfg.epochs:
            t0 = time.time()
            batches = self._epoch_order()
            self.model.train()
            running, seen = 0.0, 0
            bar = tqdm(batches[self.step_in_epoch :], desc=f"train epoch {self.epoch + 1}/{cfg.epochs}",
                       disable=not self.progress, unit="step")
            for starts in bar:
                loss = self.model.loss(*self.train_batches(starts))["loss"]
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip:
                    torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
                self.optimizer.step()
                self.step_in_epoch += 1
                self.global_step += 1
                loss_value = loss.item()
                running, seen = running + loss_value, seen + 1
                self.step_losses.append([self.global_step, loss_value])
                bar.set_postfix(loss=f"{running / seen:.4f}")
                if cfg.checkpoint_every and self.global_step % cfg.checkpoint_every == 0:
                    self.save()
            val = self.validate()
            train_loss = sum(s[1] for s in self.step_losses[-len(batches):]) / max(len(batches), 1)
            self.epoch_log.append({"epoch": self.epoch + 1, "train_loss": train_loss, "seconds": time.time() - t0,
                                 **{f"val_{k}": v for k, v in val.items()}})
            log.info("epoch %d: train %.5f val %.5f", self.epoch + 1, train_loss, val.get("loss", float("nan")))
            self.epoch, self.step_in_epoch = self.epoch + 1, 0
            self.save()
        return self.epoch_log
