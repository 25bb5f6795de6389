"""Intervals and paired tests for the evaluation report: how far a figure can be trusted.

- :func:`wilson_interval`: the Wilson score interval of a success rate (Wilson
  1927; Brown, Cai & DasGupta 2001 recommend it over the normal one, which
  collapses to a point at 0/n and n/n).
- :func:`bootstrap_mean_interval`, :func:`bootstrap_ratio_interval`: percentile
  bootstrap over *maps* (Efron & Tibshirani 1993). Runs on one map share its
  layout, so the map, not the run, is the independent unit; every map keeps
  its runs together when resampled, and a ratio resamples the same maps for
  both agents (the comparison is paired).
- :func:`sign_flip_p_value`: the paired permutation test over maps (Fisher's
  randomisation test). Under the null hypothesis that the two agents are
  exchangeable on each map, each map's difference is as likely to carry either
  sign; the p-value is the share of sign assignments whose mean difference is at
  least as far from 0 as the observed one (two-sided). Exact up to
  ``EXACT_MAPS`` maps, seeded Monte Carlo above.

Every resampling draws from a generator seeded by the caller's ``seed``, so a
report is the same bytes every time it is computed from the same results.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5% quantile
EXACT_MAPS = 16  # sign-flip tests over at most this many maps enumerate all 2**n assignments
RESAMPLES = 4000  # bootstrap resamples, and Monte Carlo sign assignments above EXACT_MAPS


def seed_of(key: str) -> int:
    """A stable seed for one figure of the report (the same key gives the same resamples)."""
    return zlib.crc32(key.encode())


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float] | None:
    """The Wilson score interval (low, high) of ``successes`` out of ``trials``; ``None`` without trials."""
    if trials <= 0:
        return None
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, {trials}], got {successes}")
    p = successes / trials
    z2n = z * z / trials
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z * math.sqrt(p * (1.0 - p) / trials + z2n / (4.0 * trials)) / (1.0 + z2n)
    # At 0/n and n/n the bound is exactly 0 or 1; clip the float rounding.
    return (max(0.0, centre - half), min(1.0, centre + half))


def _map_weights(n_maps: int, seed: int, resamples: int) -> np.ndarray:
    """(resamples, n_maps) how often each map is drawn in each resample (maps drawn with replacement)."""
    idx = np.random.default_rng(seed).integers(0, n_maps, size=(resamples, n_maps))
    weights = np.zeros((resamples, n_maps))
    np.add.at(weights, (np.arange(resamples)[:, None], idx), 1.0)
    return weights


def _sums(per_map: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per map: the sum of its runs' values (along the first axis) and its number of runs."""
    return np.array([np.sum(v, axis=0) for v in per_map], dtype=np.float64), np.array([float(len(v)) for v in per_map])


def bootstrap_mean_interval(per_map: list[np.ndarray], seed: int, resamples: int = RESAMPLES) -> tuple[float, float] | None:
    """95% percentile interval of the mean over every run, resampling maps (each a 1-D array of its runs' values)."""
    per_map = [np.asarray(v, dtype=np.float64) for v in per_map if len(v)]
    if not per_map:
        return None
    sums, counts = _sums(per_map)
    weights = _map_weights(len(per_map), seed, resamples)
    low, high = np.percentile(weights @ sums / (weights @ counts), [2.5, 97.5])
    return (float(low), float(high))


def bootstrap_curve_interval(per_map: list[np.ndarray], seed: int, resamples: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """95% percentile band (low, high), each (samples,), of the mean curve; ``per_map[i]`` is (runs, samples)."""
    sums, counts = _sums([np.asarray(v, dtype=np.float64) for v in per_map])
    weights = _map_weights(len(per_map), seed, resamples)
    means = (weights @ sums) / (weights @ counts)[:, None]  # (resamples, samples)
    low, high = np.percentile(means, [2.5, 97.5], axis=0)
    return low, high


def bootstrap_ratio_interval(
    numerator: list[np.ndarray], denominator: list[np.ndarray], seed: int, resamples: int = RESAMPLES
) -> tuple[float | None, float | None] | None:
    """95% percentile interval of mean(numerator) / mean(denominator), resampling the same maps for both.

    ``numerator[i]`` and ``denominator[i]`` are map i's runs of the two agents.
    A resample whose denominator mean is 0 has an unbounded ratio: an end of the
    interval that falls on one is ``None`` (no bound). ``None`` when no map has
    runs of both agents.
    """
    pairs = [(np.asarray(a, np.float64), np.asarray(b, np.float64)) for a, b in zip(numerator, denominator) if len(a) and len(b)]
    if not pairs:
        return None
    num_sums, num_counts = _sums([a for a, _ in pairs])
    den_sums, den_counts = _sums([b for _, b in pairs])
    weights = _map_weights(len(pairs), seed, resamples)
    num = weights @ num_sums / (weights @ num_counts)
    den = weights @ den_sums / (weights @ den_counts)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.where(num > 0, np.inf, np.nan))
    ratio = ratio[~np.isnan(ratio)]  # 0 / 0: both agents at 0 on every resampled map, no ratio at all
    if ratio.size == 0:
        return None
    ratio.sort()
    # Order statistics rather than interpolation: an unbounded resample must not turn a bound into NaN.
    low = float(ratio[int(math.floor(0.025 * (ratio.size - 1)))])
    high = float(ratio[int(math.ceil(0.975 * (ratio.size - 1)))])
    return (low if math.isfinite(low) else None, high if math.isfinite(high) else None)


def sign_flip_p_value(differences: np.ndarray, seed: int, resamples: int = RESAMPLES) -> float | None:
    """Two-sided p-value of the paired sign-flip permutation test of mean(differences) == 0.

    ``differences``: one value per map (the first agent's mean minus its twin's).
    Exact over all 2**n sign assignments for n <= EXACT_MAPS (the observed one
    included); otherwise ``resamples`` seeded random assignments, with the
    observed one counted, so p is never 0. ``None`` without maps.
    """
    d = np.asarray(differences, dtype=np.float64)
    n = d.size
    if n == 0:
        return None
    observed = abs(d.mean())
    tolerance = 1e-12 * max(1.0, float(np.abs(d).max()))  # equal means must count as "at least as far"
    if n <= EXACT_MAPS:
        signs = 1.0 - 2.0 * ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1)  # (2**n, n) every assignment
        extreme = np.abs(signs @ d / n) >= observed - tolerance
        return float(extreme.mean())
    signs = np.where(np.random.default_rng(seed).random((resamples, n)) < 0.5, -1.0, 1.0)
    extreme = np.abs(signs @ d / n) >= observed - tolerance
    return float((1 + extreme.sum()) / (1 + resamples))
