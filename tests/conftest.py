import logging
import os

# The suite runs in pytest-xdist worker processes (`-n logical` in pyproject's addopts: one per core).
# Each worker, and every recipe subprocess a test starts (they inherit the environment), gets its
# share of the cores, so that workers do not oversubscribe them; alone (`-n 0`), torch gets two.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
THREADS = 2 if _WORKERS == 1 else max(1, (os.cpu_count() or 1) // _WORKERS)
os.environ["OMP_NUM_THREADS"] = str(THREADS)

import pytest  # noqa: E402
import torch  # noqa: E402

logging.getLogger("torchrl").setLevel(logging.WARNING)
torch.set_num_threads(THREADS)

#: module-scoped fixtures that run a whole recipe: every test using one goes to the same xdist worker
#: (`--dist loadgroup`), so that each is built once, not once per worker that gets one of its tests
SHARED_RUN_FIXTURES = ("ddp_runs", "trained")


def pytest_collection_modifyitems(items):
    for item in items:
        for name in SHARED_RUN_FIXTURES:
            if name in getattr(item, "fixturenames", ()):
                item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}.{name}"))


@pytest.fixture
def tiny_wm_config():
    from dinowm_rl.models import WorldModelConfig

    return WorldModelConfig(emb_dim=8, num_patches=4, history=3, action_dim=4, proprio_dim=2,
                            depth=2, heads=2, dim_head=4, mlp_dim=16, dropout=0.0)
