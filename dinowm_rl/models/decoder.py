"""A transposed-convolution decoder from frame latents back to pixels, for looking at what the
world model imagines. Never in the planner's path. By default it trains on detached latents in
its own loop (:func:`train_decoder`), after the predictor, with its own generator, so turning it
on leaves the predictor's training bit for bit as it was. With ``decoder.joint=true`` it trains in
the predictor's steps instead (:class:`JointDecoderLoss`), decoding the window's true latents and
the predicted ones; only ``decoder.loss_into_predictor=true`` (the paper's Table 6 ablation)
lets that loss reach the predictor.

The stack is the paper's VQ-VAE-style decoder without quantisation: a 1x1 projection of the
patch grid, residual blocks, then stride-2 transposed convolutions up to the frame size
(bilinear resize for the last factor when the size is not the patch grid times a power of two).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm


class _ResBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.body = nn.Sequential(nn.ReLU(), nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(channels, channels, 1))

    def forward(self, x):
        return x + self.body(x)


class TransposedConvDecoder(nn.Module):
    """Frame latents ``(B, P, E)`` (``P`` a square patch grid; 1 for global vectors) to frames
    ``(B, S, S, 3)`` in [0, 1].

    Examples:
        >>> dec = TransposedConvDecoder(num_patches=36, emb_dim=8, frame_size=64, channels=8)
        >>> dec(torch.randn(2, 36, 8)).shape
        torch.Size([2, 64, 64, 3])
    """

    def __init__(self, num_patches: int, emb_dim: int, frame_size: int, channels: int = 64):
        super().__init__()
        side = math.isqrt(num_patches)
        if side * side != num_patches:
            raise ValueError(f"decoder=transposed_conv needs a square patch grid, got {num_patches} patches")
        self.side, self.frame_size = side, frame_size
        ups = max(0, math.ceil(math.log2(frame_size / side)))
        layers: list[nn.Module] = [nn.Conv2d(emb_dim, channels, 1), _ResBlock(channels), _ResBlock(channels)]
        c = channels
        for i in range(ups):
            nxt = max(channels // 2 ** (i + 1), 16) if i < ups - 1 else max(channels // 2 ** i, 16)
            layers += [nn.ReLU(), nn.ConvTranspose2d(c, nxt, 4, stride=2, padding=1)]
            c = nxt
        layers += [nn.ReLU(), nn.Conv2d(c, 3, 3, padding=1)]
        self.net = nn.Sequential(*layers)

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        b, p, e = latents.shape
        x = latents.float().transpose(1, 2).reshape(b, e, self.side, self.side)
        x = self.net(x)
        if x.shape[-1] != self.frame_size:
            x = F.interpolate(x, size=(self.frame_size, self.frame_size), mode="bilinear", align_corners=False)
        return torch.sigmoid(x).permute(0, 2, 3, 1)


def to_unit(frames: torch.Tensor) -> torch.Tensor:
    """uint8 frames ``(B, S, S, 3)`` as floats in [0, 1]."""
    return frames.float() / 255.0


def image_metrics(predicted: torch.Tensor, target: torch.Tensor) -> dict:
    """Mean SSIM and PSNR (dB) of frames ``(B, S, S, 3)`` in [0, 1] against ``target``
    (torchmetrics; data range 1).

    Examples:
        >>> x = torch.rand(2, 16, 16, 3)
        >>> round(image_metrics(x, x)["ssim"], 4)
        1.0
    """
    from torchmetrics.functional.image import peak_signal_noise_ratio, structural_similarity_index_measure

    p, t = predicted.permute(0, 3, 1, 2).float(), target.permute(0, 3, 1, 2).float()
    ssim = structural_similarity_index_measure(p, t, data_range=1.0)
    psnr = peak_signal_noise_ratio(p, t, data_range=1.0, dim=(1, 2, 3), reduction="elementwise_mean")
    return {"ssim": float(ssim), "psnr": float(psnr)}


def train_decoder(decoder: TransposedConvDecoder, latents, frames, train_rows: torch.Tensor, val_rows: torch.Tensor,
                  epochs: int, batch_size: int, lr: float, seed: int, device="cpu", progress: bool = True) -> dict:
    """Fit ``decoder`` to map ``latents[rows]`` (detached) to ``frames[rows]`` (uint8) by pixel MSE.

    Uses its own ``torch.Generator`` (``seed``) for the batch order, so the global RNG (and
    the predictor's training) is untouched. Returns the per-epoch losses and the validation
    reconstruction metrics (SSIM, PSNR) of the last epoch.
    """
    generator = torch.Generator().manual_seed(seed)
    decoder.to(device).train()
    opt = torch.optim.Adam(decoder.parameters(), lr=lr)
    log = []
    for epoch in range(epochs):
        order = train_rows[torch.randperm(len(train_rows), generator=generator)]
        total, n = 0.0, 0
        bar = tqdm(order.split(batch_size), desc=f"decoder epoch {epoch + 1}/{epochs}", disable=not progress)
        for rows in bar:
            idx = rows.sort().values
            z = torch.as_tensor(latents[idx]).to(device).detach()
            target = to_unit(torch.as_tensor(frames[idx])).to(device)
            loss = F.mse_loss(decoder(z), target)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            value = loss.detach().item()
            total, n = total + value * len(idx), n + len(idx)
            bar.set_postfix(loss=f"{value:.4f}")
        log.append({"epoch": epoch + 1, "train_mse": total / max(n, 1)})
    decoder.eval()
    return {"epochs": log, "val_reconstruction": reconstruction_metrics(decoder, latents, frames, val_rows, device)}


@torch.no_grad()
def reconstruction_metrics(decoder, latents, frames, rows: torch.Tensor, device="cpu", batch_size: int = 64) -> dict:
    """SSIM / PSNR of decoded ``latents[rows]`` against ``frames[rows]``: the decoder's own ceiling."""
    preds, targets = [], []
    for chunk in rows.split(batch_size):
        idx = chunk.sort().values
        preds.append(decoder(torch.as_tensor(latents[idx]).to(device)).cpu())
        targets.append(to_unit(torch.as_tensor(frames[idx])))
    return {**image_metrics(torch.cat(preds), torch.cat(targets)), "frames": int(len(rows))}


class JointDecoderLoss(nn.Module):
    """The world model's loss plus a decoder trained in the same step (``decoder.joint=true``).

    The decoder reconstructs every frame of the window from its true latent and frames
    ``2..H+1`` from the predicted latents; ``decoder_loss`` is the sum of the two pixel MSEs and
    ``loss`` = world-model loss + ``decoder_loss``. With ``into_predictor=False`` the predicted
    latents are detached first, so the predictor's gradients are exactly those without a decoder;
    with ``True`` the decoder's loss on them reaches the predictor (the paper's Table 6 row).
    Batches need ``pixels`` ``(B, H+1, S, S, 3)`` uint8 beside ``frames`` ``(B, H+1, P, E)``.

    Examples:
        >>> import torch
        >>> from dinowm_rl import DinoWorldModel, WorldModelConfig
        >>> from dinowm_rl.models.dinowm import DINOWM
        >>> from tensordict import TensorDict
        >>> wm = DinoWorldModel(WorldModelConfig(emb_dim=8, num_patches=4, history=1, action_dim=2, proprio_dim=2,
        ...                                      depth=1, heads=1, dim_head=4, mlp_dim=8))
        >>> joint = JointDecoderLoss(DINOWM, wm, TransposedConvDecoder(4, 8, 8, channels=8), into_predictor=False)
        >>> batch = TensorDict({"frames": torch.randn(3, 2, 4, 8), "proprio": torch.randn(3, 2, 2),
        ...                     "action": torch.randn(3, 1, 2),
        ...                     "pixels": torch.randint(0, 256, (3, 2, 8, 8, 3), dtype=torch.uint8)}, batch_size=[3])
        >>> out = joint(batch)
        >>> bool(torch.isclose(out["loss"], out["world_model_loss"] + out["decoder_loss"]))
        True
    """

    def __init__(self, entry, model: nn.Module, decoder: TransposedConvDecoder, into_predictor: bool):
        super().__init__()
        self.entry, self.model, self.decoder, self.into_predictor = entry, model, decoder, into_predictor

    def forward(self, batch) -> dict[str, torch.Tensor]:
        out = dict(self.entry.loss_with_prediction(self.model, batch))
        predicted = out.pop("prediction")  # (B, H, P, E)
        if not self.into_predictor:
            predicted = predicted.detach()
        frames = to_unit(batch["pixels"])  # (B, H+1, S, S, 3)
        true_latents = batch["frames"].detach()
        reconstruction = F.mse_loss(self.decoder(true_latents.flatten(0, 1)), frames.flatten(0, 1))
        # the teacher-forced predictions are of frames 2..H+1 (a window may hold rollout frames after them)
        prediction = F.mse_loss(self.decoder(predicted.flatten(0, 1)), frames[:, 1 : predicted.shape[1] + 1].flatten(0, 1))
        decoder_loss = reconstruction + prediction
        world_model_loss = out["loss"]
        return {**out, "loss": world_model_loss + decoder_loss, "world_model_loss": world_model_loss.detach(),
                "decoder_loss": decoder_loss.detach(), "decoder_reconstruction_mse": reconstruction.detach(),
                "decoder_prediction_mse": prediction.detach()}
