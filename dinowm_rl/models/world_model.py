"""DINO-WM: frozen-encoder latents + action/proprio embeddings + causal frame predictor.

One class, one method per use: :meth:`tokens` builds predictor input, :meth:`loss` trains it by
teacher forcing, :meth:`predict_next` advances a latent history by one frame for planning.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dinowm_rl.models.predictor import CausalFramePredictor


@dataclass
class WorldModelConfig:
    """Sizes of the trainable parts; the paper's values are the defaults."""

    emb_dim: int = 384  # encoder latent width (ViT-S/14: 384)
    num_patches: int = 196  # patches per frame (196 px / 14 = 14 x 14)
    history: int = 3  # H, frames of context
    action_dim: int = 10  # one action token = frameskip x raw action dim (PushT: 5 x 2)
    proprio_dim: int = 4  # raw proprio dim (PushT: agent xy + velocity)
    action_emb_dim: int = 10
    proprio_emb_dim: int = 10
    depth: int = 6
    heads: int = 16
    dim_head: int = 64
    mlp_dim: int = 2048
    dropout: float = 0.1
    emb_dropout: float = 0.0
    causal_mask: bool = True  # frame-level causal attention (False: the paper's "no mask" ablation)
    predict_residual: bool = False  # predict each frame's change: next = current + predictor output
    rollout_steps: int = 0  # extra frames predicted open loop from the model's own predictions in training (0: the paper)
    proprio_loss_weight: float = 0.0  # 0: every feature weighs alike (the paper); w > 0: loss = (visual + w * proprio) / (1 + w)

    @property
    def token_dim(self) -> int:
        return self.emb_dim + self.proprio_emb_dim + self.action_emb_dim

    def to_dict(self) -> dict:
        return asdict(self)


class StepEmbedding(nn.Module):
    """One linear map per time step (a kernel-1 Conv1d): ``(B, T, in) -> (B, T, out)``."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.proj = nn.Conv1d(in_dim, out_dim, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x.transpose(1, 2)).transpose(1, 2)


class DinoWorldModel(nn.Module):
    """Latent dynamics on patch features.

    Visual latents are ``(B, T, P, E)``; raw proprio ``(B, T, p)``; action tokens ``(B, T, A)``
    (normalised). The modelled latent of a frame is ``[visual E | proprio embedding]``.

    Examples:
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> wm = DinoWorldModel(cfg)
        >>> z, p, a = torch.randn(2, 4, 4, 8), torch.randn(2, 4, 4), torch.randn(2, 4, 10)
        >>> wm.loss(z, p, a)["loss"].shape
        torch.Size([])
    """

    def __init__(self, config: WorldModelConfig):
        super().__init__()
        self.config = config
        self.action_encoder = StepEmbedding(config.action_dim, config.action_emb_dim)
        self.proprio_encoder = StepEmbedding(config.proprio_dim, config.proprio_emb_dim)
        self.predictor = CausalFramePredictor(
            dim=config.token_dim, num_patches=config.num_patches, num_frames=config.history,
            depth=config.depth, heads=config.heads, dim_head=config.dim_head,
            mlp_dim=config.mlp_dim, dropout=config.dropout, emb_dropout=config.emb_dropout,
            causal=config.causal_mask,
        )

    def embed_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        return self.proprio_encoder(proprio)

    def tokens(self, visual: torch.Tensor, proprio_emb: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[visual | proprio_emb | action_emb]`` per patch: ``(B, T, P, E + 2 * 10)``."""
        p = visual.shape[2]
        act = self.action_encoder(action)  # (B, T, 10)
        extra = torch.cat([proprio_emb, act], dim=-1).unsqueeze(2).expand(-1, -1, p, -1)
        return torch.cat([visual, extra.to(visual.dtype)], dim=-1)

    @property
    def window_frames(self) -> int:
        """Frames per training window: ``H + 1`` teacher-forced, plus ``rollout_steps``."""
        return self.config.history + 1 + self.config.rollout_steps

    def loss(self, visual: torch.Tensor, proprio: torch.Tensor, action: torch.Tensor,
             return_prediction: bool = False) -> dict[str, torch.Tensor]:
        """Next-frame MSE on a window of :attr:`window_frames` frames (action dims excluded).

        The first ``H + 1`` frames are teacher-forced, as in the paper: the prediction of frame
        ``t + 1`` reads the true frames ``<= t``. With ``rollout_steps = r > 0``, frames
        ``H + 2 .. H + 1 + r`` are then predicted open loop, each from the last ``H`` frames of
        (true, then predicted) latents and proprio embeddings, as planning does; gradients flow
        through the fed-back predictions. The loss is the mean of the teacher-forced term and the
        ``r`` rollout terms (``"rollout_loss"``: the mean of the latter).

        ``return_prediction`` adds ``"prediction"``: the teacher-forced visual latents of frames
        ``2..H+1``, ``(B, H, P, E)``, not detached (for a decoder trained alongside)."""
        h, r = self.config.history, self.config.rollout_steps
        if visual.shape[1] != h + 1 + r:
            raise ValueError(f"loss expects windows of history + 1 + rollout_steps = {h + 1 + r} frames, "
                             f"got {visual.shape[1]}")
        proprio_emb = self.embed_proprio(proprio)  # (B, T, 10)
        pred = self.predictor(self.tokens(visual[:, :h], proprio_emb[:, :h], action[:, :h]))
        if self.config.predict_residual:  # outputs are changes of the frame they are read at
            pred = self._add_current(pred, visual[:, :h], proprio_emb[:, :h])
        loss, visual_loss, proprio_loss = self._frame_losses(pred, visual[:, 1 : h + 1], proprio_emb[:, 1 : h + 1])
        out = {"visual_loss": visual_loss.detach(), "proprio_loss": proprio_loss.detach()}
        if r:
            history_v, history_p = visual[:, 1:h], proprio_emb[:, 1:h]  # true frames 2..H
            next_v, next_p = self._latent_of(pred[:, -1:])  # predicted frame H+1
            rollout = []
            for j in range(1, r + 1):
                history_v = torch.cat([history_v, next_v], 1)[:, -h:]
                history_p = torch.cat([history_p, next_p], 1)[:, -h:]
                step = self._next_output(history_v, history_p, action[:, j : j + h])[:, None]  # (B, 1, P, D)
                rollout.append(self._frame_losses(step, visual[:, h + j : h + j + 1], proprio_emb[:, h + j : h + j + 1])[0])
                next_v, next_p = self._latent_of(step)
            rollout_loss = torch.stack(rollout).mean()
            loss = (loss + rollout_loss * r) / (1 + r)
            out["rollout_loss"] = rollout_loss.detach()
        out["loss"] = loss
        if return_prediction:
            out["prediction"] = pred[..., : self.config.emb_dim]
        return out

    def _frame_losses(self, pred: torch.Tensor, target_visual: torch.Tensor, target_proprio_emb: torch.Tensor):
        """``(loss, visual_loss, proprio_loss)`` of predictions ``(B, T, P, D)`` against the frames they
        predict (targets detached)."""
        e, pe = self.config.emb_dim, self.config.proprio_emb_dim
        visual_loss = F.mse_loss(pred[..., :e], target_visual.detach())
        # Every patch carries the proprio embedding, so every patch's proprio output is supervised.
        target = target_proprio_emb.detach().unsqueeze(2).expand(-1, -1, pred.shape[2], -1)
        proprio_loss = F.mse_loss(pred[..., e : e + pe], target)
        w = self.config.proprio_loss_weight
        if w:  # the two parts weighed by w, whatever their widths
            return (visual_loss + w * proprio_loss) / (1 + w), visual_loss, proprio_loss
        # Equal to one MSE over the (visual + proprio) feature axis of every token, as the paper.
        return (visual_loss * e + proprio_loss * pe) / (e + pe), visual_loss, proprio_loss

    def _add_current(self, pred: torch.Tensor, visual: torch.Tensor, proprio_emb: torch.Tensor) -> torch.Tensor:
        """``predict_residual``: add the current frame's visual latent ``(..., P, E)`` and proprio
        embedding ``(..., p_e)`` (to every patch) to the predictor's output ``(..., P, D)``."""
        e, pe = self.config.emb_dim, self.config.proprio_emb_dim
        current = torch.cat([visual, proprio_emb.unsqueeze(-2).expand(*visual.shape[:-1], pe)], dim=-1)
        return torch.cat([pred[..., : e + pe] + current.to(pred.dtype), pred[..., e + pe :]], dim=-1)

    def _next_output(self, visual: torch.Tensor, proprio_emb: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The predictor's output for the frame after a history ``(B, T, ...)``: ``(B, P, D)``, with
        the current frame added under ``predict_residual``."""
        pred = self.predictor(self.tokens(visual, proprio_emb, action), last_frame_only=True)[:, 0]
        if self.config.predict_residual:
            pred = self._add_current(pred, visual[:, -1], proprio_emb[:, -1])
        return pred

    def _latent_of(self, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Predictor outputs ``(..., P, D)`` as the frame latent ``(..., P, E)`` and proprio embedding
        ``(..., 10)``; proprio is read from the first patch's slot, as the reference does."""
        e = self.config.emb_dim
        return pred[..., :e], pred[..., 0, e : e + self.config.proprio_emb_dim]

    def predict_next(
        self, visual: torch.Tensor, proprio_emb: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Next frame's latent from a history ``(B, T, ...)``, ``T <= H``: ``(B, P, E), (B, 10)``."""
        return self._latent_of(self._next_output(visual, proprio_emb, action))

    def predict_next_shared(self, visual, proprio_emb, action, shared: int) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`predict_next` for ``(B, N, T, ...)`` histories whose first ``shared`` frames
        are the same for all ``N``: those frames are computed once. Returns ``(B, N, P, E), (B, N, 10)``.
        Needs the causal mask (without it the shared frames' states depend on what follows)."""
        b, n, t = visual.shape[:3]
        prefix = self.tokens(visual[:, 0, :shared], proprio_emb[:, 0, :shared], action[:, 0, :shared])
        suffix = self.tokens(*(x[:, :, shared:].flatten(0, 1) for x in (visual, proprio_emb, action)))
        pred = self.predictor.forward_shared_prefix(prefix, suffix.view(b, n, t - shared, *suffix.shape[2:]))
        if self.config.predict_residual:
            pred = self._add_current(pred, visual[:, :, -1], proprio_emb[:, :, -1])
        return self._latent_of(pred)
