"""Interval estimates and tests for success rates and distances over episodes (numpy and scipy only).

* :func:`wilson_interval`: one success rate;
* :func:`newcombe_interval`: the difference of two rates over independent episodes;
* :func:`paired_difference_interval` and :func:`mcnemar_exact_p`: the difference of two rates
  over the same episodes (each run by both);
* :func:`mean_interval`, :func:`welch_interval` and :func:`wilcoxon_signed_rank_p`: a mean
  distance (the chamfer envs' headline), the difference of two over independent episodes, and a
  test of paired differences (with :func:`mean_interval` of the differences for their interval).

All intervals are 95 %. The examples check published values (Fagerland, Lydersen and Laake,
*Statistical Analysis of Contingency Tables*, 2017).

Examples:
    >>> [round(v, 4) for v in paired_difference_interval(59, 6, 16, 80)]  # their chapter 8 example
    [-0.1186, -0.0046]
    >>> round(mcnemar_exact_p(6, 16), 4)
    0.0525
"""
from __future__ import annotations

import math

import numpy as np


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score 95 % interval of a binomial success rate (sensible at 0 and n successes too).

    Examples:
        >>> [round(v, 3) for v in wilson_interval(0, 20)]
        [0.0, 0.161]
    """
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def newcombe_interval(s1: int, n1: int, s2: int, n2: int) -> tuple[float, float]:
    """Newcombe's hybrid score 95 % interval of ``s1/n1 - s2/n2`` for independent samples.

    Examples:
        >>> [round(v, 4) for v in newcombe_interval(7, 34, 1, 34)]  # Fagerland et al. (2017), ch. 4
        [0.0189, 0.3404]
    """
    p1, p2 = s1 / n1, s2 / n2
    (l1, u1), (l2, u2) = wilson_interval(s1, n1), wilson_interval(s2, n2)
    d = p1 - p2
    return max(-1.0, d - math.hypot(p1 - l1, u2 - p2)), min(1.0, d + math.hypot(u1 - p1, p2 - l2))


def paired_difference_interval(both: int, first_only: int, second_only: int, neither: int) -> tuple[float, float]:
    """Newcombe's (1998, method 10) 95 % interval of ``P(first succeeds) - P(second succeeds)`` over
    paired episodes, from the four counts of the paired 2 x 2 table (with the continuity-corrected
    correlation ``phi``)."""
    n = both + first_only + second_only + neither
    s1, s2 = both + first_only, both + second_only
    p1, p2 = s1 / n, s2 / n
    (l1, u1), (l2, u2) = wilson_interval(s1, n), wilson_interval(s2, n)
    margins = s1 * (n - s1) * s2 * (n - s2)
    cross = both * neither - first_only * second_only
    phi = 0.0
    if margins > 0:
        phi = (cross - n / 2) / math.sqrt(margins) if cross > n / 2 else min(cross, 0) / math.sqrt(margins)
    d = p1 - p2
    lower = d - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    upper = d + math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return max(-1.0, lower), min(1.0, upper)


def mcnemar_exact_p(first_only: int, second_only: int) -> float:
    """Two-sided exact McNemar p-value: the discordant episodes as a fair coin (1.0 with none)."""
    from scipy.stats import binomtest

    discordant = first_only + second_only
    return 1.0 if discordant == 0 else float(binomtest(first_only, discordant, 0.5).pvalue)


def mean_interval(values) -> tuple[float, float]:
    """Student's t 95 % interval of the mean of ``values`` (per-episode distances; nan with fewer than 2).

    Examples:
        >>> [round(v, 3) for v in mean_interval([1.0, 2.0, 3.0, 4.0])]  # 2.5 -+ 3.182 * 1.291 / 2
        [0.446, 4.554]
    """
    from scipy.stats import t

    x = np.asarray(values, dtype=np.float64)
    if len(x) < 2:
        return float("nan"), float("nan")
    half = float(t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return float(x.mean()) - half, float(x.mean()) + half


def welch_interval(first, second) -> tuple[float, float]:
    """Welch's 95 % interval of ``mean(first) - mean(second)`` over independent episodes.

    Examples:
        >>> [round(v, 3) for v in welch_interval([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])]  # 4 dof: -+ 2.776 * 0.8165
        [-2.267, 2.267]
    """
    from scipy.stats import t

    a, b = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64)
    if len(a) < 2 or len(b) < 2:
        return float("nan"), float("nan")
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = math.sqrt(va + vb)
    if se == 0:
        return float(a.mean() - b.mean()), float(a.mean() - b.mean())
    dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    d, half = float(a.mean() - b.mean()), float(t.ppf(0.975, dof) * se)
    return d - half, d + half


def wilcoxon_signed_rank_p(differences) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired differences (zeros dropped; 1.0 when all are 0).

    Examples:
        >>> round(wilcoxon_signed_rank_p([0.5, 1.0, 1.5, 2.0, 2.5, 3.0]), 4)  # every one positive: 2 / 2**6
        0.0312
    """
    from scipy.stats import wilcoxon

    d = np.asarray(differences, dtype=np.float64)
    d = d[d != 0]
    return 1.0 if len(d) == 0 else float(wilcoxon(d).pvalue)
