"""Predictor training, checkpoints and (later) distributed setup."""
from dinowm_rl.train.checkpoint import export_safetensors, load_checkpoint, save_checkpoint
from dinowm_rl.train.trainer import TrainConfig, Trainer, WindowBatcher

__all__ = ["TrainConfig", "Trainer", "WindowBatcher", "export_safetensors", "load_checkpoint", "save_checkpoint"]
