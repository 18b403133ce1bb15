import pytest
from hydra import compose, initialize_config_dir

from dinowm_rl.config import validate_config
from dinowm_rl.errors import ConfigError
from helpers import CONF


def _preset(name, *overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[f"preset={name}", *overrides])


def test_paper_preset_keeps_the_paper_sizes():
    cfg = _preset("paper")
    validate_config(cfg)
    assert (cfg.encoder.resolution, cfg.encoder.weights, cfg.model.history, cfg.model.depth, cfg.model.heads,
            cfg.model.dim_head, cfg.model.mlp_dim) == (196, "hub", 3, 6, 16, 64, 2048)
    assert (cfg.planner.horizon, cfg.planner.num_candidates, cfg.planner.top_k, cfg.planner.optim_steps) == (5, 300, 30, 30)
    assert (cfg.train.batch_size, cfg.train.epochs, cfg.train.lr_predictor, cfg.train.lr_embeddings) == (32, 100, 5e-5, 5e-4)
    assert (cfg.eval.n_episodes, cfg.env.frameskip, cfg.env.goal_offset) == (50, 5, 25)
    assert cfg.data.n_episodes == 18500 and cfg.encoder.cache is False


def test_quick_preset_says_it_is_shrunk_and_untrained():
    cfg = _preset("quick", "env=wall")
    validate_config(cfg)
    assert cfg.encoder.weights == "random" and "UNTRAINED" in cfg.preset.note
    assert cfg.encoder.resolution < 196 and cfg.planner.num_candidates < 300
    pusht = _preset("quick", "env=pusht")  # PushT's quick encoder has no weights at all, and says so
    validate_config(pusht)
    assert "UNTRAINED" not in pusht.preset.note and "no weights" in pusht.preset.note


def test_quick_preset_encodes_with_an_untrained_pooled_resnet18_and_a_chosen_encoder_wins():
    for env in ("wall", "pointmaze", "reacher"):
        cfg = _preset("quick", f"env={env}")
        assert (cfg.encoder.name, cfg.encoder.resolution, cfg.encoder.weights) == ("resnet18", 64, "random"), env
        assert list(cfg.encoder.mean) == [0.485, 0.456, 0.406]  # the group's own statistics came with it
        assert cfg.train.epochs == 20 and "ResNet-18" in cfg.preset.note
    for env in ("pusht", "wall"):
        chosen = _preset("quick", f"env={env}", "encoder=dinov2_vits14", "encoder.resolution=84")
        validate_config(chosen)
        assert (chosen.encoder.name, chosen.encoder.resolution, list(chosen.encoder.mean)) == \
            ("dinov2_vits14", 84, [0.5] * 3), env
    assert _preset("paper").encoder.name == "dinov2_vits14"  # the paper preset keeps the paper's encoder


def test_every_env_has_a_quick_encoder_file():
    """preset=quick picks encoder/quick/<env>.yaml: an env without one could not compose at quick."""
    envs = sorted(p.stem for p in (CONF / "env").glob("*.yaml"))
    assert len(envs) >= 10 and envs == sorted(p.stem for p in (CONF / "encoder" / "quick").glob("*.yaml"))
    for env in envs:
        validate_config(_preset("quick", f"env={env}"))


def test_pusht_quick_is_mediums_model_on_a_coarser_pixel_token_at_quicks_planner():
    cfg, medium, point = _preset("quick", "env=pusht"), _preset("medium", "env=pusht"), _preset("quick", "env=point")
    settings = validate_config(cfg)
    assert (cfg.encoder.name, cfg.encoder.resolution, cfg.encoder.grid, cfg.encoder.blur) == ("pixels", 64, 8, 4.0)
    assert settings.encoder.name == "pixels" and (medium.encoder.grid, medium.encoder.blur) == (16, 8.0)
    assert (cfg.data.n_episodes, cfg.data.steps, cfg.data.workers) == (medium.data.n_episodes, medium.data.steps, 2)
    assert cfg.data.n_episodes == 5 * point.data.n_episodes
    for key in ("depth", "heads", "dim_head", "mlp_dim", "latent_norm", "proprio_loss_weight", "history"):
        assert cfg.model[key] == medium.model[key], key
    assert (cfg.train.epochs, cfg.train.lr_schedule) == (medium.train.epochs // 2, "cosine")
    for key in ("horizon", "num_candidates", "top_k", "optim_steps"):  # quick's planner, not medium's
        assert cfg.planner[key] == point.planner[key], key
    assert (cfg.eval.n_episodes, cfg.eval.oracle_episodes) == (50, 10)
    # the (model, env) file is DINO-WM's on PushT only; the command line still wins over it
    assert (point.model.depth, point.model.latent_norm, point.train.lr_schedule) == (2, "none", "constant")
    assert _preset("quick", "env=pusht", "model.depth=2", "train.epochs=3").model.depth == 2
    assert _preset("quick", "env=pusht", "train.epochs=3").train.epochs == 3


def test_command_line_overrides_win_over_the_preset():
    cfg = _preset("quick", "planner.num_candidates=100", "encoder.weights=/tmp/w.pth")
    assert cfg.planner.num_candidates == 100 and cfg.encoder.weights == "/tmp/w.pth"


def test_slow_to_train_baselines_get_fewer_quick_epochs_and_paper_trains_every_model_alike():
    """At quick (model_preset/*_quick.yaml, on every env but PushT, whose five times larger quick data
    has its own epochs), DreamerV3 and IRIS train for about DINO-WM's wall time, TD-MPC2 the optimiser
    steps chosen on its tuning episodes; at paper every model trains the paper's epochs."""
    for env in ("pusht", "wall", "pointmaze"):
        quick = {m: _preset("quick", f"model={m}", f"env={env}").train.epochs
                 for m in ("dinowm", "tdmpc2", "dreamerv3", "iris")}
        if env == "pusht":  # five times the data: model_env_preset/*_pusht_quick.yaml
            assert quick == {"dinowm": 10, "tdmpc2": 1, "dreamerv3": 1, "iris": 1}, (env, quick)
        else:
            assert quick == {"dinowm": 20, "tdmpc2": 5, "dreamerv3": 4, "iris": 2}, (env, quick)
        assert len({_preset("paper", f"model={m}", f"env={env}").train.epochs
                    for m in ("dinowm", "tdmpc2", "dreamerv3", "iris")}) == 1, env


def test_every_env_evaluates_the_papers_episode_count_at_quick_and_paper():
    """50 episodes for the success-rate envs, 10 for the chamfer envs (the paper's counts), both presets;
    the simulator oracle on the first 10 at quick."""
    chamfer = {"granular", "granular_random", "rope"}
    for env in ("pusht", "pushobj", "wall", "wall_random", "pointmaze", "reacher", *sorted(chamfer)):
        for preset in ("quick", "paper"):
            cfg = _preset(preset, f"env={env}")
            assert cfg.eval.n_episodes == (10 if env in chamfer else 50), (env, preset, cfg.eval.n_episodes)
        if env not in chamfer:
            assert _preset("quick", f"env={env}").eval.oracle_episodes == 10, env


def test_medium_preset_is_pushts_pixel_model_on_five_times_the_quick_data():
    cfg = _preset("medium", "env=pusht")
    settings = validate_config(cfg)
    quick = _preset("quick", "env=point")  # quick itself: point has no env or (model, env) quick files
    assert (cfg.encoder.name, cfg.encoder.resolution, cfg.encoder.weights) == ("pixels", 64, "none")
    assert cfg.data.n_episodes == 5 * quick.data.n_episodes and cfg.data.steps == quick.data.steps
    assert (cfg.model.latent_norm, cfg.model.proprio_loss_weight) == ("scale", 1.0)
    assert cfg.model.depth == 2 * quick.model.depth == 4  # twice quick's blocks at quick's width
    assert (cfg.model.heads, cfg.model.dim_head, cfg.model.mlp_dim) == \
        (quick.model.heads, quick.model.dim_head, quick.model.mlp_dim)
    assert settings.train.lr_schedule == "cosine" and quick.train.lr_schedule == "constant"
    assert (cfg.planner.name, cfg.planner.horizon) == (quick.planner.name, quick.planner.horizon)
    assert (cfg.planner.num_candidates, cfg.planner.top_k, cfg.planner.optim_steps) == (300, 30, 10)
    assert (cfg.eval.n_episodes, cfg.eval.oracle_episodes, cfg.eval.budget) == (50, 10, quick.eval.budget)
    assert "pixels" in cfg.preset.note and "PushT only" in cfg.preset.note


@pytest.mark.parametrize("override, named", [("env=wall", "env=wall"), ("model=iris", "model=iris")])
def test_medium_preset_refuses_envs_and_models_it_was_not_measured_for(override, named):
    with pytest.raises(ConfigError, match=f"preset=medium is built and measured for (env=pusht|model=dinowm) only, "
                                          f"not {named}"):
        validate_config(_preset("medium", "env=pusht", override))
    validate_config(_preset("medium", "env=pusht", override, "preset.envs=[]", "preset.models=[]"))


SEARCH = ("horizon", "num_candidates", "top_k", "optim_steps")


# paper x wall: the paper preset with an env file that changes its search (10 iterations, not 30)
@pytest.mark.parametrize("preset, env", [("quick", "pusht"), ("quick", "wall"), ("medium", "pusht"), ("paper", "wall")])
@pytest.mark.parametrize("planner", ["cem", "cem_plan", "icem", "mppi", "gd", "oracle"])
def test_every_planner_is_one_override_away_at_every_preset(preset, env, planner):
    """`planner=NAME` alone works at every preset: each planner reads the preset's search sizes it has."""
    from dinowm_rl import pipeline

    cfg = _preset(preset, f"env={env}", f"planner={planner}")
    options = pipeline.planner_config_of(validate_config(cfg))
    search = {k: cfg.preset.search[k] for k in SEARCH}
    shared = ["horizon"] if planner == "gd" else list(SEARCH)  # gd: CEM's samples and iterations are not its sizes
    assert all(getattr(options, k) == search[k] for k in shared)
    if planner == "gd":
        assert (options.restarts, options.optim_steps) == (8, 30)


def test_a_planner_key_overrides_the_chosen_planner_and_a_search_key_every_planner():
    cfg = validate_config(_preset("quick", "planner=gd", "planner.horizon=2", "preset.search.horizon=4"))
    assert cfg.planner["horizon"] == 2
    assert validate_config(_preset("quick", "preset.search.horizon=4")).planner["horizon"] == 4
    assert validate_config(_preset("quick", "planner.num_candidates=50")).planner["num_candidates"] == 50
    with pytest.raises(ConfigError, match=r"unknown option planner\.top_k for planner=gd"):  # a user's key still counts
        from dinowm_rl import pipeline

        pipeline.planner_config_of(validate_config(_preset("quick", "planner=gd", "+planner.top_k=3")))


@pytest.mark.parametrize("override, said", [("+preset.search.samples=4", r"unknown config key 'preset\.search\.samples'"),
                                            ("preset.search.horizon=0", r"'preset\.search\.horizon' must be an integer > 0")])
def test_bad_search_sizes_are_refused_by_key(override, said):
    with pytest.raises(ConfigError, match=said):
        validate_config(_preset("quick", override))


def test_a_planner_env_preset_file_sets_one_planners_options_on_one_env_at_one_preset():
    """planner_env_preset/icem_pusht_quick.yaml: iCEM's tuned options at PushT quick only; the
    command line still wins, and other planners, envs and presets keep their defaults."""
    icem = _preset("quick", "env=pusht", "planner=icem")
    assert (icem.planner.population_decay, icem.planner.warm_start) == (1.0, False)
    for other in (_preset("quick", "env=point", "planner=icem"), _preset("medium", "env=pusht", "planner=icem")):
        assert (other.planner.population_decay, other.planner.warm_start) == (0.8, True)
    assert _preset("quick", "env=pusht", "planner=icem", "planner.warm_start=true").planner.warm_start is True
    mppi = _preset("quick", "env=pusht", "planner=mppi")
    assert (mppi.planner.temperature, mppi.planner.update_std, mppi.planner.top_k, mppi.planner.warm_start) == (0.3, True, 10, False)
    assert _preset("quick", "env=point", "planner=mppi").planner.warm_start is True  # planner/mppi.yaml's
    assert "population_decay" not in _preset("quick", "env=pusht").planner  # planner=cem: nothing added


def test_every_planner_env_preset_file_names_a_planner_an_env_and_a_preset_and_its_keys_apply():
    from dinowm_rl.pipeline import planner_config_of
    from omegaconf import OmegaConf

    names = {group: [p.stem for p in (CONF / group).glob("*.yaml")] for group in ("planner", "env", "preset")}
    files = sorted((CONF / "planner_env_preset").glob("*.yaml"))
    assert len(files) >= 2
    for path in files:
        matches = [(p, e, s) for p in names["planner"] for e in names["env"] for s in names["preset"]
                   if f"{p}_{e}_{s}" == path.stem]
        assert len(matches) == 1, f"{path.name}: not <planner>_<env>_<preset>.yaml of existing groups"
        planner, env, preset = matches[0]
        cfg = _preset(preset, f"env={env}", f"planner={planner}")
        planner_config_of(validate_config(cfg))  # every key is an option of that planner
        for key, value in OmegaConf.load(path).planner.items():
            assert cfg.planner[key] == value, (path.name, key)
