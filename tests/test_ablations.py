"""recipes/ablations.py: the paper's ablation tables as config switches on the main recipe."""
import json

import pytest

from dinowm_rl.errors import ConfigError
from helpers import TINY, load_recipe

FAST = [*TINY, "env=point", "eval.random_baseline=false", "eval.video_episodes=0", "decoder.epochs=1",
        "decoder.channels=16", "decoder.steps=2", "decoder.trajectories=1"]


def test_mask_ablation_writes_a_row_per_mask_and_history(tmp_path):
    ablations = load_recipe("ablations")
    rows = ablations.run("mask", [*FAST, f"out_dir={tmp_path}/abl", f"data.dir={tmp_path}/data"], histories=[2])
    assert [r["row"] for r in rows] == ["mask-H2", "no-mask-H2"]
    assert [r["causal_mask"] for r in rows] == [True, False] and [r["history"] for r in rows] == [2, 2]
    table = (tmp_path / "abl" / "ablation_mask.md").read_text()
    assert "| no-mask-H2 | False | 2 |" in table and "Wilson 95 % intervals" in table
    written = json.loads((tmp_path / "abl" / "ablation_mask.json").read_text())
    assert all(r["n_episodes"] == 2 and r["ci95_low"] <= r["success_rate"] <= r["ci95_high"] for r in written["rows"])
    # the no-mask rows really trained without the mask
    import torch
    payload = torch.load(tmp_path / "abl" / "no-mask-H2" / "checkpoints" / "last.pt", weights_only=True)
    assert payload["world_model_config"]["causal_mask"] is False


def test_data_scale_ablation_reports_image_metrics_per_size(tmp_path):
    rows = load_recipe("ablations").run("data_scale", [*FAST, f"out_dir={tmp_path}/abl", f"data.dir={tmp_path}/data"],
                                        sizes=[4, 6])
    assert [r["row"] for r in rows] == ["n4", "n6"] and [r["trajectories"] for r in rows] == [4, 6]
    assert all(r["ssim"] is not None and r["lpips"] is None for r in rows)
    assert (tmp_path / "data-n4").is_dir() and (tmp_path / "data-n6").is_dir()
    assert "LPIPS: not computed" in (tmp_path / "abl" / "ablation_data_scale.md").read_text()


def test_decoder_loss_ablation_is_refused_with_the_reason(tmp_path):
    with pytest.raises(ConfigError, match="detached latents"):
        load_recipe("ablations").run("decoder_loss", [*FAST, f"out_dir={tmp_path}/abl"])
