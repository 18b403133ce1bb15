"""Model registry: one entry per world-model family (DINO-WM today; baselines beside it).

An entry is everything the trainer, the checkpoints and the closed loop need to know about a
model, so that none of them names a model's parts:

* ``options``: the dataclass of the entry's own `model` group options (one source of truth);
* ``inputs``: what training batches carry for frames, ``"latents"`` (frozen-encoder features)
  or ``"pixels"`` (a pixel-space model such as DreamerV3 or IRIS);
* ``build(options, dims, history)``: the trainable module, and ``config_of`` /
  ``from_config`` to rebuild it from a checkpoint;
* ``loss(model, batch)``: a dict with a differentiable ``"loss"`` (plus detached extras);
* ``param_groups(model, train)``: the optimiser's parameter groups;
* ``model_env(model, observer, action_low, action_high, alpha, precision, device)``: the
  TorchRL env that planners plan in, with ``initial_state`` / ``observe`` for the closed loop.

Batches are TensorDicts ``(B,)`` with ``frames`` ``(B, T, ...)`` (latents or pixels),
``proprio`` ``(B, T, p)`` (normalised), ``action`` ``(B, T - 1, A)`` (normalised tokens), where
``T = window_frames(model, H)`` is ``H + 1`` unless the entry says otherwise, and,
when the data has one, ``("next", "reward")``.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import nn

from dinowm_rl.registry import Registry


@dataclass(frozen=True)
class ModelDims:
    """Sizes a model takes from the data and the encoder, not from its options."""

    frame_shape: tuple[int, ...]  # one frame as batches carry it: (P, E) latents or (S, S, 3) pixels
    action_dim: int  # one action token: frameskip x raw action dim
    proprio_dim: int  # raw proprio dim


class ModelEntry(abc.ABC):
    """The interface of a `MODELS` entry (see the module doc)."""

    name: str = ""
    options: type = object  # dataclass of the entry's `model` group options
    inputs: str = "latents"  # "latents" | "pixels"

    @abc.abstractmethod
    def build(self, options, dims: ModelDims, history: int) -> nn.Module: ...

    @abc.abstractmethod
    def config_of(self, model: nn.Module) -> dict:
        """Plain data from which :meth:`from_config` rebuilds ``model``'s architecture."""

    @abc.abstractmethod
    def from_config(self, config: dict) -> nn.Module: ...

    @abc.abstractmethod
    def loss(self, model: nn.Module, batch: TensorDictBase) -> dict[str, torch.Tensor]: ...

    def loss_with_prediction(self, model: nn.Module, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """:meth:`loss` plus ``"prediction"``: the predicted frame latents ``(B, H, P, E)`` of
        frames ``2..H+1``, not detached (``decoder.joint=true`` decodes them). Override to
        support a decoder trained alongside; the default refuses."""
        from dinowm_rl.errors import ConfigError

        raise ConfigError(f"model={self.name} does not expose its predicted latents, so decoder.joint=true cannot "
                          f"train a decoder alongside it; use decoder.joint=false (the decoder's own loop).")

    def window_frames(self, model: nn.Module, history: int) -> int:
        """Frames per training window: ``history + 1`` (``H`` of context, one predicted) unless the
        model also trains on frames after them (DINO-WM's ``model.rollout_steps``)."""
        return history + 1

    def check_frames(self, options, frame_size: int) -> None:
        """Refuse frames of ``frame_size`` px that a pixel model cannot take (a ``ConfigError``),
        before any data is generated; the default accepts every size."""

    def param_groups(self, model: nn.Module, train) -> list[dict]:
        """One group at ``train.lr_predictor`` (override for per-part learning rates)."""
        return [{"params": list(model.parameters()), "lr": train.lr_predictor}]

    @abc.abstractmethod
    def model_env(self, model: nn.Module, observer, action_low: torch.Tensor, action_high: torch.Tensor,
                  alpha: float, precision: str, device, max_batch: int = 0, planning_cost: str = "final"): ...


#: name -> :class:`ModelEntry` instance
MODELS: Registry[ModelEntry] = Registry("model")
MODELS.add_lazy("dinowm", "dinowm_rl.models.dinowm:DINOWM")
MODELS.add_lazy("tdmpc2", "dinowm_rl.models.tdmpc2:TDMPC2")
MODELS.add_lazy("iris", "dinowm_rl.models.iris:IRIS")
MODELS.add_lazy("dreamerv3", "dinowm_rl.models.dreamerv3:DREAMERV3")


def model_entry(name: str) -> ModelEntry:
    """The registered entry ``name`` (``model=<name>``)."""
    return MODELS.get(name)
