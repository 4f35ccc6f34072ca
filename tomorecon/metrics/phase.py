"""Rates of a phase-transition sweep: probabilities per (d, rho), the 50 % crossing, monotone
fits and Wilson intervals."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from statistics import NormalDist

import numpy as np

from tomorecon.core.checks import as_real_array, check_float, check_int
from tomorecon.core.errors import TomoreconError

#: What every row of a sweep must carry (``methods`` too when methods are asked for).
ROW_KEYS = ("d", "rho", "k", "m_red", "n_red", "full_rank", "unique_orthant", "unique_box")


def _check_rows(rows: object, methods: object) -> list:
    if isinstance(methods, str | bytes) or not isinstance(methods, Sequence | set | frozenset):
        raise TomoreconError(f"methods must be a sequence of method names, got {methods!r}")
    if not all(isinstance(m, str) for m in methods):
        raise TomoreconError(f"methods must hold method names (strings), got {methods!r}")
    if isinstance(rows, str | bytes | Mapping) or not hasattr(rows, "__iter__"):
        raise TypeError(f"rows must be a sequence of row dicts, got {type(rows).__name__}")
    keys = (*ROW_KEYS, "methods") if methods else ROW_KEYS
    rows = list(rows)
    for i, r in enumerate(rows):
        if not isinstance(r, Mapping):
            raise TypeError(f"rows[{i}] must be a dict, got {type(r).__name__}")
        missing = [k for k in keys if k not in r]
        if missing:
            raise TomoreconError(f"rows[{i}] lacks {', '.join(missing)}")
        for k in ("d", "rho", "k", "m_red", "n_red"):
            v = r[k]
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not np.isfinite(v) \
                    or v < 0:
                raise TomoreconError(f"rows[{i}]['{k}'] must be a finite number >= 0, got {v!r}")
        for k in ("full_rank", "unique_orthant", "unique_box"):
            if r[k] not in (True, False, None):
                raise TomoreconError(f"rows[{i}]['{k}'] must be True, False or None, "
                                     f"got {r[k]!r}")
    return rows


def summarize(rows: Sequence[dict], methods: Sequence[str] = ()) -> dict:
    """Per (d, rho): probabilities of uniqueness, recovery, full rank; mean m_red/n_red.

    Parameters
    ----------
    rows : sequence of dict
        One per instance, with the keys of :data:`ROW_KEYS` (and ``methods``,
        a dict of per-method results with ``exact``, when ``methods`` is given).
    methods : sequence of str
        Methods whose exact-recovery rate to report.

    Returns
    -------
    dict
        ``(d, rho) -> entry``. A probability is NaN when no instance of the
        group recorded a verdict; ``ratio`` averages the instances with
        ``n_red > 0`` (NaN if none has any: m_red/n_red is undefined when the
        reduction leaves nothing).

    Raises
    ------
    TomoreconError
        For a row that lacks a key or holds a value out of range, named by
        its index, and for ``methods`` that is not a sequence of names.
    TypeError
        If ``rows`` is not a sequence of dicts.
    """
    rows = _check_rows(rows, methods)
    groups: dict[tuple[int, float], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["d"], r["rho"]), []).append(r)
    out = {}
    for key, rs in sorted(groups.items()):
        def mean(vals):
            vals = [v for v in vals if v is not None]
            return float(np.mean(vals)) if vals else float("nan")

        entry = {
            "n": len(rs), "k": rs[0]["k"],
            "p_unique": mean([r["unique_orthant"] for r in rs]),
            "p_unique_box": mean([r["unique_box"] for r in rs]),
            "p_full_rank": mean([r["full_rank"] for r in rs]),
            "ratio": mean([r["m_red"] / r["n_red"] if r["n_red"] else None for r in rs]),
        }
        for m in methods:
            entry[f"p_exact_{m}"] = mean([int(r["methods"][m]["exact"]) for r in rs
                                          if m in r["methods"]])
        out[key] = entry
    return out

def half_crossing(ks: Sequence[float], ps: Sequence[float]) -> float | None:
    """The k at which a decreasing empirical probability first falls to 1/2 (linear interp.).

    Parameters
    ----------
    ks : sequence of float
        Strictly increasing, finite.
    ps : sequence of float
        One probability in [0, 1] per k; NaN (a point without data) is refused
        rather than read.

    Returns
    -------
    float or None
        None when ``ps`` never falls from >= 1/2 to below it.
    """
    ks, ps = as_real_array("ks", ks), as_real_array("ps", ps)
    if ks.ndim != 1 or ps.shape != ks.shape:
        raise TomoreconError(f"ks and ps must be vectors of one length, got shapes {ks.shape} "
                             f"and {ps.shape}")
    if not np.all(np.isfinite(ks)) or np.any(np.diff(ks) <= 0):
        raise TomoreconError("ks must be finite and strictly increasing")
    if not np.all(np.isfinite(ps)):
        raise TomoreconError("ps must be finite (a NaN is a point without data: drop it)")
    if np.any((ps < 0) | (ps > 1)):
        raise TomoreconError(f"ps must be probabilities in [0, 1], got {ps.min():g} to "
                             f"{ps.max():g}")
    for i in range(1, ks.size):
        if ps[i - 1] >= 0.5 > ps[i]:
            return float(ks[i - 1] + (ps[i - 1] - 0.5) / (ps[i - 1] - ps[i]) * (ks[i] - ks[i - 1]))
    return None


def monotone_fit(values: Sequence[float], weights: Sequence[float] | None = None,
                 increasing: bool = True) -> np.ndarray:
    """The weighted least-squares monotone fit of ``values`` (pool adjacent violators).

    Isotonic regression: the nondecreasing (or, with ``increasing`` False,
    nonincreasing) sequence closest to ``values`` in weighted squares. Rates
    that can only fall as the seeding grows (certified uniqueness, Q) or only
    rise (ghosts) are fitted so, and the fit pools the ups and downs that only
    the finite number of trials put there.
    """
    y = np.asarray(values, dtype=float)
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=float)
    if not increasing:
        return -monotone_fit(-y, w, True)
    blocks: list[list[float]] = []  # [weighted mean, weight, count]
    for yi, wi in zip(y, w, strict=True):
        blocks.append([yi, wi, 1])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            m2, w2, n2 = blocks.pop()
            m1, w1, n1 = blocks.pop()
            blocks.append([(m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2, n1 + n2])
    return np.concatenate([np.full(n, m) for m, _, n in blocks]) if blocks else y


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial probability.

    Parameters
    ----------
    successes : int
        Successes, 0 to ``n``.
    n : int
        Trials, at least 1.
    confidence : float
        Two-sided level, in (0, 1).

    Returns
    -------
    (low, high) : tuple of float
        ``(p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)`` with
        ``p = successes / n`` and ``z`` the normal quantile of ``(1 + confidence) / 2``.

    References
    ----------
    .. [1] E. B. Wilson, J. Am. Stat. Assoc. 22, 209-212 (1927),
       doi:10.1080/01621459.1927.10502953
    """
    n = check_int("n", n, minimum=1)
    successes = check_int("successes", successes, minimum=0, maximum=n)
    confidence = check_float("confidence", confidence, minimum=0.0, maximum=1.0)
    if not 0.0 < confidence < 1.0:
        raise TomoreconError(f"confidence must lie strictly between 0 and 1, got {confidence}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)
