"""World-model training on frameskip windows, with per-epoch validation and resume.

Batches of windows are gathered straight from the latent cache (no image decoding, no encoder
forward) or the dataset's pixels, as TensorDicts; action tokens and proprio are normalised with
statistics fitted on training episodes. The model's own `MODELS` entry supplies the loss and
the optimiser's parameter groups.
A checkpoint is written after every epoch and every ``checkpoint_every`` steps, so a crash loses
at most that much work; ``resume`` continues from ``last.pt`` with the same batch order.

Under ``torchrun`` (a :class:`~dinowm_rl.train.distributed.World` of several ranks) the loss runs
inside ``DistributedDataParallel``: each rank takes its slice of the same global batch, gradients
are averaged with the slice sizes as weights (the global batch's gradient), validation losses are
summed over ranks, and only rank 0 writes ``last.pt`` (with every rank's RNG state, so that a
resumed run continues each rank's dropout stream).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn
from tqdm.auto import tqdm

from dinowm_rl.data.normalization import Normalizer
from dinowm_rl.data.windows import FrameskipWindows
from dinowm_rl.config import TrainConfig
from dinowm_rl.models.registry import ModelEntry
from dinowm_rl.train.checkpoint import LAST, load_checkpoint, save_checkpoint
from dinowm_rl.train.distributed import World

log = logging.getLogger(__name__)


class WindowBatcher:
    """Turns window starts into batch TensorDicts ``(B,)`` on a device (see :mod:`dinowm_rl.models.registry`).

    ``frames`` come from ``frames`` indexed by dataset row: a latent cache (``(B, H+1, P, E)``)
    or the dataset's pixels (``(B, H+1, S, S, 3)``) for pixel-space models.
    """

    def __init__(self, windows: FrameskipWindows, frames, actions: torch.Tensor,
                 proprio: torch.Tensor, action_norm: Normalizer, proprio_norm: Normalizer, device, pixels=None):
        self.windows, self.frames, self.device, self.pixels = windows, frames, device, pixels
        self.actions = action_norm.normalize(actions.float())  # (N, a), in RAM: small
        self.proprio = proprio_norm.normalize(proprio.float())  # (N, p)

    def __call__(self, starts: torch.Tensor) -> TensorDict:
        rows = self.windows.frame_rows(starts)  # (B, H+1)
        batch = TensorDict({
            "frames": self.frames[rows],  # (B, H+1, P, E) latents or (B, H+1, S, S, 3) pixels
            "proprio": self.proprio[rows],  # (B, H+1, p)
            "action": self.actions[self.windows.action_rows(starts)].flatten(-2),  # (B, H, f*a)
        }, batch_size=[len(starts)])
        if self.pixels is not None:  # a decoder trained alongside (decoder.joint) reconstructs them
            batch["pixels"] = torch.as_tensor(self.pixels[rows.reshape(-1)]).view(*rows.shape, *self.pixels.shape[1:])
        return batch.to(self.device)


class Trainer:
    """Fits any `MODELS` entry's module through the entry's ``loss`` and ``param_groups``;
    ``fit()`` returns the per-epoch log. It knows nothing else about the model.

    ``loss_module`` replaces ``entry.loss`` (a module computing the loss dict from a batch, e.g.
    :class:`~dinowm_rl.models.decoder.JointDecoderLoss`); ``extra_modules`` (name -> module) train
    alongside with their own ``extra_groups`` of optimiser parameters and are saved in ``last.pt``
    under their names; gradient clipping applies to the model's parameters only.

    Examples:
        >>> trainer = Trainer(model, MODELS.get("dinowm"), train_batcher, val_batcher,
        ...                   TrainConfig(epochs=1), seed=0, device="cpu", checkpoint_dir="ckpt", extra={})  # doctest: +SKIP
        >>> epoch_log = trainer.fit(resume=False)  # doctest: +SKIP
    """

    def __init__(self, model: nn.Module, entry: ModelEntry, train: WindowBatcher, val: WindowBatcher,
                 config: TrainConfig, seed: int, device: str | torch.device, checkpoint_dir: str | Path,
                 extra: dict, progress: bool = True, logger=None, world: World | None = None,
                 loss_module: nn.Module | None = None, extra_modules: dict[str, nn.Module] | None = None,
                 extra_groups: list[dict] = ()):
        self.model, self.entry, self.train_batches, self.val_batches = model.to(device), entry, train, val
        self.world = world if world is not None else World()
        self.extra_modules = {k: m.to(device) for k, m in (extra_modules or {}).items()}
        self.loss_core = loss_module.to(device) if loss_module is not None else _EntryLoss(entry, self.model)
        self.loss_module = self.loss_core
        if self.world.distributed:
            from torch.nn.parallel import DistributedDataParallel

            on_cuda = torch.device(device).type == "cuda"
            self.loss_module = DistributedDataParallel(self.loss_core, device_ids=[torch.device(device)] if on_cuda
                                                       else None)
        self.logger = logger  # a torchrl.record.loggers.Logger (train.logger), or None
        self.config, self.seed, self.device = config, seed, device
        self.dir, self.extra, self.progress = Path(checkpoint_dir), extra, progress
        self.optimizer = torch.optim.AdamW([*entry.param_groups(model, config), *extra_groups],
                                           weight_decay=config.weight_decay)
        self.base_lrs = [group["lr"] for group in self.optimizer.param_groups]  # the config's, never a checkpoint's
        self.epoch, self.step_in_epoch, self.global_step = 0, 0, 0
        self.steps_per_epoch = len(self._epoch_order())  # the same every epoch
        self.epoch_log: list[dict] = []  # one row per epoch: losses and seconds
        self.step_losses: list[list[float]] = []  # [global_step, train loss] every step

    # -- checkpoints -------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "model": self.model.state_dict(),
            **{name: module.state_dict() for name, module in self.extra_modules.items()},
            "optimizer": self.optimizer.state_dict(),
            "epoch": self.epoch, "step_in_epoch": self.step_in_epoch, "global_step": self.global_step,
            "epoch_log": self.epoch_log, "step_losses": self.step_losses,
            "torch_rng": torch.get_rng_state(),
            **({"torch_rng_per_rank": self.world.gather(torch.get_rng_state())} if self.world.distributed else {}),
            "model_name": self.entry.name,
            "world_model_config": self.entry.config_of(self.model),
            "train_config": asdict(self.config),
            **self.extra,
        }

    def save(self) -> Path:
        """Write ``last.pt`` (rank 0 only; every rank must call it: it gathers their RNG states)."""
        path = self.dir / LAST
        state = self.state()
        if self.world.is_main:
            save_checkpoint(path, state)
        self.world.barrier()  # nobody runs ahead of a checkpoint it might resume from
        return path

    def restore(self) -> bool:
        path = self.dir / LAST
        if not path.exists():
            return False
        payload = load_checkpoint(path, map_location=self.device)
        self.model.load_state_dict(payload["model"])
        for name, module in self.extra_modules.items():
            module.load_state_dict(payload[name])
        self.optimizer.load_state_dict(payload["optimizer"])
        self.epoch, self.step_in_epoch = payload["epoch"], payload["step_in_epoch"]
        self.global_step = payload["global_step"]
        self.epoch_log, self.step_losses = payload["epoch_log"], payload["step_losses"]
        per_rank = payload.get("torch_rng_per_rank")
        if self.world.distributed and per_rank is not None and len(per_rank) == self.world.world_size:
            torch.set_rng_state(per_rank[self.world.rank].cpu())
        else:
            torch.set_rng_state(payload["torch_rng"].cpu())
        log.info("resumed from %s at epoch %d step %d", path, self.epoch, self.step_in_epoch)
        return True

    def _autocast(self):
        """``train.precision=bf16``: the loss's forward under bf16 autocast (the backward follows it)."""
        device_type = torch.device(self.device).type
        return torch.autocast(device_type, dtype=torch.bfloat16, enabled=self.config.precision == "bf16")

    def _log(self, name: str, value: float, step: int) -> None:
        if self.logger is not None:
            self.logger.log_scalar(name, float(value), step=step)

    # -- loops -------------------------------------------------------------------------------
    def _set_lrs(self) -> None:
        """Every group's lr for the coming optimiser step: its configured lr x :func:`lr_factor`."""
        factor = lr_factor(self.global_step, self.config.epochs * self.steps_per_epoch, self.config.lr_schedule,
                           self.config.warmup_steps)
        for group, base in zip(self.optimizer.param_groups, self.base_lrs):
            group["lr"] = base * factor

    def _epoch_order(self) -> list[torch.Tensor]:
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        batches = list(self.train_batches.windows.batches(self.config.batch_size, generator=g))
        if self.world.distributed:  # every rank needs a non-empty slice: a last batch smaller than the world is dropped
            batches = [b for b in batches if len(b) >= self.world.world_size]
        if self.config.max_steps_per_epoch:
            batches = batches[: self.config.max_steps_per_epoch]
        return batches

    def _train_loss(self, starts: torch.Tensor) -> tuple[torch.Tensor, float]:
        """This rank's weighted loss on its slice of the global batch ``starts`` (what it back-
        propagates), and the global batch's mean loss (what is logged)."""
        local = self.world.shard(starts)
        with self._autocast():
            loss = self.loss_module(self.train_batches(local))["loss"]
        if not self.world.distributed:
            return loss, loss.item()
        global_mean = self.world.sum([loss.item() * len(local)])[0] / len(starts)
        return loss * self.world.loss_weight(len(local), len(starts)), global_mean

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        self.loss_core.eval()
        totals: dict[str, float] = {}
        n = 0
        for i, starts in enumerate(self.val_batches.windows.batches(self.config.batch_size, shuffle=False)):
            if self.config.val_max_batches and i >= self.config.val_max_batches:
                break
            local = self.world.shard(starts)  # every rank scores its slice; the sums are added below
            if len(local) == 0:
                continue
            with self._autocast():
                losses = self.loss_core(self.val_batches(local))
            for k, v in losses.items():
                totals[k] = totals.get(k, 0.0) + float(v) * len(local)
            n += len(local)
        if self.world.distributed:
            names = sorted(totals)
            *sums, n = self.world.sum([totals[k] for k in names] + [n])
            totals = dict(zip(names, sums))
        return {k: v / max(n, 1) for k, v in totals.items()}

    def fit(self, resume: bool = False) -> list[dict]:
        if resume and not self.restore():
            log.info("resume requested but %s has no checkpoint: starting fresh", self.dir)
        cfg = self.config
        while self.epoch < cfg.epochs:
            t0 = time.time()
            batches = self._epoch_order()
            self.loss_core.train()
            running, seen = 0.0, 0
            bar = tqdm(batches[self.step_in_epoch :], desc=f"train epoch {self.epoch + 1}/{cfg.epochs}",
                       disable=not self.progress, unit="step")
            for starts in bar:
                loss, loss_value = self._train_loss(starts)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()  # under DDP: gradients averaged over ranks here
                if cfg.grad_clip:
                    torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
                self._set_lrs()
                self.optimizer.step()
                self.step_in_epoch += 1
                self.global_step += 1
                running, seen = running + loss_value, seen + 1
                self.step_losses.append([self.global_step, loss_value])
                bar.set_postfix(loss=f"{running / seen:.4f}")
                self._log("train/loss", loss_value, self.global_step)
                if cfg.checkpoint_every and self.global_step % cfg.checkpoint_every == 0:
                    self.save()
            val = self.validate()
            train_loss = sum(s[1] for s in self.step_losses[-len(batches):]) / max(len(batches), 1)
            self.epoch_log.append({"epoch": self.epoch + 1, "train_loss": train_loss, "seconds": time.time() - t0,
                                 **{f"val_{k}": v for k, v in val.items()}})
            log.info("epoch %d: train %.5f val %.5f", self.epoch + 1, train_loss, val.get("loss", float("nan")))
            self._log("train/epoch_loss", train_loss, self.epoch + 1)
            for k, v in val.items():
                self._log(f"val/{k}", v, self.epoch + 1)
            self.epoch, self.step_in_epoch = self.epoch + 1, 0
            self.save()
        return self.epoch_log


def lr_factor(step: int, total_steps: int, schedule: str = "constant", warmup_steps: int = 0) -> float:
    """The lr multiplier at optimiser step ``step`` (0-based) of ``total_steps``: a linear warm-up
    from ``1 / warmup_steps`` to 1 over the first ``warmup_steps`` steps, then 1 (``constant``) or a
    cosine from 1 down to 0 at the last step (``cosine``).

    Examples:
        >>> [round(lr_factor(s, 5, "cosine"), 3) for s in range(5)]
        [1.0, 0.854, 0.5, 0.146, 0.0]
        >>> [lr_factor(s, 10, "constant", warmup_steps=2) for s in range(3)]
        [0.5, 1.0, 1.0]
    """
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    if schedule == "constant":
        return 1.0
    span = max(total_steps - 1 - warmup_steps, 1)
    progress = min(max(step - warmup_steps, 0) / span, 1.0)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


class _EntryLoss(nn.Module):
    """``entry.loss(model, batch)`` as a module's forward, so that DDP can wrap it (the model's own
    ``forward`` is not its loss); holds ``model``, so parameters and state dict are the model's."""

    def __init__(self, entry: ModelEntry, model: nn.Module):
        super().__init__()
        self.entry, self.model = entry, model

    def forward(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        return self.entry.loss(self.model, batch)
