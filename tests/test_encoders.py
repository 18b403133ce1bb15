"""Every encoder family: token shapes, frozen modules, checkpoints in their official layouts
loaded by path (outputs equal to the source model's), uint8 vs float input, cache keys, errors,
and the encoder ablation recipe end to end (a patch encoder and a 1-token encoder)."""
import functools
import json
from pathlib import Path

import pytest
import torch

from dinowm_rl.encoders import ENCODERS, EncoderInfo, make_encoder
from dinowm_rl.encoders.dinov2 import VARIANTS
from dinowm_rl.errors import CheckpointError, ConfigError, UnknownNameError, WeightsUnavailableError
from helpers import TINY, load_recipe, tiny_settings

FRAMES = torch.randint(0, 256, (2, 40, 40, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
TIMM_TINY = "timm:vit_tiny_patch16_224"
#: name -> (build options, tokens N, width E, feature); tiny resolutions keep the tests fast
SMALL = {
    "dinov2_vits14": (dict(resolution=28), 4, 384, "patch"),
    "dinov2_vits14_reg": (dict(resolution=28), 4, 384, "patch"),
    "dino_cls": (dict(resolution=28), 1, 384, "cls"),
    "resnet18": (dict(resolution=32), 1, 512, "pooled"),
    "r3m": (dict(resolution=32), 1, 512, "pooled"),
    TIMM_TINY: (dict(resolution=32), 4, 192, "patch"),
    "pixels": (dict(resolution=32, grid=8, blur=2.0), 1, 192, "pixels"),
}


@functools.lru_cache(maxsize=None)
def built(name: str):
    """One random-weight (seed 0) encoder per name, shared by the tests of this file."""
    return make_encoder(name, weights="random", seed=0, **SMALL[name][0])


def test_every_name_is_registered():
    names = ENCODERS.names()
    assert {f"dinov2_{v}" for v in VARIANTS} | {"dino_cls", "resnet18", "r3m", "timm:<model>"} <= set(names)
    assert {"vits14", "vitb14", "vitl14", "vitg14", "vits14_reg", "vitb14_reg", "vitl14_reg", "vitg14_reg"} == set(VARIANTS)


@pytest.mark.parametrize("name", list(SMALL))
def test_token_shapes_and_frozen(name):
    enc = built(name)
    _, n, e, feature = SMALL[name]
    tokens = enc(FRAMES)
    assert tokens.shape == (2, n, e) and (enc.num_patches, enc.emb_dim, enc.info.feature) == (n, e, feature)
    assert not tokens.requires_grad
    enc.train()  # frozen: stays in eval mode, whatever the caller asks
    assert not any(m.training for m in enc.modules())
    assert not any(p.requires_grad for p in enc.parameters())


def test_a_larger_variant_on_the_meta_device():
    """Larger sizes are built on the meta device in tests (no memory, no init): shapes only."""
    with torch.device("meta"):
        enc = make_encoder("dinov2_vitb14_reg", resolution=28, weights="random")
        tokens = enc(torch.zeros(2, 28, 28, 3, dtype=torch.uint8))
    assert tokens.shape == (2, 4, 768) and enc.vit.num_prefix_tokens == 5  # CLS + 4 registers


def test_every_dinov2_architecture_exists_in_timm():
    import timm

    assert all(timm.is_model(arch) for arch, _ in VARIANTS.values())


@pytest.mark.parametrize("name", ["dinov2_vits14", "resnet18", TIMM_TINY])
def test_float_input_in_zero_one_gives_the_same_tokens_as_uint8(name):
    enc = built(name)
    assert torch.equal(enc(FRAMES), enc(FRAMES.float() / 255.0))
    with pytest.raises(TypeError, match="uint8"):
        enc(FRAMES.long())


def test_untrained_r3m_and_resnet18_from_one_seed_are_the_same_network():
    """What the encoder ablation's table says of its random-weight R3M and ResNet-18 rows."""
    imagenet = dict(mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225))  # resnet18.yaml; R3M's own
    r3m = make_encoder("r3m", resolution=32, weights="random", seed=3)
    resnet = make_encoder("resnet18", resolution=32, weights="random", seed=3, **imagenet)
    assert torch.equal(r3m(FRAMES), resnet(FRAMES))
    assert not torch.equal(resnet(FRAMES), make_encoder("resnet18", resolution=32, weights="random", seed=4,
                                                        **imagenet)(FRAMES))


def test_cls_token_is_the_final_norm_cls_of_the_same_model():
    patch, cls = built("dinov2_vits14"), built("dino_cls")  # same architecture and seed: same weights
    tokens = patch.vit.forward_features(patch.preprocess(FRAMES))
    torch.testing.assert_close(cls(FRAMES), tokens[:, :1])
    torch.testing.assert_close(patch(FRAMES), tokens[:, 1:])


# -- checkpoints in each family's official layout, loaded by path ---------------------------------
def test_dinov2_official_layout_with_registers(tmp_path):
    src = built("dinov2_vits14_reg")
    state = {k: v.clone() for k, v in src.vit.state_dict().items()}
    # timm -> official: registers named register_tokens, the class position folded out of cls_token
    p0 = torch.randn(1, 1, 384, generator=torch.Generator().manual_seed(1))
    state["register_tokens"] = state.pop("reg_token")
    state["cls_token"] = state["cls_token"] - p0
    state["pos_embed"] = torch.cat([p0, state["pos_embed"]], dim=1)
    state["mask_token"] = torch.zeros(1, 384)
    path = tmp_path / "dinov2_vits14_reg4_pretrain.pth"
    torch.save(state, path)
    loaded = make_encoder("dinov2_vits14_reg", resolution=28, weights=str(path))
    assert loaded.info.weights_id.startswith(f"file:{path}@") and loaded.info.pretrained
    torch.testing.assert_close(loaded(FRAMES), src(FRAMES))


def test_resnet18_torchvision_layout(tmp_path):
    import torchvision

    torch.manual_seed(3)
    src = torchvision.models.resnet18().eval()  # with its 1000-way classifier, as released
    path = tmp_path / "resnet18-f37072fd.pth"
    torch.save(src.state_dict(), path)
    enc = make_encoder("resnet18", resolution=32, weights=str(path))
    src.fc = torch.nn.Identity()
    with torch.no_grad():
        expected = src(enc.preprocess(FRAMES))  # the global pooled feature
    torch.testing.assert_close(enc(FRAMES), expected[:, None])
    assert (enc(FRAMES) - built("resnet18")(FRAMES)).abs().max() > 1e-3  # loading replaced the init


def test_resnet_stage_grid_tokens_are_the_stage_map_pooled(tmp_path):
    """``layer``/``grid``: stage ``layer``'s map, average-pooled to ``grid x grid`` row-major tokens,
    computed with the weights of a saved checkpoint; later stages are dropped, not run."""
    import torchvision

    torch.manual_seed(5)
    src = torchvision.models.resnet18().eval()
    path = tmp_path / "resnet18.pth"
    torch.save(src.state_dict(), path)
    enc = make_encoder("resnet18", resolution=64, weights=str(path), layer=3, grid=2)
    frames = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        x = enc.preprocess(frames)
        stage3 = src.layer3(src.layer2(src.layer1(src.maxpool(src.relu(src.bn1(src.conv1(x)))))))  # (2, 256, 4, 4)
    tokens = enc(frames)
    assert tokens.shape == (2, 4, 256) and (enc.info.feature, enc.info.num_patches, enc.info.emb_dim) == ("grid", 4, 256)
    torch.testing.assert_close(tokens[:, 1], stage3[:, :, :2, 2:].mean((2, 3)))  # row 0, column 1: top right
    torch.testing.assert_close(tokens[:, 2], stage3[:, :, 2:, :2].mean((2, 3)))  # row 1, column 0: bottom left
    assert not any(k.startswith("net.layer4") for k in enc.state_dict())


def test_resnet_stage_and_grid_enter_the_cache_key_and_are_checked():
    keys = {make_encoder("resnet18", resolution=64, weights="random", layer=layer, grid=grid).info.cache_key()
            for layer, grid in [(4, 1), (4, 2), (3, 2), (2, 4)]}
    assert len(keys) == 4  # no two features share a latent cache
    pooled = make_encoder("resnet18", resolution=64, weights="random").info
    assert (pooled.feature, pooled.arch) == ("pooled", "resnet18")  # the paper's feature keeps its earlier key
    with pytest.raises(ConfigError, match=r"encoder.grid'=3 exceeds the 2x2 map of stage 4"):
        make_encoder("resnet18", resolution=64, weights="random", grid=3)
    with pytest.raises(ConfigError, match=r"encoder.layer'=5 must be 1, 2, 3 or 4"):
        make_encoder("resnet18", resolution=64, weights="random", layer=5)
    with pytest.raises(ConfigError, match=r"encoder.grid' must be a positive integer"):
        make_encoder("resnet18", resolution=64, weights="random", grid=0)


def test_r3m_official_layout(tmp_path):
    """R3M's model.pt: {"r3m": DataParallel(R3M).state_dict()}, trunk under module.convnet.*."""
    import torchvision
    from torchvision import transforms

    torch.manual_seed(4)
    convnet = torchvision.models.resnet18()
    convnet.fc = torch.nn.Identity()  # as R3M builds it
    convnet.eval()
    r3m_state = {f"module.convnet.{k}": v for k, v in convnet.state_dict().items()}
    r3m_state["module.lang_enc.model.embeddings.word_embeddings.weight"] = torch.randn(8, 4)
    r3m_state["module.lang_rew.pred.0.weight"] = torch.randn(4, 4)
    path = tmp_path / "model.pt"
    torch.save({"r3m": r3m_state, "global_step": 7}, path)
    enc = make_encoder("r3m", resolution=40, weights=str(path))  # 40 px frames: no resize
    # R3M's own forward: [0, 255] float pixels, / 255, ImageNet normalisation, convnet
    obs = FRAMES.permute(0, 3, 1, 2).float()
    normlayer = transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225])
    with torch.no_grad():
        expected = convnet(normlayer(obs / 255.0))
    torch.testing.assert_close(enc(FRAMES), expected[:, None])
    with pytest.raises(ConfigError, match="encoder.mean"):
        make_encoder("r3m", resolution=40, weights="random", mean=(0.5, 0.5, 0.5))


def test_timm_layout(tmp_path):
    import timm

    torch.manual_seed(5)
    src = timm.create_model("vit_tiny_patch16_224", pretrained=False, img_size=32).eval()  # with its head
    path = tmp_path / "vit_tiny.pth"
    torch.save(src.state_dict(), path)
    enc = make_encoder(TIMM_TINY, resolution=32, weights=str(path))
    with torch.no_grad():
        expected = src.forward_features(enc.preprocess(FRAMES))[:, src.num_prefix_tokens:]
    torch.testing.assert_close(enc(FRAMES), expected)
    assert enc.info.mean == (0.5, 0.5, 0.5)  # the model's pretrained normalisation by default
    with pytest.raises(CheckpointError, match="vit_tiny.pth"):  # a ViT file is no ResNet
        make_encoder("resnet18", resolution=32, weights=str(path))


# -- cache keys and checkpoint records -----------------------------------------------------------
def test_cache_key_differs_across_encoders_and_feature_kinds():
    keys = {name: built(name).info.cache_key() for name in SMALL}
    assert len(set(keys.values())) == len(keys)
    # the same model, CLS instead of patch tokens (and nothing else) is another cache
    patch = built("dinov2_vits14").info
    cls = EncoderInfo(**{**patch.__dict__, "feature": "cls", "num_patches": 1})
    assert cls.cache_key() != patch.cache_key()
    small, base = (EncoderInfo(**{**built("dino_cls").info.__dict__, "arch": a}) for a in ("dinov2_vits14", "dinov2_vitb14"))
    assert small.cache_key() != base.cache_key()  # dino_cls sizes never share latents
    # DINOv2 patch caches written before feature kinds existed keep their folder
    assert patch.cache_key() == "dinov2_vits14-28px-a1b2ca9c312d"
    assert keys[TIMM_TINY].startswith("timm_vit_tiny_patch16_224-32px-")


def test_checkpoint_records_match_by_cache_key():
    info = built("dinov2_vits14").info
    assert info.matches(info.describe())
    assert not built("dino_cls").info.matches(info.describe())
    legacy = {"name": info.name, "weights_id": info.weights_id, "resolution": info.resolution}
    assert info.matches(legacy) and not built("resnet18").info.matches(legacy)


# -- errors ----------------------------------------------------------------------------------------
def test_resolution_errors_name_the_key_and_nearest_values():
    with pytest.raises(ConfigError, match=r"encoder\.resolution.*42 or 56"):
        make_encoder("dinov2_vits14", resolution=50, weights="random")
    with pytest.raises(ConfigError, match=r"encoder\.resolution.*16 or 32"):
        make_encoder(TIMM_TINY, resolution=30, weights="random")


def test_unknown_names_and_variants():
    with pytest.raises(UnknownNameError, match="dino_cls"):
        make_encoder("nope")
    with pytest.raises(UnknownNameError, match="timm model"):
        make_encoder("timm:not_a_model_at_all")
    with pytest.raises(ConfigError, match=r"encoder\.variant.*vitg14_reg"):
        make_encoder("dino_cls", variant="vitz14", weights="random")


@pytest.mark.parametrize("name, file", [("resnet18", "resnet18-f37072fd.pth"), ("r3m", "r3m_18.pt")])
def test_offline_hub_error_names_the_url_and_both_ways_out(monkeypatch, name, file):
    def offline(url, *args, **kwargs):
        raise OSError("network unreachable")

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", offline)
    with pytest.raises(WeightsUnavailableError) as err:
        make_encoder(name, resolution=32, weights="hub")
    msg = str(err.value)
    assert f"/{file}" in msg and f"encoder.weights=/path/to/{file}" in msg and "encoder.weights=random" in msg


def test_offline_timm_hub_error(monkeypatch):
    import timm.models._builder as builder

    def offline(*args, **kwargs):
        raise OSError("network unreachable")

    monkeypatch.setattr(builder, "load_pretrained", offline)
    with pytest.raises(WeightsUnavailableError) as err:
        make_encoder(TIMM_TINY, resolution=32, weights="hub")
    msg = str(err.value)
    assert "timm/vit_tiny_patch16_224" in msg and "encoder.weights=/path/to/" in msg and "encoder.weights=random" in msg


def test_missing_file_names_it_and_the_ways_out(tmp_path):
    with pytest.raises(CheckpointError, match=r"missing\.pt.*encoder\.weights=random"):
        make_encoder("r3m", resolution=32, weights=str(tmp_path / "missing.pt"))


def test_config_picks_encoder_options_and_checks_them(tmp_path):
    from dinowm_rl import pipeline

    cfg = tiny_settings(tmp_path, "encoder=dino_cls", "encoder.variant=vits14_reg")
    assert cfg.encoder_options == {"variant": "vits14_reg"} and cfg.encoder.mean == [0.5, 0.5, 0.5]
    pipeline.preflight(cfg)
    with pytest.raises(ConfigError, match=r"encoder\.bogus"):
        pipeline.preflight(tiny_settings(tmp_path, "encoder=timm", "+encoder.bogus=1"))
    default_res = tiny_settings(tmp_path, "encoder=resnet18", "encoder.resolution=null")
    assert pipeline.build_encoder(default_res).info.resolution == 224  # null: the encoder's default
    # the encoder's own value checks run in preflight, before any work, and read no weights file
    with pytest.raises(ConfigError, match=r"encoder\.resolution'=64 must be a multiple of 14.*56 or 70"):
        pipeline.preflight(tiny_settings(tmp_path, "encoder=dinov2_vits14", "encoder.resolution=64",
                                         f"encoder.weights={tmp_path}/missing.pth"))
    with pytest.raises(ConfigError, match=r"encoder\.grid"):
        pipeline.preflight(tiny_settings(tmp_path, "encoder=resnet18", "encoder.resolution=32", "encoder.grid=9"))
    pipeline.preflight(tiny_settings(tmp_path, "encoder.name=dinov2_vitg14", "encoder.resolution=28"))  # meta: no 1B weights


# -- the ablation recipe, end to end: two 1-token encoders (R3M, ResNet-18) ----------------------
def test_encoder_ablation_end_to_end(tmp_path):
    from dinowm_rl import pipeline
    from dinowm_rl.train import load_checkpoint

    out = tmp_path / "ablation"
    overrides = [*TINY, "env=point", f"out_dir={out}", f"data.dir={tmp_path}/data", "data.n_episodes=4", "data.steps=20",
                 "eval.n_episodes=1", "eval.parallel=1", "eval.video_episodes=0"]
    with pytest.raises(ConfigError, match=r"dino_cls"):  # a row's encoder refuses 32 px: nothing runs
        load_recipe("encoder_ablation").run([*overrides, "encoder.resolution=32"], encoders=["r3m", "dino_cls"])
    assert not out.exists() and not (tmp_path / "data").exists()
    table = load_recipe("encoder_ablation").run([*overrides, "eval.visual_only=true"], encoders=["r3m", "resnet18"])
    assert [r["encoder"] for r in table] == ["r3m", "resnet18"]
    assert [(r["feature"], r["tokens"], r["emb_dim"]) for r in table] == [("pooled", 1, 512)] * 2
    assert table[0]["random_success_rate"] == table[1]["random_success_rate"]  # the encoder plays no part
    assert table[1]["oracle_success_rate"] is None and all(r["weights"] == "random:seed=0" for r in table)
    md = (out / "encoder_ablation.md").read_text()
    assert "| R3M |" in md and "| ResNet |" in md and "UNTRAINED" in md and "random actions" in md
    assert "untrained from the same seed they are the same network" in md and "| visual cost only |" in md
    assert all(0 <= r["visual_only_success_rate"] <= 1 for r in table)
    assert "Wilson 95 % intervals" in md and all(r["ci95_low"] <= r["success_rate"] <= r["ci95_high"]
                                                and r["n_episodes"] == 1 and r["train_s"] > 0 for r in table)
    assert (out / "encoder_ablation.csv").read_text().startswith("encoder,paper_row,feature,tokens,emb_dim")
    assert len(json.loads((out / "encoder_ablation.json").read_text())["rows"]) == 2
    assert (out / "encoder_ablation.png").stat().st_size > 0
    # the predictor adapted to one 512-d token per frame
    last = Path(table[0]["out_dir"]) / "checkpoints" / "last.pt"
    ckpt = load_checkpoint(last, mmap=True)
    assert (ckpt["world_model_config"]["num_patches"], ckpt["world_model_config"]["emb_dim"]) == (1, 512)
    assert ckpt["encoder"]["feature"] == "pooled" and ckpt["encoder"]["arch"] == "r3m_resnet18"
    # one dataset, one latent cache per encoder
    assert len([p for p in (tmp_path / "data" / "latents").iterdir() if not p.name.startswith(".")]) == 2
    # a checkpoint refuses another encoder's latents, and another encoder config
    with pytest.raises(CheckpointError, match="trained on encoder latents"):
        pipeline.load_world_model(last, encoder=built("resnet18"))
    row = tiny_settings(tmp_path, "env=point", "encoder=dino_cls", f"out_dir={out}/r3m", "stages=[evaluate]",
                        f"data.dir={tmp_path}/data", "data.n_episodes=4", "data.steps=20")
    with pytest.raises(CheckpointError, match=r"encoder\.name.*encoder\.variant"):
        pipeline.preflight(row)
