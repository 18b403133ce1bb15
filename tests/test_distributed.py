"""torchrun DDP on CPU (gloo, 2 processes, tiny sizes): the same parameters as one process with the
same global batch and seed, one set of outputs, resume after a stop between epochs, and evaluation
episodes shared among the ranks with the same rows as one process."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dinowm_rl.train.distributed import World, world_from_env
from helpers import TINY, tiny_settings

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "dinowm.py"
#: dropout 0 (each rank draws its own masks), global batch 8 = 2 ranks x 4, four steps per epoch;
#: one episode per planning batch, so that each rank plans one of the two
DDP_TINY = [*TINY, "model.dropout=0", "train.batch_size=8", "train.max_steps_per_epoch=4", "eval.parallel=1"]
#: the tolerance on every parameter: gloo sums the two ranks' gradients in another order than one
#: process sums the batch, so parameters agree to float32 rounding (measured: 1.2e-7 after 8 steps;
#: one epoch moves them by 2e-3)
ATOL = 1e-5


def run(tmp: Path, out: str, *overrides: str, ranks: int = 1) -> subprocess.CompletedProcess:
    launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}"]
                if ranks > 1 else [sys.executable])
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([*launcher, str(RECIPE), *DDP_TINY, f"out_dir={tmp}/{out}", f"data.dir={tmp}/data",
                           *overrides], capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    return done


def run_here(tmp: Path, out: str, *overrides: str) -> dict:
    """One process, in this one (no second import of torch and TorchRL), on one thread like the ranks."""
    from hydra import compose, initialize_config_dir

    from helpers import CONF, load_recipe

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[*DDP_TINY, f"out_dir={tmp}/{out}", f"data.dir={tmp}/data", *overrides])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return load_recipe("dinowm").run(cfg)
    finally:
        torch.set_num_threads(threads)


def params(tmp: Path, out: str) -> dict:
    return torch.load(tmp / out / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)["model"]


def max_difference(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].float() - b[k].float()).abs().max()) for k in a)


@pytest.fixture(scope="module")
def ddp_runs(tmp_path_factory):
    """Two torchrun launches (each costs its ranks' imports: about 30 s here); the one-process runs
    they are compared with run in this process."""
    tmp = tmp_path_factory.mktemp("ddp")
    # two ranks generate (rank 0), encode (rank 0) and train one epoch, then stop
    run(tmp, "ddp", "stages=[generate,encode,train]", "train.epochs=1", ranks=2)
    after_one = params(tmp, "ddp")
    # ... and resume for the second epoch, then evaluate, the ranks sharing the episodes
    run(tmp, "ddp", "stages=[train,evaluate]", "train.epochs=2", "train.resume=true", ranks=2)
    run_here(tmp, "single_one", "stages=[train]", "train.epochs=1")  # one process, the same global batch
    run_here(tmp, "single", "stages=[train]", "train.epochs=2")  # ... two epochs without a stop
    run_here(tmp, "single_eval", "stages=[evaluate]", f"eval.checkpoint={tmp}/ddp/checkpoints/last.pt")
    return tmp, after_one


def test_two_ranks_train_the_same_parameters_as_one_process(ddp_runs):
    tmp, after_one = ddp_runs
    assert max_difference(after_one, params(tmp, "single")) > 100 * ATOL  # a second epoch moves them: the check can fail
    assert max_difference(after_one, params(tmp, "single_one")) < ATOL


def test_resume_after_a_stop_between_epochs_reaches_the_uninterrupted_parameters(ddp_runs):
    """The resumed two-rank run ends where one process training both epochs without a stop ends
    (which two ranks without a stop reach too: the test above, at each epoch)."""
    tmp, _ = ddp_runs
    assert max_difference(params(tmp, "ddp"), params(tmp, "single")) < ATOL
    payload = torch.load(tmp / "ddp" / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    assert payload["epoch"] == 2 and len(payload["torch_rng_per_rank"]) == 2


def test_only_rank_zero_writes_outputs(ddp_runs):
    tmp, _ = ddp_runs
    out = tmp / "ddp"
    results = json.loads((out / "results.json").read_text())
    assert results["n_episodes"] == 2
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["last.pt", "world_model.json",
                                                                       "world_model.safetensors"]
    assert not list(out.rglob("*.tmp*")) and len(list(out.glob("results*.json"))) == 1
    rows = (out / "logs" / "train" / "scalars" / "train" / "loss.csv").read_text().strip().splitlines()
    assert len(rows) == 8  # one row per global step of the two epochs, written by rank 0 alone


def test_ranks_sharing_the_episodes_give_one_process_rows(ddp_runs):
    tmp, _ = ddp_runs
    shared = json.loads((tmp / "ddp" / "results.json").read_text())
    alone = json.loads((tmp / "single_eval" / "results.json").read_text())
    for key in ("episodes", "oracle_episodes", "random_episodes", "success_rate", "oracle_success_rate"):
        assert shared[key] == alone[key], key
    assert [e["episode"] for e in shared["episodes"]] == [0, 1]


def test_ranks_encode_their_shares_of_the_latent_cache(ddp_runs):
    """Rank 0 encodes batches 0, 2, 4 and rank 1 batches 1, 3, 5 (32 frames each): every row equals
    the encoder's output in this process."""
    from dinowm_rl import pipeline
    from dinowm_rl.data import TrajectoryDataset
    from dinowm_rl.data.latent_cache import open_latent_cache

    tmp, _ = ddp_runs
    settings = tiny_settings(tmp)  # data.dir = tmp/data, the encoder of every run above
    encoder = pipeline.build_encoder(settings, "cpu")
    dataset = TrajectoryDataset(tmp / "data")
    cache = open_latent_cache(dataset, encoder)
    rows = torch.tensor([0, 31, 32, 63, 70, len(dataset) - 1])  # encoded by rank 0, 0, 1, 1, 0, 1
    with torch.no_grad():
        expected = encoder(dataset.pixels[rows]).float()
    assert torch.allclose(cache[rows], expected, atol=2e-2, rtol=1e-2)
    assert bool((cache[rows].abs().amax(dim=(1, 2)) > 0).all())


def test_world_without_torchrun_is_one_process(monkeypatch):
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(key, raising=False)
    world = world_from_env()
    assert world == World() and world.is_main and not world.distributed
    assert world.sum([1.5, 2.0]) == [1.5, 2.0] and world.gather("x") == ["x"]
    monkeypatch.setenv("RANK", "3")
    monkeypatch.setenv("WORLD_SIZE", "4")
    assert world_from_env().shard(torch.arange(10)).tolist() == [3, 7]


class _OneOfTwo(World):
    """Rank 1 of 2 whose gather returns only its own part (what it computed, before merging)."""

    def gather(self, obj):
        return [obj]


def test_each_rank_plans_only_its_share_of_the_episodes():
    from dinowm_rl.envs import make_env
    from dinowm_rl.evaluation.protocol import random_goal_episodes
    from dinowm_rl.evaluation.runner import run_oracle_protocol
    from dinowm_rl.planners.oracle import OracleConfig

    def point():
        return make_env("point", render_size=8)

    episodes = random_goal_episodes(point(), 5, seed=0)
    rows = run_oracle_protocol(point, point(), episodes, budget_tokens=1, frameskip=2,
                               config=OracleConfig(horizon=1, num_candidates=4, top_k=2, optim_steps=1, seed=0),
                               progress=False, world=_OneOfTwo(rank=1, world_size=2))
    assert [r["episode"] for r in rows["episodes"]] == [episodes[1].index, episodes[3].index]
