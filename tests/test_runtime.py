import os
import subprocess
import sys
from pathlib import Path

import pytest

from dinowm_rl import runtime
from dinowm_rl.errors import ConfigError


def test_reexec_sets_the_allocator_variable_once(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "execve", lambda exe, argv, env: calls.append((exe, argv, env)))
    monkeypatch.setattr(sys, "argv", ["recipes/dinowm_pusht.py", "seed=1"])
    monkeypatch.setattr(sys, "orig_argv", [sys.executable, "recipes/dinowm_pusht.py", "seed=1"])
    for key in runtime.TUNED_ENV:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.delenv(runtime.OPT_OUT, raising=False)
    runtime.reexec_with_tuned_malloc()
    assert len(calls) == 1
    exe, argv, env = calls[0]
    assert argv[1:] == ["recipes/dinowm_pusht.py", "seed=1"]
    assert all(env[k] == v for k, v in runtime.TUNED_ENV.items())

    calls.clear()
    for key, value in runtime.TUNED_ENV.items():
        monkeypatch.setenv(key, value)
    runtime.reexec_with_tuned_malloc()  # already tuned: no restart
    for key in runtime.TUNED_ENV:
        monkeypatch.delenv(key)
    monkeypatch.setenv(runtime.OPT_OUT, "1")
    runtime.reexec_with_tuned_malloc()  # opted out: no restart
    assert calls == []


ROOT = Path(__file__).resolve().parents[1]
#: the scripts that restart themselves with the tuned allocator
RESTARTING = sorted(p for folder in ("recipes", "benchmarks") for p in (ROOT / folder).glob("*.py")
                    if "reexec_with_tuned_malloc()" in p.read_text())

#: runs a script as __main__ with os.execve replaced: prints whether torch was imported at the restart
_PROBE = """
import os, runpy, sys
class Restarted(Exception):
    pass
def execve(exe, argv, env):
    raise Restarted("torch" in sys.modules)
os.execve = execve
path = sys.argv[1]
sys.argv = [path, "--help"]
sys.orig_argv = [sys.executable, path, "--help"]
try:
    runpy.run_path(path, run_name="__main__")
except Restarted as restart:
    print("torch imported before the restart" if restart.args[0] else "restarted first")
else:
    print("no restart")
"""


def test_scripts_restart_before_importing_torch():
    """A restart repeats every import done before it (torch and TorchRL: seconds): each script that
    restarts does so first."""
    assert len(RESTARTING) >= 10, RESTARTING  # the recipes and the benchmarks: the check can fail
    env = {k: v for k, v in os.environ.items() if k not in (*runtime.TUNED_ENV, runtime.OPT_OUT)}
    for script in RESTARTING:
        done = subprocess.run([sys.executable, "-c", _PROBE, str(script)], capture_output=True, text=True,
                              env=env, cwd=ROOT, timeout=300)
        assert done.stdout.strip() == "restarted first", (script.name, done.stdout, done.stderr[-2000:])


def test_worker_processes_fork_from_a_server_that_imported_the_library_not_from_this_process(monkeypatch):
    """The roll-out and collection pools (runtime.worker_context): a worker's parent is the server,
    which preloaded the workers' modules, not this process (a spawned worker's parent would be this
    process, and it would import torch again); the server serves every later pool too."""
    from concurrent.futures import ProcessPoolExecutor

    parents = set()
    for _ in range(2):
        with ProcessPoolExecutor(2, mp_context=runtime.worker_context()) as pool:
            parents |= {pool.submit(os.getppid).result() for _ in range(4)}
    assert len(parents) == 1 and os.getpid() not in parents
    monkeypatch.setenv(runtime.WORKER_START_ENV, "spawn")  # the way back: fresh interpreters, children of this process
    with ProcessPoolExecutor(1, mp_context=runtime.worker_context()) as pool:
        assert pool.submit(os.getppid).result() == os.getpid()
    monkeypatch.setenv(runtime.WORKER_START_ENV, "fork")
    with pytest.raises(ConfigError, match="DINOWM_WORKER_START_METHOD='fork': use forkserver"):
        runtime.worker_context()
