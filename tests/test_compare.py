"""recipes/compare_results.py and dinowm_rl.evaluation.compare: pooling, pairing by episode, refusals."""
import json

import numpy as np
import pytest
from scipy.stats import binomtest

from dinowm_rl.evaluation.compare import ResultsFileError, compare_groups, load_run
from dinowm_rl.evaluation.stats import newcombe_interval, paired_difference_interval
from helpers import load_recipe, tiny_config

PROTOCOL = {"env": "pusht", "metric": "success", "goal_source": "replay",
            "sizes": {"eval_budget_env_steps": 50, "goal_offset": 25}}


def write_results(path, success, keys=None, random=None, do_nothing=0.0, oracle=None, distances=None, **fields):
    """A results.json with one row per episode, as recipes/dinowm.py writes it; with ``distances``
    (per planner episode) a chamfer env's (its random and oracle rows 0.5 and 0.01 from their goals)."""
    rows = [{"episode": i, "source_episode": 7, "start_row": 100 + i, "success": bool(s), "pos_dist": 1.0}
            for i, s in enumerate(success)]
    if keys is not None:
        for row, key in zip(rows, keys):
            row["episode_key"] = key
    chamfer = {}
    if distances is not None:
        for row, d in zip(rows, distances):
            row["chamfer_dist"] = float(d)
        chamfer = {"metric": "chamfer", "do_nothing_chamfer_distance": 0.6}
    extra = lambda d: {"chamfer_dist": d} if distances is not None else {}  # noqa: E731
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**PROTOCOL, "episodes": rows, "n_episodes": len(rows),
                                "random_episodes": [{"success": bool(s), **extra(0.5)} for s in (random or [])],
                                "oracle_episodes": [{"success": bool(s), **extra(0.01)} for s in (oracle or [])],
                                "start_summary": {"success_rate": do_nothing}, "seed": 0, "eval_seed": 1000,
                                "planner": "cem", **chamfer, **fields}))
    return path


def keys(prefix, n):
    return [f"{prefix}{i:04d}" for i in range(n)]


def test_paired_comparison_over_shared_episodes_is_mcnemar_and_narrower_than_unpaired(tmp_path):
    rng = np.random.default_rng(0)
    ref = rng.random(60) < 0.5
    other = ref.copy()
    other[np.flatnonzero(~ref)[:8]] = True  # the other planner also solves 8 episodes the reference failed
    other[np.flatnonzero(ref)[:1]] = False  # and fails one it solved
    a = write_results(tmp_path / "a" / "results.json", ref, keys("k", 60))
    b = write_results(tmp_path / "b" / "results.json", other, keys("k", 60))
    report = compare_groups({"a": [a], "b": [b]})
    (c,) = report["comparisons"]
    assert c["basis"] == "paired" and c["paired"]["n_pairs"] == 60
    assert (c["paired"]["other_only"], c["paired"]["reference_only"]) == (8, 1)
    assert c["difference"] == pytest.approx(7 / 60) == c["paired"]["difference"]
    assert c["paired"]["mcnemar_p"] == pytest.approx(binomtest(8, 9, 0.5).pvalue)
    paired_width = c["ci95"][1] - c["ci95"][0]
    unpaired_width = c["unpaired_ci95"][1] - c["unpaired_ci95"][0]
    assert paired_width < 0.6 * unpaired_width  # the episodes' own difficulty is taken out
    assert c["distinguishable"] and c["ci95"][0] > 0 > c["unpaired_ci95"][0]  # told apart only when paired


def test_episodes_are_paired_by_key_not_by_index_or_order(tmp_path):
    ref = [True, False, True, False]
    a = write_results(tmp_path / "a.json", ref, ["w", "x", "y", "z"])
    b = write_results(tmp_path / "b.json", [False, True, False, True], ["x", "w", "z", "y"])  # the same, reordered
    (c,) = compare_groups({"a": [a], "b": [b]})["comparisons"]
    assert c["basis"] == "paired" and c["paired"]["both"] == 2 and c["paired"]["neither"] == 2
    assert c["paired"]["mcnemar_p"] == 1.0 and not c["distinguishable"]


def test_same_indices_on_other_episodes_are_not_paired(tmp_path):
    """The same eval.seed on another dataset draws the same indices (source_episode, start_row)
    over other states: pairing them would be a false result."""
    a = write_results(tmp_path / "a.json", [True] * 20, keys("seed0-", 20))
    b = write_results(tmp_path / "b.json", [True] * 20, keys("seed1-", 20))
    (c,) = compare_groups({"a": [a], "b": [b]})["comparisons"]
    assert c["paired"] is None and c["basis"] == "unpaired" and "no shared episodes" in c["paired_note"]
    assert c["ci95"] == c["unpaired_ci95"] == pytest.approx(list(newcombe_interval(20, 20, 20, 20)))


def test_files_without_episode_keys_are_compared_unpaired_and_named(tmp_path):
    a = write_results(tmp_path / "old" / "results.json", [True, False] * 10)
    b = write_results(tmp_path / "new" / "results.json", [True, False] * 10, keys("k", 20))
    (c,) = compare_groups({"old": [tmp_path / "old"], "new": [b]})["comparisons"]
    assert c["basis"] == "unpaired" and str(a) in c["paired_note"] and "stages=[evaluate]" in c["paired_note"]


def test_partly_shared_episodes_give_an_unpaired_verdict_and_the_paired_figure_beside_it(tmp_path):
    a = write_results(tmp_path / "a.json", [True] * 10 + [False] * 10, keys("k", 20))
    b = write_results(tmp_path / "b.json", [True] * 20, keys("k", 10) + keys("other", 10))
    (c,) = compare_groups({"a": [a], "b": [b]})["comparisons"]
    assert c["basis"] == "unpaired" and c["paired"]["n_pairs"] == 10 and c["paired"]["difference"] == 0.0
    assert c["difference"] == pytest.approx(0.5)


def test_a_group_pools_its_runs_and_gives_their_spread(tmp_path):
    runs = [write_results(tmp_path / f"s{seed}.json", [True] * n + [False] * (10 - n), keys(f"s{seed}-", 10),
                          random=[False] * 9 + [seed == 0], do_nothing=0.1, oracle=[True, True], seed=seed)
            for seed, n in ((0, 6), (1, 5), (2, 4))]
    (group,) = compare_groups({"cem": runs})["groups"]
    assert (group["successes"], group["n"], group["runs"]) == (15, 30, 3)
    assert group["run_rates"] == [0.6, 0.5, 0.4] and group["run_std"] == pytest.approx(0.1)
    assert group["training_seeds"] == [0, 1, 2]
    assert (group["random"]["successes"], group["random"]["n"]) == (1, 30)
    assert (group["do_nothing"]["successes"], group["do_nothing"]["n"]) == (3, 30)
    assert (group["oracle"]["successes"], group["oracle"]["n"]) == (6, 6)


def test_an_episode_run_by_several_runs_of_a_group_is_paired_run_by_run(tmp_path):
    """Two training seeds on one dataset and eval.seed: every episode twice in each group."""
    shared = keys("k", 5)
    a = [write_results(tmp_path / f"a{i}.json", [True] * 5, shared) for i in range(2)]
    b = [write_results(tmp_path / "b0.json", [False] * 5, shared), write_results(tmp_path / "b1.json", [True] * 5, shared)]
    (c,) = compare_groups({"a": a, "b": b})["comparisons"]
    assert c["basis"] == "paired" and c["paired"]["n_pairs"] == 10
    assert (c["paired"]["both"], c["paired"]["reference_only"]) == (5, 5)


@pytest.mark.parametrize("key, value", [("env", "wall"), ("goal_source", "random"),
                                        ("sizes", {"eval_budget_env_steps": 25, "goal_offset": 25})])
def test_runs_of_another_task_are_refused_naming_the_key_and_both_files(tmp_path, key, value):
    a = write_results(tmp_path / "a.json", [True], ["k"])
    b = write_results(tmp_path / "b.json", [True], ["k"], **{key: value})
    with pytest.raises(ResultsFileError, match=key) as err:
        compare_groups({"a": [a], "b": [b]})
    assert str(a) in str(err.value) and str(b) in str(err.value)


@pytest.mark.parametrize("content, said", [("{not json", "not JSON"), ('{"env": "pusht"}', "no 'episodes'"),
                                           ('{"episodes": [{"episode": 0}]}', "with 'success'"),
                                           ('{"episodes": []}', "empty")])
def test_bad_results_files_are_refused_by_name(tmp_path, content, said):
    path = tmp_path / "results.json"
    path.write_text(content)
    with pytest.raises(ResultsFileError, match=said) as err:
        load_run(path)
    assert str(path) in str(err.value)
    with pytest.raises(ResultsFileError, match="no such results file"):
        load_run(tmp_path / "missing")


def test_chamfer_runs_compare_mean_distances_paired_by_episode(tmp_path):
    """Granular/rope (metric chamfer): the mean final distance per group, and the paired difference
    over the shared episodes (t interval of the differences, Wilcoxon), which tells apart a small
    shift that the spread of the episodes' own difficulty hides from Welch's interval."""
    from scipy.stats import ttest_rel, wilcoxon

    rng = np.random.default_rng(0)
    difficulty = rng.uniform(0.05, 0.5, 40)  # the episodes differ far more than the planners do
    ref = difficulty + rng.normal(0, 0.005, 40)
    other = difficulty - 0.02 + rng.normal(0, 0.005, 40)  # every episode about 0.02 closer
    a = write_results(tmp_path / "a.json", ref < 0.2, keys("k", 40), distances=ref, random=[False] * 4, oracle=[True])
    b = write_results(tmp_path / "b.json", other < 0.2, keys("k", 40), distances=other, random=[False] * 4)
    report = compare_groups({"a": [a], "b": [b]})
    group = report["groups"][0]["distance"]
    assert group["key"] == "chamfer_dist" and group["n"] == 40 and group["mean"] == pytest.approx(ref.mean())
    assert group["ci95"][0] < ref.mean() < group["ci95"][1] and group["run_means"] == [pytest.approx(ref.mean())]
    assert group["random"] == {"mean": 0.5, "n": 4} and group["oracle"] == {"mean": 0.01, "n": 1}
    assert group["do_nothing"] == {"mean": pytest.approx(0.6), "n": 40}
    d = report["comparisons"][0]["distance"]
    assert d["basis"] == "paired" and d["paired"]["n_pairs"] == 40 and d["paired"]["other_lower"] == 40
    assert d["difference"] == pytest.approx((other - ref).mean())
    t = ttest_rel(other, ref).confidence_interval()
    assert d["ci95"] == pytest.approx([t.low, t.high])
    assert d["paired"]["wilcoxon_p"] == pytest.approx(wilcoxon(other - ref).pvalue)
    assert d["distinguishable"] and d["ci95"][1] < 0 < d["unpaired_ci95"][1]  # told apart only when paired
    # a success-only file has no distance figures, and a chamfer file without its distances is refused
    assert compare_groups({"s": [write_results(tmp_path / "s.json", [True], ["k"])]})["groups"][0]["distance"] is None
    broken = json.loads(a.read_text())
    del broken["episodes"][3]["chamfer_dist"]
    (tmp_path / "broken.json").write_text(json.dumps(broken))
    with pytest.raises(ResultsFileError, match=r"'episodes'\[3\] has no number 'chamfer_dist'") as err:
        load_run(tmp_path / "broken.json")
    assert str(tmp_path / "broken.json") in str(err.value)


def test_chamfer_runs_on_other_episodes_compare_by_welch_and_the_recipe_shows_both_tables(tmp_path, capsys):
    from scipy.stats import ttest_ind

    rng = np.random.default_rng(1)
    ref, other = rng.uniform(0.1, 0.3, 30), rng.uniform(0.1, 0.3, 25)
    a = write_results(tmp_path / "a" / "results.json", ref < 0.2, keys("s0-", 30), distances=ref)
    b = write_results(tmp_path / "b" / "results.json", other < 0.2, keys("s1-", 25), distances=other)
    d = compare_groups({"a": [a], "b": [b]})["comparisons"][0]["distance"]
    welch = ttest_ind(other, ref, equal_var=False).confidence_interval()
    assert d["basis"] == "unpaired" and d["paired"] is None and d["ci95"] == pytest.approx([welch.low, welch.high])

    load_recipe("compare_results").main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "cmp")])
    printed = capsys.readouterr().out
    assert "| success [95 %] |" in printed and "| mean distance [95 %] |" in printed
    assert "mean distance: " in printed and "(unpaired; negative: closer to the goal)" in printed
    header = (tmp_path / "cmp" / "comparison.csv").read_text().splitlines()[0].split(",")
    assert header[-6:] == ["mean_distance", "distance_difference", "distance_ci95_low", "distance_ci95_high",
                           "distance_basis", "wilcoxon_p"] and "success_rate" in header


def test_the_published_paired_interval_is_narrower_than_treating_the_runs_as_independent():
    low, high = paired_difference_interval(59, 6, 16, 80)  # 161 pairs, 65 vs 75 successes
    ind_low, ind_high = newcombe_interval(65, 161, 75, 161)
    assert ind_low < low < high < ind_high and high < 0 < ind_high
    assert paired_difference_interval(10, 0, 0, 10)[0] <= 0.0 <= paired_difference_interval(10, 0, 0, 10)[1]
    # every episode failed by both: no correlation can be estimated (phi = 0), so the interval is the unpaired one
    assert paired_difference_interval(0, 0, 0, 5) == pytest.approx(newcombe_interval(0, 5, 0, 5))


def test_the_recipe_pairs_two_planners_on_one_checkpoint_and_not_two_datasets(tmp_path, capsys):
    """End to end on tiny PushT runs: the same checkpoint re-planned (by `planner=gd` alone, which
    takes the preset's horizon) is paired over every episode; another training seed (its own
    dataset, the same eval.seed) is not."""
    recipe = load_recipe("dinowm")
    fast = ("eval.video_episodes=0", "eval.oracle=false")  # the rows compared are the planners'
    first = recipe.run(tiny_config(tmp_path / "s0", *fast))
    assert all(len(ep["episode_key"]) == 16 for ep in first["episodes"])
    recipe.run(tiny_config(tmp_path / "s0", *fast, "stages=[evaluate]", "planner=gd",
                           f"eval.checkpoint={tmp_path}/s0/run/checkpoints/last.pt", f"out_dir={tmp_path}/s0/gd"))
    recipe.run(tiny_config(tmp_path / "s1", *fast, "seed=1"))
    compare = load_recipe("compare_results")
    compare.main([str(tmp_path / "s0" / "run"), str(tmp_path / "s0" / "gd"), str(tmp_path / "s1" / "run"),
                  "--out", str(tmp_path / "cmp")])
    report = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    gd, seed1 = report["comparisons"]
    assert gd["basis"] == "paired" and gd["paired"]["n_pairs"] == first["n_episodes"]
    assert report["groups"][1]["planners"] == ["gd"]
    assert seed1["basis"] == "unpaired" and seed1["paired"] is None
    printed = capsys.readouterr().out
    assert "| run | 1 |" in printed and "gd minus run" in printed and "(paired)" in printed
    assert (tmp_path / "cmp" / "comparison.md").read_text().startswith("# Comparison of 3 group(s)")
    with pytest.raises(SystemExit) as exited:
        compare.main([str(tmp_path / "s0" / "run"), str(tmp_path / "nowhere")])
    assert exited.value.code == 2


def test_out_is_refused_when_it_holds_files_the_recipe_did_not_write(tmp_path):
    a = write_results(tmp_path / "a" / "results.json", [True, False], ["k0", "k1"])
    compare = load_recipe("compare_results")
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "comparison.md").write_text("my own notes")
    with pytest.raises(SystemExit) as exited:
        compare.main([str(a), "--out", str(mine)])
    assert exited.value.code == 2 and (mine / "comparison.md").read_text() == "my own notes"
    compare.main([str(a), "--out", str(tmp_path / "cmp")])
    compare.main([str(a), "--out", str(tmp_path / "cmp")])  # its own folder: rewritten
    assert (tmp_path / "cmp" / "comparison.md").read_text().startswith("# Comparison of 1 group(s)")
