"""Tiny configs for tests, composed with hydra from the recipe's own config tree."""
from pathlib import Path

from hydra import compose, initialize_config_dir

from dinowm_rl.config import TINY_OVERRIDES  # also registers the schema the config tree composes against
from dinowm_rl.models.dinowm import DINOWM_ONLY_OVERRIDES

CONF = Path(__file__).resolve().parents[1] / "recipes" / "conf"

#: the tiny runs' overrides (their reasons are at dinowm_rl.config.TINY_OVERRIDES)
TINY = list(TINY_OVERRIDES)


#: TINY's DINO-WM-only keys, its predictor's sizes and losses (other models do not have these keys)
DINOWM_ONLY = DINOWM_ONLY_OVERRIDES


def tiny_config(tmp_path, *overrides, drop: tuple[str, ...] = ()):
    """The TINY config in ``tmp_path`` plus ``overrides``; TINY entries starting with one of
    ``drop`` are left out (e.g. ``drop=DINOWM_ONLY`` for another model)."""
    base = [o for o in TINY if not o.startswith(tuple(drop))] if drop else TINY
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[*base, f"out_dir={tmp_path}/run", f"data.dir={tmp_path}/data", *overrides])


def tiny_settings(tmp_path, *overrides):
    """The validated :class:`~dinowm_rl.config.RunConfig` of :func:`tiny_config`."""
    from dinowm_rl.config import validate_config

    return validate_config(tiny_config(tmp_path, *overrides))


def train_tiny(settings, device="cpu"):
    """Generate, encode and train through the pipeline's stage functions; returns the trainer."""
    from dinowm_rl import pipeline

    pipeline.preflight(settings)
    dataset = pipeline.generate(settings)
    encoder = pipeline.build_encoder(settings)
    pipeline.encode(settings, dataset, encoder)
    latents = pipeline.open_latents(settings, dataset, encoder)
    splits = pipeline.split(settings, dataset.n_episodes)
    return pipeline.train_world_model(settings, dataset, latents, splits, encoder, device)


RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def load_recipe(name: str = "dinowm_pusht"):
    """``recipes/<name>.py`` as a module (recipes are scripts, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"recipe_{name}", RECIPES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def adam_steps(model, loss_fn, steps: int, lr: float):
    """``steps`` Adam steps on ``loss_fn()["loss"]`` over ``model``'s parameters; returns the last
    step's loss tensor (taken before its update)."""
    import torch

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    loss = None
    for _ in range(steps):
        loss = loss_fn()["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    return loss


def planner_yaml(name: str) -> dict:
    """``recipes/conf/planner/<name>.yaml`` resolved with no preset: the planner's own defaults
    (its ``${oc.select:preset.search.KEY,DEFAULT}`` sizes fall back to DEFAULT)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(CONF / "planner" / f"{name}.yaml"), resolve=True)
