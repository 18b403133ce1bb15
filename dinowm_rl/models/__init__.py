"""Trainable parts of DINO-WM: predictor, step embeddings and the world model that holds them."""
from dinowm_rl.models.predictor import CausalFramePredictor, frame_causal_mask
from dinowm_rl.models.world_model import DinoWorldModel, StepEmbedding, WorldModelConfig

__all__ = ["CausalFramePredictor", "DinoWorldModel", "StepEmbedding", "WorldModelConfig", "frame_causal_mask"]
