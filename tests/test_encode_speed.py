"""Smoke run of benchmarks/encode_speed.py at tiny sizes (no timing assertions)."""
import importlib.util
import json
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "encode_speed.py"


def test_encode_speed_prints_json_per_encoder(capsys):
    spec = importlib.util.spec_from_file_location("benchmarks_encode_speed", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert "timm:vit_small_patch16_224" in module.default_encoders() and "r3m" in module.default_encoders()
    module.main(["--encoders", "resnet18,r3m", "--frames", "2", "--batch", "2",
                 "--resolution", "32", "--devices", "cpu", "--threads", "2"])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    out = json.loads(lines[-1])
    assert set(out["cpu"]) == {"resnet18", "r3m"} and out["threads"] == 2
    for row in out["cpu"].values():
        assert row["frames_per_s"] > 0 and (row["tokens"], row["emb_dim"], row["resolution"]) == (1, 512, 32)
