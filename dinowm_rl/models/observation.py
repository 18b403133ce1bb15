"""The step between a real env and a model: what the model reads, and what the env executes."""
from __future__ import annotations

import torch
from torch import nn

from dinowm_rl.data.normalization import Normalizer


class Observer(nn.Module):
    """Frozen encoder + the training normalisers: raw observations in, model inputs out.

    ``forward(pixels (B, S, S, 3) uint8, proprio (B, p))`` returns ``frame`` (the encoder's latents
    ``(B, P, E)``, standardised by ``latent_norm`` when the model was trained with
    ``model.latent_norm=standardize``, or the pixels themselves without an encoder, for pixel-space
    models) and the normalised proprio ``(B, p)``. :meth:`env_actions` maps normalised action tokens back to the
    ``frameskip`` raw actions they stand for. A model env holds one, so the closed loop never
    touches encoders or normalisers.

    Examples:
        >>> norm = Normalizer(torch.zeros(2), 2 * torch.ones(2))
        >>> obs = Observer(None, action_norm=norm, proprio_norm=norm, frameskip=3)
        >>> obs.env_actions(torch.ones(1, 6)).shape
        torch.Size([1, 3, 2])
        >>> obs(torch.zeros(1, 4, 4, 3, dtype=torch.uint8), torch.ones(1, 2))[1]
        tensor([[0.5000, 0.5000]])
    """

    def __init__(self, encoder: nn.Module | None, action_norm: Normalizer | None = None,
                 proprio_norm: Normalizer | None = None, frameskip: int = 1, latent_norm: Normalizer | None = None):
        super().__init__()
        self.encoder, self.action_norm, self.proprio_norm, self.frameskip = encoder, action_norm, proprio_norm, frameskip
        self.latent_norm = latent_norm

    @torch.no_grad()
    def forward(self, pixels: torch.Tensor, proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.proprio_norm is None:
            raise RuntimeError("this Observer has no normalisers: build it with the checkpoint's normalizers")
        frame = self.encoder(pixels) if self.encoder is not None else pixels
        if self.latent_norm is not None:
            frame = self.latent_norm.normalize(frame.float()).to(frame.dtype)
        return frame, self.proprio_norm.normalize(proprio.float()).to(frame.device)

    def env_actions(self, tokens: torch.Tensor) -> torch.Tensor:
        """``(B, frameskip * a)`` normalised tokens -> ``(B, frameskip, a)`` raw env actions."""
        return self.action_norm.denormalize(tokens.float().cpu().view(tokens.shape[0], self.frameskip, -1))
