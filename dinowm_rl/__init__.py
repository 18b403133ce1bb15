"""dinowm-rl: DINO-WM world models on frozen DINOv2 patch features, built from TorchRL parts."""
from dinowm_rl.model_env import DinoWMEnv
from dinowm_rl.models import DinoWorldModel, WorldModelConfig

__all__ = ["DinoWMEnv", "DinoWorldModel", "WorldModelConfig"]
__version__ = "0.1.0"
