"""The statistics of a seeding ladder: requirements, points, monotone fits, the crossing.

A seeding ladder (:mod:`tomorecon.pipeline.seeding_ladder`, ``tomorecon advise
--case``) scores a case at several seeding densities, several seedings each.
This module turns its rows into the answer: the means per ppp with their
Student-t intervals (:func:`ladder_points`), each measure fitted monotone in
ppp (:func:`monotone_fit`, isotonic regression by pooling adjacent violators),
and the largest ppp whose fits meet every requirement (:func:`first_crossing`),
plus the ppp a refinement round adds (:func:`next_point`). Pure numbers: no
rendering, no reconstruction, no files.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tomorecon.core.errors import TomoreconError
from tomorecon.metrics.phase import monotone_fit

#: Extension stops here: a seeding denser than 1 particle per pixel images nothing but blur.
MAX_PPP = 1.0
#: The requirement of advise --case unless the user gives one.
DEFAULT_REQUIRE = "Q>=0.75,ghosts<=0.2,missed<=0.2"
#: Confidence of the intervals of the means (two-sided, Student t over the seedings).
CONFIDENCE = 0.95
#: Refined ppp values are rounded to this many decimals (they are store keys).
PPP_DECIMALS = 6
#: Requirement names as the user writes them: the measure, the only comparison, the meaning.
MEASURES = {
    "Q": ("quality", ">=", "quality Q: correlation of the reconstruction with the true volume"),
    "ghosts": ("ghosts", "<=", "ghost peaks per lit particle"),
    "missed": ("missed", "<=", "fraction of lit particles not found"),
    "position": ("position_error", "<=", "RMS position error of found particles, voxels"),
    "piv": ("piv_error", "<=", "RMS error of the PIV displacement, voxels per time step"),
}
#: Column headings and one-line definitions of the measures, for tables and figures.
LABELS = {"quality": "Q", "ghosts": "ghosts/particle", "missed": "missed fraction",
          "position_error": "position error (vox)", "piv_error": "PIV error (vox)",
          "snr": "slab SNR"}


def ladder_error(parameter: str, detail: str) -> TomoreconError:
    exc = TomoreconError(f"{parameter}: {detail}")
    exc.parameter, exc.detail = parameter, detail
    return exc


@dataclass(frozen=True)
class Requirement:
    """One requirement on a measure's mean over the seedings: ``Q>=0.75``."""

    name: str  # as written: Q, ghosts, missed, position, piv
    op: str  # ">=" or "<="
    value: float

    @property
    def measure(self) -> str:
        return MEASURES[self.name][0]

    def margin(self, x: float) -> float:
        """Positive when ``x`` meets the requirement, negative when not, 0 on it."""
        return x - self.value if self.op == ">=" else self.value - x

    def __str__(self) -> str:
        return f"{self.name}{self.op}{self.value:g}"


def parse_requirements(text: str, parameter: str = "require") -> tuple[Requirement, ...]:
    """``"Q>=0.75,ghosts<=0.2"`` as requirements; a bad one raises naming ``parameter``."""
    if not isinstance(text, str) or not text.strip():
        raise ladder_error(parameter, f"must list requirements such as {DEFAULT_REQUIRE!r}, got "
                                f"{text!r}")
    out: list[Requirement] = []
    for part in text.split(","):
        item = part.strip().replace(" ", "")
        for op in (">=", "<="):
            if op in item:
                name, _, value = item.partition(op)
                break
        else:
            raise ladder_error(parameter, f"{part.strip()!r} is not NAME>=VALUE or NAME<=VALUE "
                                    f"(for example {DEFAULT_REQUIRE!r})")
        if name not in MEASURES:
            raise ladder_error(parameter, f"{name!r} is not a measure; use one of "
                                    f"{', '.join(MEASURES)}")
        want = MEASURES[name][1]
        if op != want:
            better = "larger" if want == ">=" else "smaller"
            raise ladder_error(parameter, f"{name} is {better} when better: write "
                                          f"{name}{want}VALUE, not {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise ladder_error(parameter, f"{value!r} in {item!r} is not a number") from None
        if not math.isfinite(v) or v < 0 or (name == "Q" and v > 1):
            raise ladder_error(parameter, f"{item!r}: the value must be "
                                    f"{'between 0 and 1' if name == 'Q' else 'finite and >= 0'}")
        if any(r.name == name for r in out):
            raise ladder_error(parameter, f"{name} is required twice")
        out.append(Requirement(name, op, v))
    return tuple(out)


def parse_ppp_ladder(text: str, parameter: str = "ppp") -> tuple[float, ...]:
    """``START:STOP:STEP`` (STOP included) or a list ``0.02,0.05,0.1`` of ppp values."""
    def number(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise ladder_error(parameter, f"{s!r} is not a number (write START:STOP:STEP or a "
                                    f"list A,B,C)") from None
        if not math.isfinite(v) or v <= 0:
            raise ladder_error(parameter, f"every ppp must be positive, got {s!r}")
        return v

    text = str(text).strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise ladder_error(parameter, f"{text!r} is not START:STOP:STEP")
        a, b, step = (number(p) for p in parts)
        if b < a:
            raise ladder_error(parameter, f"STOP {b:g} is below START {a:g}")
        n = math.floor((b - a) / step + 1e-9) + 1
        values = [a + i * step for i in range(n)]
    else:
        values = [number(p) for p in text.split(",")]
    values = sorted({round(v, PPP_DECIMALS) for v in values})
    if len(values) < 2:
        raise ladder_error(parameter, f"a ladder needs at least two seedings, got {text!r}")
    if len(values) > 200:
        raise ladder_error(parameter, f"{len(values)} seedings is more than the 200 a ladder holds")
    return tuple(values)




@dataclass(frozen=True)
class LadderPoint:
    """The seedings of one ppp: means, standard deviations and t half-widths per measure."""

    ppp: float
    n: int
    particles: float
    mean: dict
    sd: dict
    half: dict  # half-width of the CONFIDENCE t-interval of the mean (NaN with one seeding)
    meets: bool | None = None

    def to_dict(self) -> dict:
        return {"ppp": self.ppp, "seedings": self.n, "particles": self.particles,
                "mean": self.mean, "sd": self.sd, "half_width": self.half, "meets": self.meets}


def _t_quantile(n: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.5 + CONFIDENCE / 2, n - 1)) if n > 1 else float("nan")


def ladder_points(rows: Sequence[dict], requirements: Sequence[Requirement] = (),
                  ppps: Sequence[float] | None = None) -> list[LadderPoint]:
    """The rows grouped by ppp (only ``ppps``, when given), in increasing ppp.

    With ``requirements``, each point's ``meets`` says whether the monotone
    fits of the measures (:func:`fitted`, the basis of the answer) meet them all.
    """
    by: dict[float, list[dict]] = {}
    for r in rows:
        by.setdefault(float(r["ppp"]), []).append(r["measures"])
    keep = sorted(by) if ppps is None else sorted(p for p in by if p in set(ppps))
    out = []
    for p in keep:
        ms = by[p]
        names = sorted({k for m in ms for k, v in m.items() if isinstance(v, int | float)
                        and not isinstance(v, bool) and k in LABELS})
        mean, sd, half = {}, {}, {}
        for k in names:
            vals = np.array([m[k] for m in ms if m.get(k) is not None], dtype=float)
            vals = vals[np.isfinite(vals)]
            if not vals.size:
                continue
            mean[k] = float(vals.mean())
            sd[k] = float(vals.std(ddof=1)) if vals.size > 1 else float("nan")
            half[k] = _t_quantile(vals.size) * sd[k] / math.sqrt(vals.size) \
                if vals.size > 1 else float("nan")
        particles = float(np.mean([m["particles"] for m in ms]))
        out.append(LadderPoint(p, len(ms), particles, mean, sd, half))
    if requirements and out:
        # whether the monotone fits (the answer's basis) meet every requirement there
        ok = np.ones(len(out), dtype=bool)
        for r in requirements:
            v = fitted(out, r)
            ok &= np.array([np.isfinite(x) and r.margin(float(x)) >= 0 for x in v])
        out = [dataclasses.replace(p, meets=bool(m)) for p, m in zip(out, ok, strict=True)]
    return out


def fitted(points: Sequence[LadderPoint], req: Requirement, side: str = "mean") -> np.ndarray:
    """A requirement's measure at each point, monotone-fitted; NaN where not measured.

    ``side`` picks the mean or the pessimistic / optimistic end of its
    interval before the fit (a missing half-width counts as 0).
    """
    k = req.measure
    out = np.full(len(points), np.nan)
    have = [i for i, p in enumerate(points) if k in p.mean]
    if not have:
        return out
    x = np.array([points[i].mean[k] for i in have])
    h = np.array([points[i].half.get(k, np.nan) for i in have])
    h = np.where(np.isfinite(h), h, 0.0)
    if side != "mean":
        worse = -h if req.op == ">=" else h
        x = x + (worse if side == "pessimistic" else -worse)
    w = np.array([points[i].n for i in have], dtype=float)
    out[have] = monotone_fit(x, w, increasing=(req.op == "<="))
    return out


def first_crossing(points: Sequence[LadderPoint], requirements: Sequence[Requirement],
                   side: str = "mean") -> float:
    """The largest ppp meeting every requirement: the first crossing, interpolated.

    Each measure is first fitted monotone in ppp (:func:`fitted`); the answer
    is where the first fitted curve crosses its requirement's level, linearly
    interpolated between ladder points. ``side`` is ``"mean"``,
    ``"pessimistic"`` or ``"optimistic"`` (the ends of the confidence
    intervals). Returns 0 when the first ladder point already fails and
    ``inf`` when no point fails (the answer lies beyond the ladder). A point
    where a measure is missing (no particle matched) fails its requirement.
    """
    best = math.inf
    for req in requirements:
        vals = fitted(points, req, side)
        margins = [-math.inf if not np.isfinite(v) else req.margin(float(v)) for v in vals]
        for i, g in enumerate(margins):
            if g < 0:
                if i == 0:
                    best = 0.0
                else:
                    g0 = margins[i - 1]
                    p0, p1 = points[i - 1].ppp, points[i].ppp
                    frac = g0 / (g0 - g) if math.isfinite(g) else 0.0
                    best = min(best, p0 + (p1 - p0) * frac)
                break
    return best


def bracket(points: Sequence[LadderPoint], answer: float) -> tuple[float, float] | None:
    """The ladder step ``(p0, p1)`` holding the answer, or None outside the ladder.

    Half-open, ``p0 <= answer < p1``: an answer on a ladder point (its
    successor fails outright, for instance because a measure is missing
    there) lies in the step above it, where the failure is.
    """
    if not math.isfinite(answer) or answer <= 0:
        return None
    ps = [p.ppp for p in points]
    for p0, p1 in itertools.pairwise(ps):
        if p0 <= answer < p1:
            return (p0, p1)
    return None


def next_point(points: Sequence[LadderPoint], answer: float) -> float | None:
    """The ppp a refinement round adds: bisect the bracket, or extend the ladder.

    None when there is nothing to refine (the answer beyond :data:`MAX_PPP`).
    """
    ps = [p.ppp for p in points]
    if answer == math.inf:
        nxt = min(2 * ps[-1], MAX_PPP)
        return None if nxt <= ps[-1] else round(nxt, PPP_DECIMALS)
    if answer <= 0:
        nxt = round(ps[0] / 2, PPP_DECIMALS)
        return None if nxt <= 0 else nxt
    br = bracket(points, answer)
    return None if br is None else round((br[0] + br[1]) / 2, PPP_DECIMALS)
