"""Process-level runtime settings that make CPU planning and training fast.

glibc serves every allocation above its mmap threshold (128 KiB, adapting up to 32 MiB) with
a fresh ``mmap`` and returns it on free, so each reuse page-faults and the kernel zeroes the
pages again. A CEM iteration allocates and frees tens of MB per predictor call; on these CPUs
that cost as much as the matmuls (quick-size predictor, CEM 64 x 4 over 10 episodes: 18.1 s ->
8.1 s per plan, system time 79 s -> 5 s; paper-size anchor in fp32: 33.7 s -> 23.3 s). ``mallopt`` cannot raise the threshold past 32 MiB, the
``MALLOC_MMAP_THRESHOLD_`` environment variable can, and glibc reads it only at start-up:
entry points therefore re-execute themselves once with it set.

Also here: :func:`worker_context`, how worker processes start, and :func:`release_at_exit`, their
exit hook.
"""
from __future__ import annotations

import atexit
import gc
import multiprocessing
import os
import sys
from typing import Callable

TUNED_ENV = {"MALLOC_MMAP_THRESHOLD_": str(4 << 30)}  # keep blocks < 4 GiB in the heap
OPT_OUT = "DINOWM_DEFAULT_MALLOC"  # set to 1 to keep glibc's defaults


def malloc_tuned() -> bool:
    return all(os.environ.get(k) == v for k, v in TUNED_ENV.items())


def reexec_with_tuned_malloc() -> None:
    """Restart the current script with :data:`TUNED_ENV` unless already set or opted out.

    Call it first thing in a script's ``__main__`` block; it never returns when it restarts.
    """
    if malloc_tuned() or os.environ.get(OPT_OUT) == "1" or not sys.platform.startswith("linux"):
        return
    if not sys.argv or not sys.argv[0] or sys.argv[0] == "-c":
        return  # interactive or `python -c`: nothing to re-run
    env = {**os.environ, **TUNED_ENV}
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)


def native_bf16(device) -> bool:
    """Whether ``device`` runs bf16 matmuls natively: CUDA, or a CPU with avx512_bf16 or AMX."""
    import torch

    if torch.device(device).type == "cuda":
        return True
    try:
        flags = open("/proc/cpuinfo").read()
    except OSError:  # not Linux: do not guess
        return False
    return " avx512_bf16" in flags or " amx_bf16" in flags


def resolve_precision(precision: str, device) -> str:
    """``auto`` -> ``bf16`` where :func:`native_bf16`, else ``fp32``; other values unchanged.

    Examples:
        >>> resolve_precision("fp32", "cpu")
        'fp32'
    """
    if precision != "auto":
        return precision
    return "bf16" if native_bf16(device) else "fp32"


#: what the worker processes' server imports once (see :func:`worker_context`): the roll-out and
#: data-collection workers' own modules, with torch, TorchRL and the env registry under them
WORKER_PRELOAD = ("dinowm_rl.envs.rollouts", "dinowm_rl.data.dataset")
WORKER_START_ENV = "DINOWM_WORKER_START_METHOD"  # set to spawn for fresh interpreters (the earlier way)


def worker_context() -> multiprocessing.context.BaseContext:
    """The start method of every worker pool here (roll-out workers, data collection): ``forkserver``.

    Each worker is forked from a server process that imported :data:`WORKER_PRELOAD` once and did
    nothing else, so a worker starts in milliseconds, where a spawned one imports torch, tensordict
    and TorchRL again (10-15 s of CPU each on a 2-core machine). With either method a worker runs
    the calling script's top level once more, as ``__mp_main__`` (Python's rule; its ``__main__``
    block does not run); torch, TorchRL and this library are loaded already, so that costs only
    the script's other imports.
    The server has run no torch op, opened no OpenGL/EGL context and holds no thread pool, so a
    worker inherits none of them, as with ``spawn`` (forking the calling process itself would
    inherit them, which is unsafe). The server starts on the first pool and serves every later one
    of this process. Where ``forkserver`` does not exist (Windows), or with the environment variable
    ``DINOWM_WORKER_START_METHOD=spawn``, ``spawn``: the results are the same either way.

    A worker knows only what the preloaded modules import: an env registered at run time in the
    calling process is unknown there, as in a spawned worker (the pools then fall back to this
    process, saying so).

    Examples:
        >>> worker_context().get_start_method() in ("forkserver", "spawn")
        True
    """
    method = os.environ.get(WORKER_START_ENV, "forkserver")
    if method not in ("forkserver", "spawn"):
        from dinowm_rl.errors import ConfigError

        raise ConfigError(f"environment variable {WORKER_START_ENV}={method!r}: use forkserver (the default) or spawn")
    if method == "spawn" or "forkserver" not in multiprocessing.get_all_start_methods():  # Windows: spawn
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(WORKER_PRELOAD))  # not __main__: the server itself never runs the script
    return context


def release_at_exit(release: Callable[[], None]) -> None:
    """When this process exits, call ``release`` (which drops what a worker process holds, such as
    its env) and collect garbage, before the interpreter tears its modules down.

    A pymunk space and its bodies reference each other, so only the garbage collector frees them.
    Left to the interpreter's last collection, which runs after module globals are cleared, the
    space's finalizer finds pymunk's own globals gone and prints ``Exception ignored from callback
    for ffi.gc ... 'NoneType' object has no attribute 'new_handle'``: harmless, but a traceback in
    the log of some runs and not others (four in one main-job run: one per collecting and per
    roll-out worker). Worker initializers call this once.

    Examples:
        >>> holder = {"env": object()}
        >>> release_at_exit(holder.clear)  # at exit: holder emptied, then gc.collect()
    """
    def run() -> None:
        release()
        gc.collect()

    atexit.register(run)
