"""Offline data: generation, on-disk storage, frameskip windows, normalisation, latent cache."""
from dinowm_rl.data.dataset import DatasetSpec, TrajectoryDataset, generate_dataset
from dinowm_rl.data.latent_cache import LatentCache, build_latent_cache
from dinowm_rl.data.normalization import Normalizer, StandardizedLatents, fit_latent_normalizer
from dinowm_rl.data.windows import FrameskipWindows, split_episodes

__all__ = [
    "DatasetSpec", "FrameskipWindows", "LatentCache", "Normalizer", "StandardizedLatents", "TrajectoryDataset",
    "build_latent_cache", "fit_latent_normalizer", "generate_dataset", "split_episodes",
]
