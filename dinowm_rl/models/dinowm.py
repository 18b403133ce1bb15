"""The `MODELS` entry ``dinowm``: the paper's predictor over frozen-encoder patch latents."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase

from dinowm_rl.config import NON_NEGATIVE, POSITIVE, Checked, check_that, one_of
from dinowm_rl.models.registry import ModelDims, ModelEntry
from dinowm_rl.models.world_model import DinoWorldModel, WorldModelConfig

#: command-line overrides of DINO-WM's predictor sizes and losses, which a run of another model drops
#: (recipes/baseline_comparison.py, the tests' tiny configs): other models lack these keys or use them otherwise
DINOWM_ONLY_OVERRIDES = ("model.depth=", "model.heads=", "model.dim_head=", "model.mlp_dim=", "model.latent_norm=",
                         "model.proprio_loss_weight=")


@dataclass
class DinoWMOptions(Checked):
    """`model=dinowm` options (besides the common ``name`` and ``history``); paper sizes by default."""

    _prefix = "model"
    depth: int = field(default=6, metadata=POSITIVE)  # predictor transformer blocks
    heads: int = field(default=16, metadata=POSITIVE)  # attention heads
    dim_head: int = field(default=64, metadata=POSITIVE)  # width per head
    mlp_dim: int = field(default=2048, metadata=POSITIVE)  # feed-forward hidden width
    dropout: float = field(default=0.1, metadata=check_that(lambda v: 0 <= v < 1, "in [0, 1)"))
    action_emb_dim: int = field(default=10, metadata=POSITIVE)  # action token embedding width
    proprio_emb_dim: int = field(default=10, metadata=POSITIVE)  # proprio embedding width
    causal_mask: bool = True  # frame-level causal attention; false: the paper's "no mask" ablation (Table 7)
    predict_residual: bool = False  # predict each frame's change (next = current + output); not in the paper
    # frames predicted open loop (from the model's own predictions) after the teacher-forced ones in each
    # training window, as planning rolls out; 0: the paper's teacher forcing only
    rollout_steps: int = field(default=0, metadata=NON_NEGATIVE)
    # 0: the paper's loss, one MSE over every (visual + proprio) feature, so 10 proprio features weigh
    # little beside hundreds of visual ones; w > 0: (visual MSE + w * proprio MSE) / (1 + w)
    proprio_loss_weight: float = field(default=0.0, metadata=NON_NEGATIVE)
    # standardize: train and plan on frame latents with zero mean, unit variance per feature dim
    # (fitted on the training frames, saved in the checkpoint); scale: per-feature mean removed, one
    # shared scale for every feature (distances keep their geometry); none: the encoder's latents as they are
    latent_norm: str = field(default="none", metadata=one_of("none", "standardize", "scale"))


class DinoWMEntry(ModelEntry):
    """Builds, trains and plans with :class:`DinoWorldModel` (see :mod:`dinowm_rl.models.registry`).

    Examples:
        >>> from dinowm_rl.models.registry import MODELS, ModelDims
        >>> entry = MODELS.get("dinowm")
        >>> model = entry.build(entry.options(depth=1, heads=2, dim_head=4, mlp_dim=16),
        ...                     ModelDims(frame_shape=(4, 8), action_dim=10, proprio_dim=4), history=2)
        >>> entry.from_config(entry.config_of(model)).config == model.config
        True
    """

    name = "dinowm"
    options = DinoWMOptions
    inputs = "latents"

    def build(self, options: DinoWMOptions, dims: ModelDims, history: int) -> DinoWorldModel:
        num_patches, emb_dim = dims.frame_shape
        return DinoWorldModel(WorldModelConfig(
            emb_dim=emb_dim, num_patches=num_patches, history=history, action_dim=dims.action_dim,
            proprio_dim=dims.proprio_dim, action_emb_dim=options.action_emb_dim,
            proprio_emb_dim=options.proprio_emb_dim, depth=options.depth, heads=options.heads,
            dim_head=options.dim_head, mlp_dim=options.mlp_dim, dropout=options.dropout,
            causal_mask=options.causal_mask, predict_residual=options.predict_residual,
            rollout_steps=options.rollout_steps, proprio_loss_weight=options.proprio_loss_weight,
        ))

    def window_frames(self, model: DinoWorldModel, history: int) -> int:
        return model.window_frames

    def config_of(self, model: DinoWorldModel) -> dict:
        return model.config.to_dict()

    def from_config(self, config: dict) -> DinoWorldModel:
        return DinoWorldModel(WorldModelConfig(**config))

    def loss(self, model: DinoWorldModel, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return model.loss(batch["frames"], batch["proprio"], batch["action"])

    def loss_with_prediction(self, model: DinoWorldModel, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return model.loss(batch["frames"], batch["proprio"], batch["action"], return_prediction=True)

    def param_groups(self, model: DinoWorldModel, train) -> list[dict]:
        """The paper's two learning rates: predictor, and the action/proprio embeddings."""
        embeddings = [*model.action_encoder.parameters(), *model.proprio_encoder.parameters()]
        return [{"params": list(model.predictor.parameters()), "lr": train.lr_predictor},
                {"params": embeddings, "lr": train.lr_embeddings}]

    def model_env(self, model, observer, action_low, action_high, alpha, precision, device, max_batch=0,
                  planning_cost="final"):
        from dinowm_rl.model_env import DinoWMEnv

        return DinoWMEnv(model, action_low, action_high, alpha=alpha, precision=precision, device=device,
                         observer=observer, max_batch=max_batch, planning_cost=planning_cost)


DINOWM = DinoWMEntry()
