"""recipes/ablations.py: the paper's ablation tables as config switches on the main recipe."""
import json

from helpers import TINY, load_recipe

FAST = [*TINY, "env=point", "eval.random_baseline=false", "eval.video_episodes=0", "decoder.epochs=1",
        "decoder.channels=16", "decoder.steps=2", "decoder.trajectories=1"]


def test_mask_ablation_writes_a_row_per_mask_and_history(tmp_path):
    ablations = load_recipe("ablations")
    rows = ablations.run("mask", [*FAST, f"out_dir={tmp_path}/abl", f"data.dir={tmp_path}/data", "eval.visual_only=true"],
                         histories=[2])
    assert [r["row"] for r in rows] == ["mask-H2", "no-mask-H2"]
    assert [r["causal_mask"] for r in rows] == [True, False] and [r["history"] for r in rows] == [2, 2]
    table = (tmp_path / "abl" / "ablation_mask.md").read_text()
    assert "| no-mask-H2 | False | 2 |" in table and "Wilson 95 % intervals" in table
    assert "| visual cost only |" in table and all(0 <= r["visual_only_success_rate"] <= 1 for r in rows)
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


def test_decoder_loss_ablation_trains_the_decoder_with_the_predictor_both_ways(tmp_path):
    import torch

    rows = load_recipe("ablations").run("decoder_loss", [*FAST, f"out_dir={tmp_path}/abl", f"data.dir={tmp_path}/data"])
    assert [r["loss_into_predictor"] for r in rows] == [False, True]
    assert all(r["ssim"] is not None for r in rows)
    for row in rows:
        report = torch.load(f"{row['out_dir']}/checkpoints/decoder.pt", weights_only=True)["report"]
        assert report["joint"] is True and report["loss_into_predictor"] is row["loss_into_predictor"]
    assert "| decoder-loss-into-predictor | True |" in (tmp_path / "abl" / "ablation_decoder_loss.md").read_text()
