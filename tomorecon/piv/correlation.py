"""FFT cross-correlation of interrogation-window pairs, batch by batch, in float32.

One call of :func:`_correlate` takes a batch of window pairs - strided views into
two float32 volumes (windows on the regular grid, no copy) or gathered windows
(:func:`_gather`, when a pass offsets them) - transforms every window with a real
FFT (``scipy.fft.rfftn`` / ``irfftn`` in single precision, ``workers`` threads),
removes its mean by zeroing the spectrum's zero-frequency bin, correlates the pairs
and returns the sub-voxel peak of each. The correlation is left unnormalised: the
peak fit and the peak ratio are ratios of correlation values of one window, which a
positive factor per window does not change, and each window's standard deviation
(from its spectrum, by Parseval) serves only to recognise empty windows.

Every number of a window's result depends on that window's voxels only: the batch
it is in and the thread count do not change a bit of it (pocketfft transforms each
window's lines alike whichever thread takes them and however the batch is shaped,
and every reduction runs over one window's own values).

:func:`_batch_bytes` is the working memory of a batch of window pairs, the figure
the memory budget bounds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.fft

from tomorecon.piv.peaks import _subvoxel

# A window whose standard deviation is at most this fraction of the largest absolute
# value of the volumes is empty: eight float32 rounding steps of the largest value. A
# constant window's spectrum keeps FFT rounding of about 4e-7 of its value outside
# the zero frequency, which this flags; real contrast is far above it.
_EMPTY_STD = 2.0**-20

# Windows whose second correlation peak is looked for at once (a few: they stay in cache).
_RATIO_BLOCK = 2

# Volumes whose largest absolute value lies outside [2^-32, 2^32] have their spectra
# rescaled, so that products of spectra stay well inside the float32 range.
_SAFE_SCALE = 2.0**32


def _spectrum_bytes(w: int) -> int:
    """Bytes of one window's half spectrum (complex64, w x w x (w // 2 + 1))."""
    return 8 * w * w * (w // 2 + 1)


def _pair_bytes(w: int, gathered: bool = False) -> int:
    """Peak working memory of one window pair in a batch, bytes.

    The stages of :func:`_correlate`, with half spectra of ``S`` bytes and float32
    windows of ``m = w^3`` values: both spectra (``2S``), and with gathered windows
    (:func:`_gather`) the second window beside them while it is transformed
    (``4m``); the inverse FFT's product spectrum and correlation (``S + 4m``, less
    than ``2S``). Plus 768 bytes of per-window vectors (origins, peaks, neighbours).
    The peak ratio's search takes :func:`_ratio_bytes` per batch besides.
    Calibrated with tracemalloc: pocketfft makes no copy of a spectrum.
    """
    return 2 * _spectrum_bytes(w) + (4 * w**3 if gathered else 0) + 768


def _ratio_bytes(w: int) -> int:
    """Working memory of the second-peak search, per batch: two stages of the maximum
    filter and the local-maximum mask for :data:`_RATIO_BLOCK` windows."""
    return 9 * w**3 * _RATIO_BLOCK


def _batch_bytes(n: int, w: int, gathered: bool = False) -> int:
    """Peak working memory of a batch of ``n`` window pairs, bytes."""
    return n * _pair_bytes(w, gathered) + _ratio_bytes(w)


def _gather(src: np.ndarray, origins: np.ndarray, w: int) -> np.ndarray:
    """The windows ``src[o : o + w]`` at ``origins`` (n, 3), float32 (n, w, w, w).

    Voxels beyond the volume (window offsets of a ``deform=False`` pass) are zero.
    """
    shape = np.array(src.shape)
    room = shape - w
    clipped = np.clip(origins, 0, room)
    view = np.lib.stride_tricks.sliding_window_view(src, (w, w, w))
    out = view[clipped[:, 0], clipped[:, 1], clipped[:, 2]]
    for i in np.flatnonzero(np.any(clipped != origins, axis=1)):
        o = origins[i]
        lo = np.maximum(o, 0)
        hi = np.minimum(o + w, shape)
        out[i] = 0.0
        if np.all(hi > lo):
            out[i][tuple(slice(a - b, c - b) for a, b, c in zip(lo, o, hi, strict=True))] = \
                src[tuple(slice(a, c) for a, c in zip(lo, hi, strict=True))]
    return out


def _spectrum(windows: np.ndarray, w: int, *, empty_level: float, scale: float,
              workers: int) -> tuple[np.ndarray, np.ndarray]:
    """Half spectra (n, w, w, w // 2 + 1) of the windows with their means removed, and
    which windows are empty.

    ``windows`` is any float32 array (..., w, w, w), a strided view included (pocketfft
    reads it in place). The spectra are divided by ``scale`` unless it is within
    [2^-32, 2^32]. The standard deviation comes from the spectrum by Parseval:
    ``sum_p a'(p)^2 = sum_k |A'(k)|^2 / w^3`` over the full spectrum, whose half
    spectrum counts every bin twice except the planes k2 = 0 and k2 = w/2.
    """
    spec = scipy.fft.rfftn(windows, axes=(-3, -2, -1), workers=workers)
    spec = spec.reshape(-1, w, w, w // 2 + 1)
    n = spec.shape[0]
    spec[:, 0, 0, 0] = 0.0  # the mean
    if not (1.0 / _SAFE_SCALE <= scale <= _SAFE_SCALE):
        spec *= np.float32(1.0 / scale)
        empty_level = empty_level / scale
    flat = spec.view(np.float32).reshape(n, -1)
    energy = 2.0 * np.einsum("ij,ij->i", flat, flat).astype(np.float64)
    single = [0, w // 2] if w % 2 == 0 else [0]
    for k in single:
        plane = spec[:, :, :, k]
        energy -= np.einsum("ijk,ijk->i", plane.real, plane.real).astype(np.float64)
        energy -= np.einsum("ijk,ijk->i", plane.imag, plane.imag).astype(np.float64)
    m = float(w) ** 3
    std = np.sqrt(np.maximum(energy, 0.0)) / m
    return spec, std <= empty_level


def _max3_wrap(x: np.ndarray, axis: int) -> np.ndarray:
    """The maximum of every entry and its two circular neighbours along ``axis``, new array.

    ``x`` is C-contiguous (n, w, w, w) and ``axis`` 1, 2 or 3. The bulk is two maxima of
    the flat array against itself shifted by the axis's stride (long contiguous loops);
    the first and last layer along the axis, which that pairs with the wrong
    neighbour, are then redone with their circular neighbours. Three of these (one
    per axis) give the maximum over the 3x3x3 circular neighbourhood exactly (a
    maximum has no rounding), what ``ndimage.maximum_filter(x, size=(1, 3, 3, 3),
    mode="wrap")`` gives, in about a tenth of its time.
    """
    w = x.shape[axis]
    stride = int(np.prod(x.shape[axis + 1:]))
    flat = x.reshape(-1)
    out = np.empty_like(flat)
    np.maximum(flat[stride:], flat[:-stride], out=out[stride:])
    out[:stride] = flat[:stride]
    np.maximum(out[:-stride], flat[stride:], out=out[:-stride])
    out = out.reshape(x.shape)

    def layer(i: int) -> tuple:
        return (slice(None),) * axis + (i,)

    np.maximum(np.maximum(x[layer(0)], x[layer(1)]), x[layer(w - 1)], out=out[layer(0)])
    np.maximum(np.maximum(x[layer(w - 1)], x[layer(w - 2)]), x[layer(0)],
               out=out[layer(w - 1)])
    return out


def _correlate(win_a: Callable[[], np.ndarray], win_b: Callable[[], np.ndarray], w: int, *,
               want_ratio: bool, empty_level: float, scale: float,
               workers: int) -> tuple[np.ndarray, np.ndarray]:
    """Displacement and peak ratio of a batch of window pairs.

    ``win_a()``, ``win_b()`` give float32 arrays (..., w, w, w) of the same shape, the
    batch's windows in C order of their leading axes (views into the volumes, or
    gathered: called one after the other, so that one gathered batch is held at a
    time).
    The correlation is circular (no zero padding):
    ``c(s) = sum_p a'(p) b'(p + s)`` with the window means removed (to a positive
    factor per window, the normalised correlation, which peaks at the shift ``s`` of
    ``b(p) = a(p - s)``). Circular correlation keeps the ``w^3`` FFT size and has no
    triangular weighting (the bias toward zero of zero-padded correlation); its range
    is [-w/2, w/2), and the multi-pass predictor keeps the residual well inside it.
    Empty windows give NaN displacement and peak ratio 0; the peak ratio is NaN
    elsewhere unless ``want_ratio``.
    """
    kw = {"empty_level": empty_level, "scale": scale, "workers": workers}
    spec, empty = _spectrum(win_a(), w, **kw)
    spec_b, empty_b = _spectrum(win_b(), w, **kw)
    empty |= empty_b
    n = spec.shape[0]
    np.conjugate(spec, out=spec)
    spec *= spec_b
    del spec_b
    cube = scipy.fft.irfftn(spec, s=(w, w, w), axes=(1, 2, 3), workers=workers,
                            overwrite_x=True)
    del spec
    corr = cube.reshape(n, -1)

    rows = np.arange(n)
    flat_peak = np.argmax(corr, axis=1)
    peak = np.stack(np.unravel_index(flat_peak, (w, w, w)), axis=1)  # (n, 3)
    c0 = corr[rows, flat_peak].astype(np.float64)

    half = w // 2
    disp = ((peak + half) % w - half).astype(np.float64)
    for k in range(3):
        lo = peak.copy()
        hi = peak.copy()
        lo[:, k] = (lo[:, k] - 1) % w
        hi[:, k] = (hi[:, k] + 1) % w
        cm = corr[rows, np.ravel_multi_index(lo.T, (w, w, w))].astype(np.float64)
        cp = corr[rows, np.ravel_multi_index(hi.T, (w, w, w))].astype(np.float64)
        disp[:, k] += _subvoxel(cm, c0, cp)
    disp[empty] = np.nan

    if not want_ratio:  # only the final pass reports it
        return disp, np.where(empty, 0.0, np.nan)
    # Second peak: the highest local maximum (over its 26 circular neighbours) outside
    # the 3x3x3 neighbourhood of the first. Taking local maxima keeps the flank of the
    # first peak (which for particle images of sigma >= 1 voxel still holds about 40 %
    # of its height two voxels away) from posing as the second peak.
    offsets = np.stack(np.meshgrid(*([np.arange(-1, 2)] * 3), indexing="ij"), -1).reshape(-1, 3)
    near = (peak[:, None, :] + offsets[None, :, :]) % w  # (n, 27, 3)
    near_flat = np.ravel_multi_index(near.reshape(-1, 3).T, (w, w, w)).reshape(n, 27)
    c1 = np.empty(n)
    for s0 in range(0, n, _RATIO_BLOCK):  # a few windows at a time: in cache, and small
        s1 = min(n, s0 + _RATIO_BLOCK)
        part = cube[s0:s1]
        local = part == _max3_wrap(_max3_wrap(_max3_wrap(part, 3), 2), 1)
        local = local.reshape(s1 - s0, -1)
        local[np.arange(s1 - s0)[:, None], near_flat[s0:s1]] = False
        c1[s0:s1] = np.max(part.reshape(s1 - s0, -1), axis=1, where=local, initial=-np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(c1 > 0, c0 / np.where(c1 > 0, c1, 1.0), np.inf)
    ratio[empty] = 0.0
    return disp, ratio
