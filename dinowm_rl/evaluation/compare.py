"""Comparing results files: seeds pooled per group, groups paired over the episodes they share.

A *group* is one configuration run several times (training seeds, ``eval.seed`` sets); each run is
a ``results.json`` of ``recipes/dinowm.py``. For every group this gives the pooled success rate
with its Wilson 95 % interval, each run's rate and their spread, and the random, do-nothing and
oracle rows pooled the same way. Each group is then compared with the reference group (the first):

* **paired**, over the episodes both groups ran (matched by ``episode_key``, the hash of the start
  and goal states, never by index): the difference of success rates with Newcombe's (1998) paired
  interval and the exact McNemar test on the episodes where only one group succeeded. Pairing
  removes the episodes' own difficulty from the comparison, so it tells smaller differences apart.
* **unpaired**, over all episodes: the difference with Newcombe's hybrid score interval. This is
  the only comparison between runs on other episodes (another ``eval.seed``, or a training seed
  with its own dataset, whose ``eval.seed`` draws other states under the same indices).

For the chamfer envs (``metric: chamfer``: granular, rope), whose headline is the mean final
chamfer distance (lower is better), each group also gets that mean with its t interval, per run
and for the reference rows, and each comparison the difference of means: paired over the shared
episodes (the t interval of the per-episode differences and the Wilcoxon signed-rank test), else
Welch's interval.

Pooled intervals treat every episode as independent. Runs of other training seeds vary more than
that (PushT quick: 0.52 to 0.62 over three seeds), so read the runs' spread beside the interval.
The intervals and the test are in :mod:`dinowm_rl.evaluation.stats`.
"""
from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dinowm_rl.errors import DinoWMError
from dinowm_rl.evaluation.stats import (mcnemar_exact_p, mean_interval, newcombe_interval, paired_difference_interval,
                                       welch_interval, wilcoxon_signed_rank_p, wilson_interval)

#: what must agree between every compared run: other values would compare other tasks
PROTOCOL_KEYS = ("env", "metric", "goal_source", "sizes.eval_budget_env_steps", "sizes.goal_offset")
#: the per-episode distance a metric reports (rows' key), where it reports one
DISTANCE_OF_METRIC = {"chamfer": "chamfer_dist"}


class ResultsFileError(DinoWMError, ValueError):
    """A results file cannot be read or compared. The message names the file and the key."""


@dataclass
class RunResults:
    """The per-episode outcomes of one ``results.json``."""

    path: Path
    fields: dict  # the whole file
    keys: list[str | None]  # episode_key per planner episode (None: a file written before the keys)
    success: list[bool]
    random: list[bool]  # empty: eval.random_baseline=false
    oracle: list[bool]  # the oracle's episodes (the first oracle_n_episodes)
    do_nothing: tuple[int, int] | None  # (successes, episodes) of the start states
    #: the chamfer envs' per-episode final distances (planner, random, oracle rows) and the start
    #: states' mean over their count; empty and None for a success-only metric
    distances: list[float] = field(default_factory=list)
    random_distances: list[float] = field(default_factory=list)
    oracle_distances: list[float] = field(default_factory=list)
    do_nothing_distance: tuple[float, int] | None = None

    def get(self, dotted: str):
        value = self.fields
        for part in dotted.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        return value

    @property
    def rate(self) -> float:
        return sum(self.success) / len(self.success)


def _outcomes(path: Path, rows, name: str) -> list[bool]:
    if not isinstance(rows, list) or any(not isinstance(r, dict) or "success" not in r for r in rows):
        raise ResultsFileError(f"{path}: '{name}' is not a list of episode rows with 'success'; "
                               f"is it a results.json written by recipes/dinowm.py?")
    return [bool(r["success"]) for r in rows]


def _distances(path: Path, rows, name: str, key: str) -> list[float]:
    values = [r.get(key) for r in rows]
    bad = next((i for i, v in enumerate(values) if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v), None)
    if bad is not None:
        raise ResultsFileError(f"{path}: '{name}'[{bad}] has no number '{key}' (got {values[bad]!r}), which its "
                               f"metric reports per episode; is it a results.json written by recipes/dinowm.py?")
    return [float(v) for v in values]


def load_run(path: str | Path) -> RunResults:
    """One run's ``results.json`` (or the run folder holding it), checked for per-episode rows."""
    path = Path(path)
    if path.is_dir():
        path = path / "results.json"
    if not path.is_file():
        raise ResultsFileError(f"{path}: no such results file; give a results.json or the run folder holding one")
    try:
        fields = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ResultsFileError(f"{path}: not JSON ({err}); a results file is written whole, so this one "
                               f"is not a results.json of recipes/dinowm.py") from None
    if not isinstance(fields, dict) or "episodes" not in fields:
        raise ResultsFileError(f"{path}: no 'episodes' list; is it a results.json written by recipes/dinowm.py?")
    success = _outcomes(path, fields["episodes"], "episodes")
    if not success:
        raise ResultsFileError(f"{path}: 'episodes' is empty; the run evaluated no episode (eval.n_episodes=0?)")
    start = fields.get("start_summary") or {}
    n = fields.get("n_episodes") or len(success)
    rate = start.get("success_rate", fields.get("do_nothing_success_rate"))
    do_nothing = (round(rate * n), n) if isinstance(rate, (int, float)) and rate == rate else None
    run = RunResults(path, fields, [r.get("episode_key") for r in fields["episodes"]], success,
                     _outcomes(path, fields.get("random_episodes") or [], "random_episodes"),
                     _outcomes(path, fields.get("oracle_episodes") or [], "oracle_episodes"), do_nothing)
    key = DISTANCE_OF_METRIC.get(fields.get("metric"))
    if key is not None:
        run.distances = _distances(path, fields["episodes"], "episodes", key)
        run.random_distances = _distances(path, fields.get("random_episodes") or [], "random_episodes", key)
        run.oracle_distances = _distances(path, fields.get("oracle_episodes") or [], "oracle_episodes", key)
        mean = fields.get(f"do_nothing_{fields['metric']}_distance")
        if isinstance(mean, (int, float)) and mean == mean:
            run.do_nothing_distance = (float(mean), n)
    return run


def check_protocol(runs: list[RunResults]) -> None:
    """Every run must share :data:`PROTOCOL_KEYS`; the first mismatch is named with both files."""
    first = runs[0]
    for run in runs[1:]:
        for key in PROTOCOL_KEYS:
            if run.get(key) != first.get(key):
                raise ResultsFileError(
                    f"{key}: {first.get(key)!r} in {first.path} but {run.get(key)!r} in {run.path}; runs "
                    f"on another {key} measure another task and are not compared (give them separately)")


def _rate(successes: int, n: int) -> dict:
    return {"successes": successes, "n": n, "rate": successes / n if n else None,
            "ci95": list(wilson_interval(successes, n)) if n else None}


def _mean(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)) if values else None, "n": len(values)}


def _pooled(outcomes: list[list[bool]]) -> dict:
    """:func:`_rate` of several runs' outcome lists taken as one."""
    return _rate(sum(map(sum, outcomes)), sum(map(len, outcomes)))


@dataclass
class GroupSummary:
    """A group's pooled figures (see module doc)."""

    name: str
    runs: list[RunResults] = field(repr=False)
    pooled: dict = field(init=False)

    def __post_init__(self):
        rates = [r.rate for r in self.runs]
        pooled = _pooled([r.success for r in self.runs])
        nothing = [r.do_nothing for r in self.runs if r.do_nothing]
        self.pooled = {
            **pooled, "runs": len(self.runs), "run_rates": rates,
            "run_mean": float(np.mean(rates)), "run_std": float(np.std(rates, ddof=1)) if len(rates) > 1 else None,
            "training_seeds": sorted({r.get("seed") for r in self.runs}, key=str),
            "eval_seeds": sorted({r.get("eval_seed") for r in self.runs}, key=str),
            "planners": sorted({str(r.get("planner")) for r in self.runs}),
            "uses_simulator_state": any(bool(r.get("planner_uses_simulator_state")) for r in self.runs),
            "random": _pooled([r.random for r in self.runs]),
            "do_nothing": _rate(sum(s for s, _ in nothing), sum(n for _, n in nothing)),
            "oracle": _pooled([r.oracle for r in self.runs]),
            "distance": self._distance() if self.runs[0].distances else None,
        }

    def _distance(self) -> dict:
        """The mean final distance (chamfer envs) pooled over the runs, with its t interval."""
        values = [d for r in self.runs for d in r.distances]
        means = [float(np.mean(r.distances)) for r in self.runs]
        nothing = [r.do_nothing_distance for r in self.runs if r.do_nothing_distance]
        return {
            "key": DISTANCE_OF_METRIC[self.runs[0].get("metric")], "n": len(values), "mean": float(np.mean(values)),
            "ci95": list(mean_interval(values)), "run_means": means,
            "run_std": float(np.std(means, ddof=1)) if len(means) > 1 else None,
            "random": _mean([d for r in self.runs for d in r.random_distances]),
            "oracle": _mean([d for r in self.runs for d in r.oracle_distances]),
            "do_nothing": ({"mean": sum(m * n for m, n in nothing) / sum(n for _, n in nothing),
                            "n": sum(n for _, n in nothing)} if nothing else {"mean": None, "n": 0}),
        }


def pair_by_key(reference: list[tuple[str, bool]], other: list[tuple[str, bool]]) -> list[tuple[bool, bool]]:
    """``(reference success, other success)`` for every ``episode_key`` both lists hold, in the
    reference's order. A key repeated in both (two runs of one episode) pairs repeat by repeat.

    Examples:
        >>> pair_by_key([("a", True), ("b", False)], [("b", True), ("c", True), ("a", True)])
        [(True, True), (False, True)]
    """
    by_key: list[dict[str, list[bool]]] = [defaultdict(list), defaultdict(list)]
    for table, rows in zip(by_key, (reference, other)):
        for key, ok in rows:
            table[key].append(ok)
    return [pair for key in by_key[0] if key in by_key[1] for pair in zip(by_key[0][key], by_key[1][key])]


def paired_summary(pairs: list[tuple[bool, bool]]) -> dict:
    """The paired 2 x 2 table of ``(reference, other)`` outcomes, ``other`` minus ``reference`` with
    Newcombe's paired interval, and the exact McNemar p-value."""
    both = sum(r and o for r, o in pairs)
    other_only = sum(o and not r for r, o in pairs)
    reference_only = sum(r and not o for r, o in pairs)
    neither = len(pairs) - both - other_only - reference_only
    return {"n_pairs": len(pairs), "both": both, "other_only": other_only, "reference_only": reference_only,
            "neither": neither, "difference": (other_only - reference_only) / len(pairs),
            "ci95": list(paired_difference_interval(both, other_only, reference_only, neither)),
            "mcnemar_p": mcnemar_exact_p(other_only, reference_only)}


def paired_outcomes(reference: GroupSummary, other: GroupSummary, values: str = "success") -> tuple[list[tuple], str | None]:
    """The two groups' per-episode ``values`` (``success`` or ``distances``) over their shared
    episodes (:func:`pair_by_key`, files in the order given), and why there are none if so."""
    for run in reference.runs + other.runs:
        if any(k is None for k in run.keys):
            return [], (f"{run.path} has no episode keys (written before results recorded them); re-run it "
                        f"with stages=[evaluate] to pair it")
    outcomes = [[row for run in group.runs for row in zip(run.keys, getattr(run, values))] for group in (reference, other)]
    pairs = pair_by_key(*outcomes)
    return pairs, None if pairs else "no shared episodes (other eval.seed or another dataset's episodes)"


def compare(reference: GroupSummary, other: GroupSummary) -> dict:
    """``other`` minus ``reference``: unpaired over all episodes, and paired over the shared ones.

    ``basis`` says which one the verdict uses: ``paired`` where every episode of both groups is
    paired, otherwise ``unpaired``."""
    a, b = reference.pooled, other.pooled
    low, high = newcombe_interval(b["successes"], b["n"], a["successes"], a["n"])
    out = {"group": other.name, "reference": reference.name, "difference": b["rate"] - a["rate"],
           "unpaired_ci95": [low, high], "paired": None}
    pairs, why_not = paired_outcomes(reference, other)
    if pairs:
        out["paired"] = paired_summary(pairs)
    out["paired_note"] = why_not
    _verdict(out, complete=bool(pairs) and len(pairs) == a["n"] == b["n"])
    out["distance"] = compare_distances(reference, other) if a["distance"] and b["distance"] else None
    return out


def _verdict(out: dict, complete: bool) -> None:
    """Set ``out``'s ``basis`` (``paired`` when every episode of both groups is paired), the
    ``ci95`` of that basis and whether it excludes 0 (``distinguishable``)."""
    out["basis"] = "paired" if complete else "unpaired"
    ci = out["paired"]["ci95"] if complete else out["unpaired_ci95"]
    out["ci95"] = ci
    out["distinguishable"] = bool(ci[0] > 0 or ci[1] < 0)


def paired_distance_summary(pairs: list[tuple[float, float]]) -> dict:
    """``other`` minus ``reference`` over paired episodes: the mean difference with the t interval
    of the per-episode differences, the Wilcoxon signed-rank p-value, and where each was lower."""
    d = np.array([o - r for r, o in pairs])
    return {"n_pairs": len(pairs), "difference": float(d.mean()), "ci95": list(mean_interval(d)),
            "wilcoxon_p": wilcoxon_signed_rank_p(d), "other_lower": int((d < 0).sum()),
            "reference_lower": int((d > 0).sum()), "ties": int((d == 0).sum())}


def compare_distances(reference: GroupSummary, other: GroupSummary) -> dict:
    """The mean final distance of ``other`` minus ``reference`` (negative: ``other`` ends closer):
    paired where every episode of both groups is, else Welch's interval over all episodes."""
    a = [d for r in reference.runs for d in r.distances]
    b = [d for r in other.runs for d in r.distances]
    out = {"difference": float(np.mean(b) - np.mean(a)), "unpaired_ci95": list(welch_interval(b, a)), "paired": None}
    pairs, _ = paired_outcomes(reference, other, "distances")
    if pairs:
        out["paired"] = paired_distance_summary(pairs)
    _verdict(out, complete=bool(pairs) and len(pairs) == len(a) == len(b))
    return out


def compare_groups(groups: dict[str, list[str | Path]]) -> dict:
    """Load every group's files, check they share the protocol, and compare each group with the first.

    Returns ``{"groups": [pooled figures per group], "comparisons": [one per later group]}``.
    """
    if not groups or any(not paths for paths in groups.values()):
        raise ResultsFileError("give at least one results file per group")
    summaries = [GroupSummary(name, [load_run(p) for p in paths]) for name, paths in groups.items()]
    check_protocol([run for s in summaries for run in s.runs])
    rows = [{"group": s.name, **s.pooled, "files": [str(r.path) for r in s.runs]} for s in summaries]
    return {"groups": rows, "comparisons": [compare(summaries[0], s) for s in summaries[1:]],
            "protocol": {key: summaries[0].runs[0].get(key) for key in PROTOCOL_KEYS}}
