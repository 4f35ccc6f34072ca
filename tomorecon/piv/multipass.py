"""3D cross-correlation PIV of two reconstructed volumes.

Convention, used throughout this module: volumes are arrays indexed ``[i0, i1, i2]``
(for tomorecon's voxel grids that is x, y, z) with voxel centres at integer indices.
Displacement component ``k`` is the shift along array axis ``k`` in voxels, positive
when the pattern moves to higher indices from ``vol_a`` to ``vol_b``: if
``vol_b(p) = vol_a(p - s)`` the displacement is ``s``.

The processing chain of :func:`piv3d` is the standard one of multi-pass PIV
(Scarano 2002, "Iterative image deformation methods in PIV", Meas. Sci. Technol. 13):
FFT cross-correlation of cubic interrogation windows, a three-point Gaussian sub-voxel
peak fit, the normalised median test of Westerweel & Scarano (2005, Exp. Fluids 39)
with replacement of the outliers, and further passes that correlate symmetrically
deformed volumes and add the residual displacement to the predictor.

Memory: the volumes are held in float32 (the caller's arrays when they are float32
already), and everything else that grows with the volume - the correlation of window
pairs and the deformation's coordinates - runs in batches whose working memory stays
within ``memory_budget`` bytes. The FFTs and the deformation use
:func:`tomorecon.core.threads.get_threads` threads. Neither the budget nor the thread
count changes the result: every window's and every voxel's numbers are computed on
their own (tested bitwise).
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from tomorecon.core import progress as core_progress
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_bytes, parse_memory
from tomorecon.core.threads import get_threads
from tomorecon.piv.correlation import (
    _EMPTY_STD,
    _batch_bytes,
    _correlate,
    _gather,
    _pair_bytes,
)
from tomorecon.piv.deformation import _block_bytes, _block_plan, _deform, _prefilter
from tomorecon.piv.field import PIVField
from tomorecon.piv.validation import normalized_median_test, replace_outliers

__all__ = ["PIVField", "normalized_median_test", "piv3d", "piv_memory", "replace_outliers"]

#: Default ``memory_budget`` of :func:`piv3d`: 1 GiB.
DEFAULT_BUDGET = 1 << 30

# The correlation batches in flight (one per thread) are also kept within this many bytes
# together even when the budget allows more: small batches keep their FFTs and reductions
# in cache. Measured on 2 cores with windows of 32^3: 8 to 32 MiB in flight within 10 %
# of each other, 4 MiB 25 % slower, 64 MiB 20 % slower, 256 MiB 2.5 times slower.
_BATCH_TARGET = 16 << 20

# Bytes per window of the grid-level work: outlier replacement (with every vector
# flagged), and the normalised median test's 26-neighbour stacks, which it takes a slab
# of grid planes at a time (at most about 64 MiB).
_REPLACE_BYTES = 1536
_MEDIAN_BYTES = 2560
_MEDIAN_CAP = 64 << 20


# --------------------------------------------------------------------------- validation


def _check_volumes(vol_a, vol_b) -> tuple[np.ndarray, np.ndarray]:
    """The volumes as arrays (no copy), refused unless 3-D, real and of one shape."""
    a = np.asarray(vol_a)
    b = np.asarray(vol_b)
    for name, arr in (("vol_a", a), ("vol_b", b)):
        if arr.ndim != 3:
            raise TomoreconError(f"{name} must be a 3-D array, got shape {arr.shape}")
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
                or np.issubdtype(arr.dtype, np.bool_)):
            raise TomoreconError(f"{name} must have real entries, got dtype {arr.dtype}")
    if a.shape != b.shape:
        raise TomoreconError(f"vol_b must have the shape of vol_a {a.shape}, got {b.shape}")
    return a, b


def _as_float32(arr: np.ndarray) -> tuple[np.ndarray, bool]:
    """``arr`` as float32 (itself when it is float32 already) and whether it is a copy."""
    if arr.dtype == np.float32:
        return arr, False
    return arr.astype(np.float32), True


def _abs_max(name: str, arr: np.ndarray) -> float:
    """The largest absolute entry, refused unless every entry is finite (in float32)."""
    if arr.size == 0:
        return 0.0
    hi = float(np.max(arr))  # reductions: no temporary the size of the volume
    lo = float(np.min(arr))
    if not (math.isfinite(hi) and math.isfinite(lo)):
        raise TomoreconError(f"{name} must have finite entries only (and within the float32 "
                             f"range, |v| < 3.4e38)")
    return max(abs(hi), abs(lo))


def _check_budget(budget, window: int, gathered: bool) -> int:
    if isinstance(budget, str):
        budget = parse_memory(budget, "memory_budget")
    budget = check_int("memory_budget", budget, minimum=1)
    need = _batch_bytes(1, window, gathered)
    if budget < need:
        raise TomoreconError(f"memory_budget (--piv-memory) must be at least "
                             f"{format_bytes(need)} for windows of {window}^3 (one window "
                             f"pair), got {format_bytes(budget)}")
    return budget


# --------------------------------------------------------------------------- grid


def _grid(shape: tuple[int, ...], window: int, step: int) -> list[np.ndarray]:
    """Window origins per axis, centred in the volume (integer voxel indices)."""
    origins = []
    for n in shape:
        count = (n - window) // step + 1
        start = (n - (window + (count - 1) * step)) // 2
        origins.append(start + step * np.arange(count))
    return origins


def _step(window: int, overlap: float) -> int:
    return max(1, round(window * (1.0 - overlap)))


def _window_count(shape: tuple[int, ...], window: int, overlap: float) -> int:
    step = _step(window, overlap)
    return math.prod(max((int(s) - window) // step + 1, 1) for s in shape)


def _grid_shape(shape: tuple[int, ...], window: int, overlap: float) -> tuple[int, int, int]:
    step = _step(window, overlap)
    return tuple(max((int(s) - window) // step + 1, 1) for s in shape)


def _boxes(grid_shape: tuple[int, int, int], nb: int) -> list[tuple[slice, slice, slice]]:
    """Batches of at most ``nb`` windows, as boxes of the window grid that are
    consecutive in its C order: whole planes (along axis 0), else rows of one plane,
    else runs of one row. A box is one strided view of the volume (no copy)."""
    g0, g1, g2 = grid_shape
    full = slice(None)
    if nb >= g1 * g2:
        k = nb // (g1 * g2)
        return [(slice(i, min(g0, i + k)), full, full) for i in range(0, g0, k)]
    if nb >= g2:
        k = nb // g2
        return [(slice(i, i + 1), slice(j, min(g1, j + k)), full)
                for i in range(g0) for j in range(0, g1, k)]
    return [(slice(i, i + 1), slice(j, j + 1), slice(k, min(g2, k + nb)))
            for i in range(g0) for j in range(g1) for k in range(0, g2, nb)]


def _flat_range(box: tuple[slice, slice, slice], grid_shape: tuple[int, int, int]) -> slice:
    """The windows of a box as a range of C-order window indices."""
    lo = [s.indices(n)[0] for s, n in zip(box, grid_shape, strict=True)]
    count = math.prod(len(range(*s.indices(n))) for s, n in zip(box, grid_shape, strict=True))
    start = (lo[0] * grid_shape[1] + lo[1]) * grid_shape[2] + lo[2]
    return slice(start, start + count)


def _grid_windows(src: np.ndarray, origins: list[np.ndarray], window: int,
                  step: int) -> np.ndarray:
    """Every window of the grid as one strided view (g0, g1, g2, w, w, w) of ``src``."""
    view = np.lib.stride_tricks.sliding_window_view(src, (window,) * 3)
    view = view[origins[0][0]::step, origins[1][0]::step, origins[2][0]::step]
    return view[:origins[0].size, :origins[1].size, :origins[2].size]


def _batch_plan(n_win: int, window: int, budget: int, chunk: int | None, gathered: bool,
                workers: int) -> tuple[int, int]:
    """Window pairs per correlation batch and batches in flight (one per thread).

    The batches in flight take at most ``min(budget, 16 MiB)`` together (at least one
    window pair); at least 1 window a batch, at most every window.
    """
    limit = min(budget, _BATCH_TARGET)
    fixed = _batch_bytes(0, window, gathered)
    pair = _pair_bytes(window, gathered)
    flight = max(1, min(max(1, workers), limit // (fixed + pair)))
    n = max(1, (limit // flight - fixed) // pair)
    if chunk is not None:
        n = min(n, chunk)
    return int(min(n, max(n_win, 1))), flight


def _window_offsets(predictor: np.ndarray, origin_all: np.ndarray, shape: tuple[int, ...],
                    window: int) -> tuple[np.ndarray, np.ndarray]:
    """Window offsets of a ``deform=False`` pass: the rounded predictor, half in each
    volume, each pair slid back inside the volume where it fits (zero-padded planes
    would bias the edge windows toward zero shift)."""
    shift = np.rint(predictor).astype(np.int64)
    offset_a = -(shift // 2)
    offset_b = shift + offset_a
    room = np.array(shape) - window
    lo = np.maximum(-(origin_all + offset_a), -(origin_all + offset_b))
    hi = np.minimum(room - (origin_all + offset_a), room - (origin_all + offset_b))
    slide = np.where(lo <= hi, np.clip(0, lo, hi), 0)
    return offset_a + slide, offset_b + slide


# --------------------------------------------------------------------------- memory


def piv_memory(shape: tuple[int, int, int], window: int = 16, overlap: float = 0.5,
               passes: int = 3, deform: bool = True, *, memory_budget: int = DEFAULT_BUDGET,
               interpolation: str = "cubic", dtype=None,
               max_windows_per_chunk: int | None = None, threads: int | None = None) -> float:
    """Estimated peak memory, bytes, of :func:`piv3d` on volumes of ``shape``.

    What :func:`piv3d` allocates, beyond the caller's two volumes:

    * float32 copies of the volumes, 8 bytes per voxel for both, unless ``dtype``
      (the volumes' dtype; default: assume a copy) is float32;
    * with deformation (``passes > 1 and deform``): the two deformed float32 volumes
      (8 bytes per voxel) and, for cubic interpolation, the two volumes' spline
      coefficients (8 bytes per voxel, made in place of the copies when there are
      copies);
    * the largest of: the correlation batches in flight (one per thread, window pairs
      per batch x the bytes of one pair, within ``min(memory_budget, 16 MiB)``
      together), the deformation blocks in flight
      (``threads`` of them, default :func:`~tomorecon.core.threads.get_threads`;
      within ``min(memory_budget, 32 MiB)``) and the grid-level validation (1.5 to
      2.5 KiB per window, the median test at most 64 MiB), plus the per-window fields
      (about 200 bytes per window).

    Calibrated with tracemalloc (tests/piv/test_piv_batches.py): 1.02 to 1.6 times the
    measured peak on volumes of 32^3 to 64 x 80 x 96 voxels, windows of 4 to 32, float32
    and float64 volumes, budgets of 4 MiB and 1 GiB, with and without deformation.
    """
    shape = tuple(int(s) for s in shape)
    n = float(math.prod(shape))
    n_win = _window_count(shape, window, overlap)
    float32 = dtype is not None and np.dtype(dtype) == np.float32
    volumes = 0.0 if float32 else 8.0 * n
    if passes > 1 and deform:
        volumes += 8.0 * n
        if interpolation == "cubic" and float32:
            volumes += 8.0 * n
    grid = _grid_shape(shape, window, overlap)
    gathered = passes > 1 and not deform  # windows offset by the predictor: gathered
    workers = get_threads() if threads is None else threads
    nb, flight = _batch_plan(n_win, window, memory_budget, max_windows_per_chunk, gathered,
                             workers)
    sizes = sorted((_flat_range(box, grid).stop - _flat_range(box, grid).start
                    for box in _boxes(grid, nb)), reverse=True)[:flight]
    work = float(sum(_batch_bytes(k, window, gathered) for k in sizes))
    if passes > 1 and deform:
        blocks = _block_plan(shape, grid, memory_budget, workers)
        largest = max((s1 - s0) * (r1 - r0) for s0, s1, r0, r1 in blocks) * shape[2]
        flight = largest * min(workers, len(blocks))
        work = max(work, flight * _block_bytes(shape, grid))
    work = max(work, _REPLACE_BYTES * float(n_win), min(_MEDIAN_BYTES * float(n_win),
                                                        float(_MEDIAN_CAP)))
    return volumes + work + 200.0 * n_win


# --------------------------------------------------------------------------- driver


def piv3d(vol_a, vol_b, *, window: int = 16, overlap: float = 0.5, passes: int = 3,
          deform: bool = True, median_threshold: float = 2.0, median_eps: float = 0.1,
          memory_budget: int = DEFAULT_BUDGET, interpolation: str = "cubic",
          progress: Callable[[int, int], object] | None = None,
          max_memory: int | None = None,
          max_windows_per_chunk: int | None = None) -> PIVField:
    """Multi-pass 3D cross-correlation PIV between two volumes.

    Parameters
    ----------
    vol_a, vol_b : array_like, shape (N0, N1, N2)
        Intensity volumes of the first and second exposure (real, finite). They are
        processed in float32: float32 arrays are used as they are (never modified),
        others are converted once.
    window : int
        Edge of the cubic interrogation window, voxels, from 4 to ``min(N0, N1, N2)``.
    overlap : float
        Fraction in [0, 1) by which neighbouring windows overlap; the grid step is
        ``max(1, round(window * (1 - overlap)))`` voxels and the grid is centred in
        the volume.
    passes : int
        Correlation passes, >= 1. Pass 1 correlates the windows as they are; every
        later pass uses the current field as predictor.
    deform : bool
        Predictor use in later passes. True: deform both volumes symmetrically by
        half the predictor (``vol_a`` sampled at ``p - s/2``, ``vol_b`` at
        ``p + s/2``, cubic B-spline sampling, predictor interpolated trilinearly
        between window centres) and add the residual displacement. False: offset
        the windows by the rounded predictor (half in each volume; a pair that
        would leave the volume slides back inside, keeping its offset, else the
        voxels beyond the volume are zero) and add the residual.
    median_threshold, median_eps : float
        Normalised median test parameters (:func:`normalized_median_test`), applied
        after every pass.
    memory_budget : int or str
        Bytes the batched work may take at once (default 1 GiB; a size such as
        ``"512M"`` or ``"2G"`` is read by :func:`~tomorecon.core.memory.parse_memory`):
        the correlation of a batch of window pairs and the deformation's blocks in
        flight (each also kept within 32 MiB, beyond which they run no faster). At
        least what one window pair needs (0.85 MiB for windows of 32^3). It does not
        change the result. The volumes
        themselves come on top: see :func:`piv_memory`.
    interpolation : {"cubic", "linear"}
        How the deformed volumes are resampled: cubic B-splines (accurate, the
        default) or trilinear (about twice as fast per pass, slightly noisier).
    progress : callable, optional
        Called as ``progress(done, total)`` in window pairs over all passes, after
        every batch. Every pass also reports to :mod:`tomorecon.core.progress` as a
        task ``"PIV pass k/n"`` counting batches (and, with deformation, a task
        ``"PIV pass k/n: deformation"`` counting blocks).
    max_memory : int, optional
        Bytes the whole PIV may take, estimated first (:func:`piv_memory`);
        default the machine's memory.
    max_windows_per_chunk : int, optional
        Deprecated: bound the work with ``memory_budget``. When given (>= 1), also
        caps the window pairs per batch; it does not change the result.

    Returns
    -------
    PIVField
        Window centres, displacements (voxels), peak ratios and outlier flags.

    Raises
    ------
    TomoreconError
        If the volumes are not 3-D real arrays of the same shape, or a parameter is
        out of range (the message names it).

    Notes
    -----
    Per window pair the normalised circular cross-correlation
    ``c(s) = sum_p a'(p) b'(p + s) / (w^3 sigma_a sigma_b)`` (means removed) is
    computed by real FFTs in single precision (without the positive factor
    ``1 / (w^3 sigma_a sigma_b)``, which changes neither the peak fit nor the peak
    ratio); its integer maximum is refined per
    axis with the three-point Gaussian fit
    ``d = (ln c_- - ln c_+) / (2 ln c_- - 4 ln c_0 + 2 ln c_+)``
    (parabolic where a value is not positive). The circular range is [-w/2, w/2)
    voxels per pass, so a first-pass displacement should stay below about w/4.
    The normalised median test (Westerweel & Scarano 2005) runs over the 3x3x3
    neighbourhood after every pass and flagged vectors are replaced by the mean of
    their valid neighbours; with deformation, the replaced field is the predictor
    of the next pass (Scarano 2002).

    The work runs on :func:`tomorecon.core.threads.get_threads` threads: that many
    correlation batches (each with its FFTs on one thread) and deformation blocks at
    once. Neither the thread count nor ``memory_budget`` changes a bit of the result.

    Single precision costs nothing measurable in accuracy: the correlation values
    carry relative errors of about 1e-7, which move a sub-voxel peak by less than
    1e-6 voxel (7e-7 at most against the float64 code this replaced, on the test
    pairs), against a random error of 0.02 to 0.1 voxel from the particle images.

    References
    ----------
    .. [1] F. Scarano, "Iterative image deformation methods in PIV", Meas. Sci.
       Technol. 13, R1-R19 (2002), doi:10.1088/0957-0233/13/1/201
    .. [2] J. Westerweel, F. Scarano, "Universal outlier detection for PIV data",
       Exp. Fluids 39, 1096-1100 (2005), doi:10.1007/s00348-005-0016-6
    """
    a, b = _check_volumes(vol_a, vol_b)
    window = check_int("window", window, minimum=4)
    if window > min(a.shape):
        raise TomoreconError(f"window must not exceed the smallest volume edge {min(a.shape)}, "
                             f"got {window}")
    if isinstance(overlap, bool) or not isinstance(overlap, numbers.Real) or not (
            0.0 <= float(overlap) < 1.0):
        raise TomoreconError(f"overlap must be a fraction in [0, 1), got {overlap!r}")
    overlap = float(overlap)
    passes = check_int("passes", passes, minimum=1)
    if not isinstance(deform, bool | np.bool_):
        raise TomoreconError(f"deform must be True or False, got {deform!r}")
    deform = bool(deform)
    median_threshold = check_float("median_threshold", median_threshold, minimum=0.0,
                                   strict=True)
    median_eps = check_float("median_eps", median_eps, minimum=0.0)
    if interpolation not in ("cubic", "linear"):
        raise TomoreconError(f"interpolation must be 'cubic' or 'linear', got {interpolation!r}")
    order = 3 if interpolation == "cubic" else 1
    budget = _check_budget(memory_budget, window, passes > 1 and not deform)
    chunk = None
    if max_windows_per_chunk is not None:
        chunk = check_int("max_windows_per_chunk", max_windows_per_chunk, minimum=1)
        warnings.warn("max_windows_per_chunk is deprecated: bound the work with "
                      "memory_budget (bytes) instead", DeprecationWarning, stacklevel=2)
    if progress is not None and not callable(progress):
        raise TomoreconError(f"progress must be callable or None, got {progress!r}")
    n_win = _window_count(a.shape, window, overlap)
    workers = get_threads()
    nb, flight = _batch_plan(n_win, window, budget, chunk, passes > 1 and not deform, workers)
    check_memory(piv_memory(a.shape, window, overlap, passes, deform, memory_budget=budget,
                            interpolation=interpolation,
                            dtype=np.float32 if a.dtype == b.dtype == np.float32 else None,
                            max_windows_per_chunk=chunk, threads=workers),
                 f"PIV of {' x '.join(map(str, a.shape))} voxels in windows of {window}",
                 max_memory, detail=f"{nb:,} window pairs of {window}^3 at once")

    a, own_a = _as_float32(a)
    b, own_b = _as_float32(b)
    scale = max(_abs_max("vol_a", a), _abs_max("vol_b", b))
    empty_level = _EMPTY_STD * scale
    scale = scale or 1.0

    step = _step(window, overlap)
    origins = _grid(a.shape, window, step)
    grid_shape = tuple(o.size for o in origins)
    centres = [o + (window - 1) / 2.0 for o in origins]
    origin_all = np.stack(np.meshgrid(*origins, indexing="ij"), axis=-1).reshape(-1, 3)
    boxes = _boxes(grid_shape, nb)
    n_batches = len(boxes)
    flight = min(flight, n_batches)
    # Several batches at once, one per thread (each FFT on one thread): measured 1.8
    # times as fast on 2 cores as one batch at a time with pocketfft's own threads
    # (which gained nothing over one thread). A single batch uses pocketfft's threads.
    fft_workers = 1 if flight > 1 else workers
    total = passes * n_win
    done = 0

    field = np.zeros((n_win, 3))
    ratio = np.zeros(n_win)
    outlier = np.zeros(grid_shape, dtype=bool)
    replaced = np.zeros(grid_shape, dtype=bool)
    coefs = deformed = None
    for p in range(passes):
        with core_progress.task(f"PIV pass {p + 1}/{passes}", total=n_batches,
                                unit="batch") as task:
            predictor = field.copy()
            offset_a = offset_b = None
            src_a, src_b = a, b
            if p > 0 and deform:
                if coefs is None:
                    coefs = _prefilter([a, b], [own_a, own_b], order, workers)
                    # The raw volumes are no longer needed: an owned copy was filtered in
                    # place (cubic) or serves as its own coefficients (linear).
                    a = b = None
                    deformed = (np.empty(coefs[0].shape, np.float32),
                                np.empty(coefs[0].shape, np.float32))
                blocks = _block_plan(coefs[0].shape, grid_shape, budget, workers)
                with core_progress.task(f"PIV pass {p + 1}/{passes}: deformation",
                                        total=len(blocks), unit="block") as sub:
                    _deform(coefs[0], coefs[1], predictor.reshape(*grid_shape, 3), centres,
                            deformed[0], deformed[1], budget=budget, order=order,
                            workers=workers, advance=sub.advance)
                src_a, src_b = deformed
            elif p > 0:
                offset_a, offset_b = _window_offsets(predictor, origin_all, src_a.shape, window)
            residual = np.empty((n_win, 3))
            final = p == passes - 1
            if offset_a is None:  # the regular grid: strided views, no copy
                views = [_grid_windows(v, origins, window, step) for v in (src_a, src_b)]

                def windows(k, box, flat, views=views):
                    return lambda: views[k][box]
            else:
                def windows(k, box, flat, src=(src_a, src_b), off=(offset_a, offset_b)):
                    return lambda: _gather(src[k], origin_all[flat] + off[k][flat], window)

            def one(box, final=final, windows=windows):
                flat = _flat_range(box, grid_shape)
                return flat, _correlate(windows(0, box, flat), windows(1, box, flat), window,
                                        want_ratio=final, empty_level=empty_level,
                                        scale=scale, workers=fft_workers)

            with ThreadPoolExecutor(flight) as pool:
                results = pool.map(one, boxes) if flight > 1 else map(one, boxes)
                for flat, (disp, peak_ratio) in results:
                    residual[flat], ratio[flat] = disp, peak_ratio
                    done += flat.stop - flat.start
                    task.advance()
                    if progress is not None:
                        progress(done, total)
            if offset_a is not None:
                residual = residual + (offset_b - offset_a)
            elif p > 0:
                residual = residual + predictor
            current = residual.reshape(*grid_shape, 3)
            outlier = normalized_median_test(current, median_threshold, median_eps)
            current = replace_outliers(current, outlier)
            replaced = outlier & np.all(np.isfinite(current), axis=-1)
            # Unreachable vectors (no valid vector anywhere) fall back to the predictor.
            current = np.where(np.isfinite(current), current, predictor.reshape(current.shape))
            field = current.reshape(n_win, 3)

    centers = np.stack(np.meshgrid(*centres, indexing="ij"), axis=-1)
    return PIVField(centers=centers, displacement=field.reshape(*grid_shape, 3),
                    peak_ratio=ratio.reshape(grid_shape), outlier=outlier, replaced=replaced,
                    window=window, overlap=overlap, passes=passes)
