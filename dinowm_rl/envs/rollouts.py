"""Roll raw action tokens out from set simulator states, here or in worker processes.

The oracles (:class:`~dinowm_rl.planners.oracle.SimulatorCEM`,
:class:`~dinowm_rl.simulator_env.SimulatorModelEnv`) and the diagnosis score thousands of
candidate action sequences per plan by setting a true state on a copy of the real env and
running the raw actions, nothing rendered. The simulators step from Python (pymunk's
substeps, MuJoCo's control loop), so threads do not run them in parallel; a
:class:`RolloutPool` with ``workers > 1`` splits the rows into that many contiguous chunks, each
rolled out by a worker process (:func:`~dinowm_rl.runtime.worker_context`) on its own env copy, and joins them in order: the
states are the same, bit for bit, as with one process.
"""
from __future__ import annotations

import logging
import pickle
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Callable

import numpy as np

from dinowm_rl.envs.base import GoalEnv
from dinowm_rl.runtime import release_at_exit, worker_context

log = logging.getLogger(__name__)


def roll_out(env: GoalEnv, starts: np.ndarray, tokens: np.ndarray) -> np.ndarray:
    """States ``(N, T, state_dim)`` after each of the ``T`` tokens of ``tokens`` ``(N, T, f, a)``
    (``f`` raw actions each, clipped to the env's bound), row ``i`` starting from ``starts[i]``."""
    states = np.empty((*tokens.shape[:2], env.state_dim), dtype=np.float64)
    bound = env.action_max
    for i, (start, sequence) in enumerate(zip(starts, tokens)):
        env.set_state(np.array(start))  # a copy: set_state may write into its argument, rows may share one start
        for t, token in enumerate(sequence):
            for a in token:  # what GoalEnv._step does, minus the observation (no rendering)
                env._apply_action(np.clip(a, -bound, bound))
            states[i, t] = env.get_state()
    return states


_WORKER_ENV: GoalEnv | None = None  # a worker process's own env copy


def _start_worker(make_env: Callable[[], GoalEnv]) -> None:
    global _WORKER_ENV
    _WORKER_ENV = make_env()
    release_at_exit(_release_worker)


def _release_worker() -> None:
    global _WORKER_ENV
    _WORKER_ENV = None


def _worker_roll_out(starts: np.ndarray, tokens: np.ndarray) -> np.ndarray:
    return roll_out(_WORKER_ENV, starts, tokens)


class RolloutPool:
    """Copies of a real env that roll candidates out: this process (``workers=1``) or ``workers``
    worker processes (:func:`~dinowm_rl.runtime.worker_context`), started on first use and kept
    until :meth:`close`.

    Args:
        make_env: factory of the real env; with ``workers > 1`` it must be picklable (a
            module-level function or a ``functools.partial`` of one, not a lambda).
        workers: processes rolling rows out; batches of fewer than ``2 * workers`` rows run here.
            If the workers cannot start (``make_env`` fails there, e.g. for an env registered at
            run time, which a worker process does not know), a warning says so and every later
            batch runs here: the results are the same.

    Examples:
        >>> from functools import partial
        >>> from dinowm_rl.envs import make_env
        >>> pool = RolloutPool(partial(make_env, "point", render_size=8))
        >>> tokens = np.full((4, 2, 3, 2), 0.05)  # 4 candidates, 2 tokens of 3 raw actions
        >>> pool.states(np.zeros(2), tokens).shape  # one start for all rows
        (4, 2, 2)
        >>> pool.close()
    """

    def __init__(self, make_env: Callable[[], GoalEnv], workers: int = 1):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"eval.oracle_workers must resolve to a positive integer, got {workers!r}")
        if workers > 1:
            try:
                pickle.dumps(make_env)
            except (pickle.PicklingError, AttributeError, TypeError) as err:
                raise ValueError(f"{workers} rollout workers need a picklable make_env (a module-level function or "
                                 f"a functools.partial of one), got {make_env!r} ({err}); pass one, or use 1 worker.") from None
        self.make_env, self.workers = make_env, workers
        self.env = make_env()  # this process's copy: small batches, and the env's constants
        self._executor: ProcessPoolExecutor | None = None

    def states(self, starts, tokens) -> np.ndarray:
        """States ``(N, T, state_dim)`` after each token of ``tokens`` ``(N, T, f, a)`` from ``starts``
        ``(N, state_dim)``, or from one start ``(state_dim,)`` for every row."""
        tokens = np.asarray(tokens, dtype=np.float64)
        starts = np.asarray(starts, dtype=np.float64)
        starts = np.broadcast_to(starts, (len(tokens), starts.shape[-1]))
        if self.workers == 1 or len(tokens) < 2 * self.workers:
            return roll_out(self.env, starts, tokens)
        if self._executor is None:  # forked from a clean server: no torch thread state is inherited
            self._executor = ProcessPoolExecutor(self.workers, mp_context=worker_context(),
                                                 initializer=_start_worker, initargs=(self.make_env,))
        chunks = np.array_split(np.arange(len(tokens)), self.workers)
        try:
            parts = list(self._executor.map(_worker_roll_out, [starts[c] for c in chunks], [tokens[c] for c in chunks]))
        except BrokenProcessPool as err:
            log.warning("the %d roll-out worker processes failed (%s; a worker's traceback is above): rolling out in "
                        "this process from now on, with the same results. An env registered at run time is unknown "
                        "to worker processes; eval.oracle_workers=1 skips them.", self.workers, err)
            self._executor.shutdown(cancel_futures=True)
            self._executor, self.workers = None, 1
            return roll_out(self.env, starts, tokens)
        return np.concatenate(parts, axis=0)

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(cancel_futures=True)
            self._executor = None
        self.env.close()

    def __enter__(self) -> RolloutPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
