"""Compare runs: each group's seeds pooled, every group against the first, paired where it can be.

    python recipes/compare_results.py runs/cem runs/icem                  # one group per run
    python recipes/compare_results.py --group cem runs/s0/cem runs/s1/cem --group icem runs/s0/icem runs/s1/icem
    python recipes/compare_results.py runs/cem runs/icem --out cmp/       # also comparison.md, .csv, .json

Each argument is a ``results.json`` of ``recipes/dinowm.py`` or the run folder holding it. A group
is one configuration run several times (training seeds, ``eval.seed`` sets); the first group is
the reference. The table gives each group's pooled success rate with its Wilson 95 % interval,
each run's rate, the random, do-nothing and oracle rows, and the difference from the reference:
paired over the episodes both ran (matched by the hash of their start and goal states: McNemar's
exact test and Newcombe's paired interval), else unpaired (Newcombe's interval). The last lines say,
per group, whether the interval excludes 0. For the chamfer envs (granular, rope) a second table
gives the mean final chamfer distance (lower is better) the same way: t intervals, and the paired
difference with the Wilcoxon signed-rank test (else Welch's interval). Runs of another env, metric,
goal source, budget or goal offset are refused: they measure another task. See docs/evaluation.md,
"Comparing runs".
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from dinowm_rl.data.atomic import check_replaceable, mark_owned
from dinowm_rl.errors import DinoWMError
from dinowm_rl.evaluation.compare import compare_groups
from dinowm_rl.evaluation.tables import Column, markdown_table, write_tables

log = logging.getLogger("compare_results")
KIND = "comparison"  # the ownership marker of an --out folder: new, empty, or one this recipe wrote


def _interval(value, ci) -> str:
    return "-" if value is None else f"{value:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _rate(pooled: dict) -> str:
    """``0.62 (31/50)``, or ``-`` for a row no run measured."""
    return "-" if not pooled["n"] else f"{pooled['rate']:.2f} ({pooled['successes']}/{pooled['n']})"


def _versus(comparison: dict | None) -> str:
    if comparison is None:
        return "reference"
    text = f"{comparison['difference']:+.2f} [{comparison['ci95'][0]:+.2f}, {comparison['ci95'][1]:+.2f}] {comparison['basis']}"
    paired = comparison["paired"]
    if paired and comparison["basis"] == "paired":
        text += f" over {paired['n_pairs']}, McNemar p {paired['mcnemar_p']:.3f}"
    return text


def table_rows(report: dict) -> list[dict]:
    """One flat row per group: what the Markdown and CSV tables show."""
    versus = {c["group"]: c for c in report["comparisons"]}
    rows = []
    for group in report["groups"]:
        c = versus.get(group["group"])
        rows.append({
            "group": group["group"] + (" (simulator state)" if group["uses_simulator_state"] else ""),
            "runs": group["runs"], "episodes": group["n"], "success_rate": group["rate"],
            "success": _interval(group["rate"], group["ci95"]),
            "run_rates": " ".join(f"{r:.2f}" for r in group["run_rates"]),
            "run_std": group["run_std"],
            "random": _rate(group["random"]), "do_nothing": _rate(group["do_nothing"]),
            "oracle": _rate(group["oracle"]), "versus_reference": _versus(c),
            "difference": c["difference"] if c else None, "difference_ci95_low": c["ci95"][0] if c else None,
            "difference_ci95_high": c["ci95"][1] if c else None, "basis": c["basis"] if c else None,
            "mcnemar_p": c["paired"]["mcnemar_p"] if c and c["paired"] else None,
        })
    return rows


def _mean(figure: dict) -> str:
    return "-" if figure["mean"] is None else f"{figure['mean']:.3f} ({figure['n']})"


def _distance_versus(comparison: dict | None) -> str:
    if comparison is None:
        return "reference"
    d = comparison["distance"]
    text = f"{d['difference']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}] {d['basis']}"
    if d["paired"] and d["basis"] == "paired":
        text += f" over {d['paired']['n_pairs']}, Wilcoxon p {d['paired']['wilcoxon_p']:.3f}"
    return text


def distance_rows(report: dict) -> list[dict]:
    """One row per group of the chamfer envs' distance table ([] for a success-only metric)."""
    if not report["groups"][0]["distance"]:
        return []
    versus = {c["group"]: c for c in report["comparisons"]}
    rows = []
    for group in report["groups"]:
        g, c = group["distance"], versus.get(group["group"])
        rows.append({  # keys of their own ("d_"): the CSV joins these rows with table_rows'
            "group": group["group"] + (" (simulator state)" if group["uses_simulator_state"] else ""),
            "d_episodes": g["n"], "d_mean": f"{g['mean']:.3f} [{g['ci95'][0]:.3f}, {g['ci95'][1]:.3f}]",
            "d_run_means": " ".join(f"{m:.3f}" for m in g["run_means"]), "d_run_std": g["run_std"],
            "d_random": _mean(g["random"]), "d_do_nothing": _mean(g["do_nothing"]), "d_oracle": _mean(g["oracle"]),
            "d_versus_reference": _distance_versus(c),
        })
    return rows


DISTANCE_COLUMNS = [Column("group", "group"), Column("episodes", "d_episodes"),
                    Column("mean distance [95 %]", "d_mean"), Column("per run", "d_run_means"),
                    Column("sd over runs", "d_run_std", "{:.3f}"), Column("random", "d_random"),
                    Column("do nothing", "d_do_nothing"), Column("oracle (simulator state)", "d_oracle"),
                    Column("minus reference [95 %]", "d_versus_reference")]
#: the chamfer columns of comparison.csv (empty for a success-only metric)
DISTANCE_CSV_KEYS = ["mean_distance", "distance_difference", "distance_ci95_low", "distance_ci95_high",
                     "distance_basis", "wilcoxon_p"]


def distance_csv_fields(report: dict) -> dict[str, dict]:
    """Per group, :data:`DISTANCE_CSV_KEYS`' values."""
    versus = {c["group"]: c["distance"] for c in report["comparisons"]}
    out = {}
    for group in report["groups"]:
        d = versus.get(group["group"])
        out[group["group"]] = {"mean_distance": group["distance"]["mean"],
                               "distance_difference": d["difference"] if d else None,
                               "distance_ci95_low": d["ci95"][0] if d else None,
                               "distance_ci95_high": d["ci95"][1] if d else None,
                               "distance_basis": d["basis"] if d else None,
                               "wilcoxon_p": d["paired"]["wilcoxon_p"] if d and d["paired"] else None}
    return out


COLUMNS = [Column("group", "group"), Column("runs", "runs"), Column("episodes", "episodes"),
           Column("success [95 %]", "success"), Column("per run", "run_rates"),
           Column("sd over runs", "run_std", "{:.2f}"), Column("random", "random"),
           Column("do nothing", "do_nothing"), Column("oracle (simulator state)", "oracle"),
           Column("minus reference [95 %]", "versus_reference")]
CSV_KEYS = ["group", "runs", "episodes", "success_rate", "run_rates", "run_std", "random", "do_nothing", "oracle",
            "difference", "difference_ci95_low", "difference_ci95_high", "basis", "mcnemar_p"]


def verdicts(report: dict) -> list[str]:
    """One sentence per comparison: the difference, its basis and whether the interval excludes 0."""
    lines = []
    for c in report["comparisons"]:
        said = "excludes 0" if c["distinguishable"] else "includes 0: not told apart by these episodes"
        note = f"; not paired: {c['paired_note']}" if c["paired_note"] else ""
        if c["paired"] and c["basis"] == "unpaired":
            note += f"; paired over the {c['paired']['n_pairs']} shared episodes only: {c['paired']['difference']:+.2f}"
        lines.append(f"{c['group']} minus {c['reference']}: {c['difference']:+.3f} "
                     f"[{c['ci95'][0]:+.3f}, {c['ci95'][1]:+.3f}] ({c['basis']}), the interval {said}{note}")
        d = c["distance"]
        if d:
            said = "excludes 0" if d["distinguishable"] else "includes 0: not told apart by these episodes"
            lines.append(f"{c['group']} minus {c['reference']}, mean distance: {d['difference']:+.4f} "
                         f"[{d['ci95'][0]:+.4f}, {d['ci95'][1]:+.4f}] ({d['basis']}; negative: closer to the goal), "
                         f"the interval {said}")
    return lines


def parse_groups(argv: list[str]) -> tuple[dict[str, list[str]], Path | None]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="*", help="results.json files or run folders, one group each")
    parser.add_argument("--group", nargs="+", action="append", metavar=("NAME", "RUN"), default=[],
                        help="a named group of runs (repeat for every group)")
    parser.add_argument("--out", type=Path, help="folder for comparison.md, comparison.csv and comparison.json")
    args = parser.parse_args(argv)
    if args.runs and args.group:
        parser.error("give either runs (one group each) or --group NAME RUN..., not both")
    groups: dict[str, list[str]] = {}
    for name, *paths in args.group:
        if not paths:
            parser.error(f"--group {name}: give the group's runs after its name")
        if name in groups:
            parser.error(f"--group {name} is given twice")
        groups[name] = paths
    for path in args.runs:
        folder = Path(path) if Path(path).is_dir() else Path(path).parent
        name = folder.resolve().name if folder.resolve().name not in groups else path
        groups[name] = [path]
    if len(groups) < 1:
        parser.error("give the runs to compare")
    return groups, args.out


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    groups, out = parse_groups(argv)
    try:
        if out is not None:
            check_replaceable(out, KIND, "--out")  # never writes into a folder it did not create
        report = compare_groups(groups)
    except DinoWMError as err:
        log.error("%s", err)
        sys.exit(2)
    rows = table_rows(report)
    protocol = ", ".join(f"{k}={v}" for k, v in report["protocol"].items())
    head = (f"# Comparison of {len(rows)} group(s)\n\n{protocol}. Success rates pooled over each group's "
            f"episodes; differences from the first group.\n\n")
    distances = distance_rows(report)
    csv_keys = CSV_KEYS
    if distances:  # the chamfer envs' headline, below the success table
        key = report["groups"][0]["distance"]["key"]
        head += markdown_table(COLUMNS, rows) + (f"\nMean final {key} (lower is better), pooled the same way; "
                                                 f"differences from the first group.\n\n")
        csv_keys = CSV_KEYS + DISTANCE_CSV_KEYS
        fields = distance_csv_fields(report)
        rows = [{**row, **distance, **fields[group["group"]]}
                for row, distance, group in zip(rows, distances, report["groups"])]
        columns = DISTANCE_COLUMNS
    else:
        columns = COLUMNS
    print(head + markdown_table(columns, rows))
    for line in verdicts(report):
        print(line)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        mark_owned(out, KIND)
        paths = write_tables(out, "comparison", head, columns, rows, csv_keys,
                             meta={"groups": report["groups"], "comparisons": report["comparisons"],
                                   "protocol": report["protocol"]})
        log.info("written: %s", ", ".join(str(p) for p in paths.values()))


if __name__ == "__main__":
    main(sys.argv[1:])
