"""Vectors from stored volumes: PIV between frame pairs of a volume store.

Each pair ``(a, b)`` of reconstructed volumes is correlated by
:func:`tomorecon.piv.piv3d`; the displacement (voxels) becomes a velocity in
mm/s over the time between the two frames, on the regular grid of window
centres, and the derived fields (vorticity, the Q-criterion, the divergence;
:mod:`tomorecon.piv.derived`) are computed on that grid.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.progress import task as progress_task
from tomorecon.core.threads import using_threads
from tomorecon.piv.field import PIVField

__all__ = ["PairField", "parse_pairs", "piv_pairs"]


@dataclass(frozen=True, eq=False, repr=False)
class PairField(CompactRepr):
    """The velocity field between two frames, on the window-centre grid.

    Attributes
    ----------
    frames : (int, int)
    field : PIVField
        The displacement in voxels, with the peak ratios and outlier flags.
    x, y, z : ndarray
        Window-centre coordinates along each axis, mm.
    velocity : ndarray, shape (nx, ny, nz, 3)
        mm/s.
    derived : DerivedFields
        Vorticity (1/s), Q-criterion (1/s^2), divergence (1/s).
    dt : float
        Seconds between the two frames.
    seconds : float
    """

    frames: tuple[int, int]
    field: PIVField
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    velocity: np.ndarray
    derived: object
    dt: float
    seconds: float

    @property
    def spacing(self) -> tuple[float, float, float]:
        """Window-centre step along each axis, mm (0 along an axis of one window)."""
        return tuple(float(c[1] - c[0]) if c.size > 1 else 0.0 for c in (self.x, self.y, self.z))

    def _repr_items(self) -> list[tuple[str, str]]:
        speed = np.linalg.norm(self.velocity, axis=-1)
        return [("frames", short_value(self.frames)), ("grid", shape_text(self.field.shape)),
                ("max_speed_mm_s", short_value(float(np.nanmax(speed)) if speed.size else 0.0)),
                ("replaced", short_value(int(np.count_nonzero(self.field.replaced)))),
                ("seconds", short_value(self.seconds))]

    def summary(self) -> dict:
        """Counts and ranges of the pair (JSON-ready)."""
        speed = np.linalg.norm(self.velocity, axis=-1)
        q = self.derived.q
        w = np.linalg.norm(self.derived.vorticity, axis=-1)
        ratio = self.field.peak_ratio[np.isfinite(self.field.peak_ratio)]
        return {"frames": list(self.frames), "dt_s": self.dt, "grid_shape": list(self.field.shape),
                "spacing_mm": list(self.spacing), "n_vectors": int(speed.size),
                "replaced": int(np.count_nonzero(self.field.replaced)),
                "max_speed_mm_s": float(np.nanmax(speed)) if speed.size else 0.0,
                "mean_velocity_mm_s": np.nanmean(self.velocity.reshape(-1, 3), axis=0).tolist(),
                "max_vorticity_1_s": float(np.nanmax(w)) if w.size else 0.0,
                "max_q_1_s2": float(np.nanmax(q)) if q.size else 0.0,
                "median_peak_ratio": float(np.median(ratio)) if ratio.size else None,
                "seconds": self.seconds}


def parse_pairs(frames: Sequence[int], text: str | None, option: str = "--pairs"
                ) -> list[tuple[int, int]]:
    """``consecutive`` (every frame with the next: (f0, f1), (f1, f2), ...) or ``A,B``.

    ``A,B`` may be repeated, separated by ``;`` (``0,1;2,3``). Both frames of a
    pair must be in ``frames``; raises :class:`TomoreconError` naming ``option``.
    """
    have = [int(f) for f in frames]
    s = "consecutive" if text is None else text.strip()
    if s == "consecutive":
        if len(have) < 2:
            raise TomoreconError(f"{option}: consecutive pairs need at least two frames, the "
                                 f"store holds {len(have)}")
        return list(itertools.pairwise(have))
    pairs = []
    for part in s.split(";"):
        try:
            a, b = (int(v) for v in part.split(","))
        except ValueError:
            raise TomoreconError(f"{option}: expected 'consecutive' or A,B (two frame numbers, "
                                 f"pairs separated by ';'), got {text!r}") from None
        if a == b:
            raise TomoreconError(f"{option}: a pair needs two different frames, got {a},{b}")
        missing = [f for f in (a, b) if f not in have]
        if missing:
            raise TomoreconError(f"{option}: frame {missing[0]} is not in the store (it holds "
                                 f"frames {have[0]} to {have[-1]})" if have else
                                 f"{option}: the store holds no frame")
        pairs.append((a, b))
    return pairs


def piv_pairs(store, pairs: Sequence[tuple[int, int]], *, origin_mm, voxel_mm: float,
              dt: float, window: int = 16, overlap: float = 0.5, passes: int = 3,
              threads: int | None = None, max_memory: int | None = None,
              memory_budget: int | None = None) -> list[PairField]:
    """Correlate the stored volumes of each pair and derive the flow's fields.

    Parameters
    ----------
    store : FrameStore
        Every frame of ``pairs`` must be done in it.
    pairs : sequence of (int, int)
    origin_mm : array_like, shape (3,)
        The grid's corner with the smallest coordinates, mm.
    voxel_mm : float
    dt : float
        Seconds from one frame number to the next: pair ``(a, b)`` spans
        ``(b - a) * dt``.
    window, overlap, passes : as :func:`tomorecon.piv.piv3d`
    threads : int, optional
        Threads of the correlation (default every core).
    max_memory, memory_budget : int, optional
        As :func:`tomorecon.piv.piv3d`.
    """
    from tomorecon.piv import piv3d
    from tomorecon.piv.derived import derived_fields

    if not dt > 0:
        raise TomoreconError(f"dt must be > 0 s, got {dt!r}")
    done = store.done_frames()
    missing = sorted({f for p in pairs for f in p} - done)
    if missing:
        raise TomoreconError(f"--pairs: frame(s) {', '.join(map(str, missing[:5]))} are not "
                             f"reconstructed in the store yet (resume 'tomorecon reconstruct' "
                             f"first)")
    origin = np.asarray(origin_mm, dtype=np.float64)
    out = []
    budget = {} if memory_budget is None else {"memory_budget": memory_budget}
    with using_threads(threads), progress_task("PIV pairs", len(pairs), "pair") as bar:
        for a, b in pairs:
            t0 = time.perf_counter()
            vol_a, vol_b = store.read_frame(a), store.read_frame(b)
            field = piv3d(vol_a, vol_b, window=window, overlap=overlap, passes=passes,
                          max_memory=max_memory, **budget)
            del vol_a, vol_b
            span = (b - a) * dt
            c = field.centers
            x = origin[0] + (c[:, 0, 0, 0] + 0.5) * voxel_mm
            y = origin[1] + (c[0, :, 0, 1] + 0.5) * voxel_mm
            z = origin[2] + (c[0, 0, :, 2] + 0.5) * voxel_mm
            velocity = field.displacement * (voxel_mm / span)
            spacing = [float(ax[1] - ax[0]) if ax.size > 1 else 1.0 for ax in (x, y, z)]
            derived = derived_fields(velocity, spacing)
            out.append(PairField((int(a), int(b)), field, x, y, z, velocity, derived, span,
                                 time.perf_counter() - t0))
            bar.advance()
    return out
