"""Distance errors between marker pairs in mm/m, and their statistics with bootstrap
intervals (as the paper's §5.3: median, IQR, U95 with k = 2).

Definitions (the paper gives none; ours):

- the error of a pair ``(i, j)`` is ``e = (|X_i - X_j| - |T_i - T_j|) / |T_i - T_j|`` in mm
  per metre (``T`` the exact points, ``X`` the measured ones); only pairs with
  ``|T_i - T_j| >= min_distance_mm`` are scored;
- median and IQR are those of ``|e|`` (the paper's Figure 9 is a histogram of absolute
  errors);
- U95 = k u with k = 2 and the standard uncertainty u = RMS of the signed ``e``.
  For a zero-mean normal error of sigma s this is 2 s, while the median of |e| is
  0.674 s: the paper's median 0.17 and U95 0.463 mm/m are consistent with s ~ 0.24.
"""

from __future__ import annotations

import math

import numpy as np

#: The paper's figures (§5.3), mm/m.
PAPER = {"median": 0.17, "iqr_low": 0.069, "iqr_high": 0.368, "u95": 0.463, "n_distances": 22, "repeats": 4}


def pair_errors_mm_per_m(measured: np.ndarray, exact: np.ndarray, min_distance_mm: float):
    """Signed distance errors of every scored pair.

    Parameters
    ----------
    measured, exact : (M, 3) points, mm (rows of NaN: a marker not triangulated; its pairs
        are left out and listed by the caller).
    min_distance_mm : pairs closer than this are not scored.

    Returns
    -------
    pairs : (P, 2) int marker indices; exact_mm : (P,) exact distances; errors : (P,)
    signed errors, mm/m (NaN where a marker is missing).
    """
    m = len(exact)
    i, j = np.triu_indices(m, k=1)
    d_true = np.linalg.norm(exact[i] - exact[j], axis=1)
    keep = d_true >= min_distance_mm
    i, j, d_true = i[keep], j[keep], d_true[keep]
    d_meas = np.linalg.norm(measured[i] - measured[j], axis=1)
    return np.stack([i, j], 1), d_true, (d_meas - d_true) / (d_true / 1000.0)


def _stats(e: np.ndarray) -> np.ndarray:
    """[median |e|, q25 |e|, q75 |e|, U95] of signed errors e (last axis)."""
    a = np.abs(e)
    q = np.quantile(a, [0.5, 0.25, 0.75], axis=-1)
    return np.stack([q[0], q[1], q[2], 2.0 * np.sqrt(np.mean(e * e, axis=-1))])


def summarise(errors: np.ndarray, rng: np.random.Generator, resamples: int = 2000, level: float = 0.95) -> dict:
    """Median, IQR and U95 of signed mm/m errors with percentile-bootstrap intervals.

    Parameters
    ----------
    errors : (P,) signed errors (NaN entries are ignored).
    rng : the bootstrap's random stream.
    resamples : bootstrap resamples (pairs drawn with replacement).

    Returns
    -------
    dict: ``n``, ``median``, ``iqr_low``, ``iqr_high``, ``u95``, ``rms``, ``mean``, ``max_abs``
    and ``ci`` (``{name: [low, high]}`` at ``level``); NaNs when no error is finite.
    """
    e = np.asarray(errors, dtype=np.float64)
    e = e[np.isfinite(e)]
    names = ("median", "iqr_low", "iqr_high", "u95")
    if not len(e):
        return {"n": 0, **{k: math.nan for k in names}, "rms": math.nan, "mean": math.nan, "max_abs": math.nan,
                "ci": {k: [math.nan, math.nan] for k in names}}
    point = _stats(e)
    boot = _stats(e[rng.integers(0, len(e), size=(resamples, len(e)))])  # (4, resamples)
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2], axis=1)
    out = {"n": int(len(e)), **{k: float(v) for k, v in zip(names, point)},
           "rms": float(np.sqrt(np.mean(e * e))), "mean": float(np.mean(e)), "max_abs": float(np.abs(e).max()),
           "ci": {k: [float(a), float(b)] for k, a, b in zip(names, lo, hi)}}
    return out
