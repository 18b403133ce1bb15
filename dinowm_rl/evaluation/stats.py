"""Interval estimates and tests for success rates over episodes (numpy and scipy only).

* :func:`wilson_interval`: one success rate;
* :func:`newcombe_interval`: the difference of two rates over independent episodes;
* :func:`paired_difference_interval` and :func:`mcnemar_exact_p`: the difference of two rates
  over the same episodes (each run by both).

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
