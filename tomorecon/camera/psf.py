"""The particle image model of a camera: a Gaussian point spread function (PSF).

Image model
-----------
A particle of total intensity ``I`` (counts) that projects to ``(u_p, v_p)``
(pixel coordinates: u along columns, v along rows, pixel ``(row, col)``
covering ``[col - 1/2, col + 1/2] x [row - 1/2, row + 1/2]``) leaves the
pixel-integrated Gaussian spot of standard deviation ``sigma`` (pixels; the
particle image diameter, the e^-2 full width, is ``d_tau = 4 sigma``)::

    S(row, col) = I * w(col; u_p) * w(row; v_p),
    w(c; u) = Phi((c + 1/2 - u) / sigma) - Phi((c - 1/2 - u) / sigma),

with ``Phi`` the standard normal CDF, evaluated on a window of
``+-(ceil(3 sigma) + 1)`` pixels about the pixel nearest to ``(u_p, v_p)`` and
renormalised to sum to 1 over the window on each axis, so that every spot
carries exactly ``I`` counts (before the frame cuts it). This is the image
model of the synthetic cases (:mod:`tomorecon.synthesis.render` renders with
:func:`render_spots`), and the particle image model that particle-space
reconstruction (IPR, Wieneke 2013) projects its particles through.

:class:`GaussianPSF` lets ``sigma`` vary over the image, as a real lens's
blur does (astigmatism, focus across a Scheimpflug sensor): the image is cut
into ``regions = (ny, nx)`` equal rectangles, each with its own ``sigma``, and
``sigma`` at any point is the bilinear interpolation between the region
centres (constant beyond the outermost centres). :func:`estimate_psf` measures
it from recorded images: the optical transfer function of Schanz et al.
(2013), reduced to a Gaussian, from isolated particle images fitted region by
region.

References
----------
.. [1] D. Schanz, S. Gesemann, A. Schröder, B. Wieneke, M. Novara,
   "Non-uniform optical transfer functions in particle imaging: calibration
   and application to tomographic reconstruction", Meas. Sci. Technol. 24,
   024009 (2013), doi:10.1088/0957-0233/24/2/024009
.. [2] B. Wieneke, "Iterative reconstruction of volumetric particle
   distribution", Meas. Sci. Technol. 24, 024008 (2013),
   doi:10.1088/0957-0233/24/2/024008
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from tomorecon.camera.selfcal import detect_particles
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, shape_text
from tomorecon.core.errors import TomoreconError

__all__ = ["CHUNK_ENTRIES", "GaussianPSF", "estimate_psf", "render_spots"]

#: Entries of the (particles x window) weight arrays per chunk of :func:`render_spots`:
#: bounds the temporary memory (about 100 MB over all temporaries) whatever the spot size.
CHUNK_ENTRIES = 1 << 22

_PSF_KEYS = ("model", "sigma_px", "regions", "image_size_px", "n_particles", "notes")


# --- rendering ---------------------------------------------------------------------------


def _axis_weights(centre: np.ndarray, first: np.ndarray, n_win: int,
                  sigma: float | np.ndarray) -> np.ndarray:
    """Pixel-integrated, window-normalised Gaussian weights, shape (n, n_win).

    ``first`` is the index of each particle's first window pixel; ``sigma`` a
    scalar or an (n, 1) column.
    """
    # edges of the window's pixels relative to the particle, in units of sigma
    edges = (first[:, None] + (np.arange(n_win + 1) - 0.5)[None, :] - centre[:, None]) / sigma
    cdf = ndtr(edges)
    w = np.diff(cdf, axis=1)
    return w / (cdf[:, -1:] - cdf[:, :1])


def _render(uv: np.ndarray, intensities: np.ndarray, shape: tuple[int, int],
            sigma: float | np.ndarray, chunk_entries: int = CHUNK_ENTRIES) -> np.ndarray:
    """Spots of a uniform (scalar) or per-particle ((N,) array) sigma; no checks.

    Particles are grouped by window half-width; a uniform sigma is one group,
    the computation of the synthetic images exactly.
    """
    height, width = shape
    uniform = np.ndim(sigma) == 0
    if uniform:
        half: int | np.ndarray = math.ceil(3.0 * sigma) + 1
    else:
        safe = np.where(np.isfinite(sigma) & (sigma > 0), sigma, 1.0)
        half = (np.ceil(3.0 * safe) + 1).astype(np.int64)
    # nearest pixel; keep only particles whose window overlaps the frame
    with np.errstate(invalid="ignore"):
        near = np.floor(uv + 0.5)
        keep = (np.isfinite(uv).all(axis=1) & (intensities > 0)
                & (near[:, 0] >= -half) & (near[:, 0] <= width - 1 + half)
                & (near[:, 1] >= -half) & (near[:, 1] <= height - 1 + half))
    uv, near, inten = uv[keep], near[keep].astype(np.int64), intensities[keep]
    if uniform:
        groups = [(half, slice(None), sigma)]
        pad = 2 * half
    else:
        half, sig = half[keep], np.asarray(sigma, dtype=np.float64)[keep]
        groups = [(int(h), half == h, sig[half == h][:, None]) for h in np.unique(half)]
        pad = 2 * int(half.max()) if half.size else 0
    # accumulate into a frame padded by twice the largest window half-width (a kept
    # window reaches up to 2 half pixels beyond the frame), so that every window pixel
    # has its own index and nothing needs masking; crop at the end
    pw, ph = width + 2 * pad, height + 2 * pad
    flat = np.zeros(ph * pw)
    for h, sel, sig_g in groups:
        n_win = 2 * h + 1
        uv_g, near_g, inten_g = uv[sel], near[sel], inten[sel]
        # window pixel (i, j) of a particle lies at frame (row, col) = near - h + (i, j),
        # padded flat index (near_row + pad - h + i) * pw + near_col + pad - h + j
        offs = (np.arange(n_win) * pw)[:, None] + np.arange(n_win)[None, :]
        base = (near_g[:, 1] + pad - h) * pw + near_g[:, 0] + pad - h
        # particles in raster order: the scattered adds of bincount then hit cache lines
        order = np.argsort(base, kind="stable")
        uv_g, near_g, inten_g, base = uv_g[order], near_g[order], inten_g[order], base[order]
        if not uniform:
            sig_g = sig_g[order]
        chunk = max(1, chunk_entries // (n_win * n_win))
        for s in range(0, uv_g.shape[0], chunk):
            sl = slice(s, s + chunk)
            sg = sig_g if uniform else sig_g[sl]
            first = near_g[sl] - h  # first window column / row, frame coordinates
            wx = _axis_weights(uv_g[sl, 0], first[:, 0], n_win, sg) * inten_g[sl, None]
            wy = _axis_weights(uv_g[sl, 1], first[:, 1], n_win, sg)
            vals = np.einsum("ni,nj->nij", wy, wx)
            idx = base[sl, None] + offs.ravel()[None, :]
            flat += np.bincount(idx.ravel(), weights=vals.ravel(), minlength=ph * pw)
    return flat.reshape(ph, pw)[pad:pad + height, pad:pad + width].copy()


def _check_spots(uv: object, intensities: object, shape: object) -> tuple[np.ndarray, np.ndarray,
                                                                         tuple[int, int]]:
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise TomoreconError(f"uv must have shape (N, 2) (u, v pixel coordinates), got "
                             f"shape {uv.shape}")
    inten = np.asarray(intensities, dtype=np.float64)
    if inten.shape != (uv.shape[0],):
        raise TomoreconError(f"intensities must have shape ({uv.shape[0]},), one per point of "
                             f"uv, got shape {inten.shape}")
    if not isinstance(shape, Sequence) or len(shape) != 2:
        raise TomoreconError(f"shape must be (height, width) in pixels, got {shape!r}")
    height, width = (check_int("shape", s, minimum=1) for s in shape)
    return uv, inten, (height, width)


def render_spots(uv: np.ndarray, intensities: np.ndarray, shape: tuple[int, int],
                 sigma: float, *, chunk_entries: int = CHUNK_ENTRIES) -> np.ndarray:
    """Noise-free image of Gaussian particle spots of one standard deviation.

    Pixel-integrated Gaussian spots on a window of ``+-(ceil(3 sigma) + 1)``
    pixels about each particle's nearest pixel, normalised to carry the
    particle's intensity (see :mod:`tomorecon.camera.psf`), accumulated with one
    :func:`numpy.bincount` per chunk of particles (no Python loop over
    particles). The synthetic images of :func:`tomorecon.synthesis.render_images`
    are this signal.

    Parameters
    ----------
    uv : ndarray, shape (N, 2)
        ``(u, v)`` = (column, row) pixel coordinates of the particles; rows with a
        NaN (behind the camera) leave no signal.
    intensities : ndarray, shape (N,)
        Total signal of each particle, counts; particles with intensity <= 0
        leave no signal.
    shape : (height, width)
        Image size, pixels.
    sigma : float
        Standard deviation of the spots, pixels, > 0 (``d_tau = 4 sigma``).
    chunk_entries : int, default :data:`CHUNK_ENTRIES`
        Window weights per chunk of particles (bounds the temporary memory,
        about 24 bytes an entry); the result does not depend on it beyond
        rounding.

    Returns
    -------
    ndarray, shape (height, width), float64
        Counts. Spots that straddle the frame are cut by it.

    Raises
    ------
    TomoreconError
        For a non-positive or non-finite ``sigma``, ``uv`` not (N, 2),
        ``intensities`` not (N,) or a ``shape`` that is not two positive integers.
    """
    sigma = check_float("sigma", sigma, minimum=0.0, strict=True)
    chunk_entries = check_int("chunk_entries", chunk_entries, minimum=1)
    uv, inten, shape = _check_spots(uv, intensities, shape)
    return _render(uv, inten, shape, sigma, chunk_entries)


# --- the PSF -----------------------------------------------------------------------------


def _check_regions(regions: object) -> tuple[int, int]:
    if (isinstance(regions, str | bytes) or not isinstance(regions, Sequence | np.ndarray)
            or len(regions) != 2):
        raise TomoreconError(f"regions must be (ny, nx), two positive integers, got {regions!r}")
    ny, nx = (check_int("regions", r, minimum=1) for r in regions)
    return ny, nx


def _sigma_grid(sigma_px: object, regions: tuple[int, int] | None) -> np.ndarray:
    if isinstance(sigma_px, numbers.Real) and not isinstance(sigma_px, bool):
        grid = np.full(regions or (1, 1), float(sigma_px))
    else:
        try:
            grid = np.array(sigma_px, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TomoreconError(f"sigma_px must be a number or an (ny, nx) array of numbers, "
                                 f"got {sigma_px!r}") from exc
        if grid.ndim == 0:
            grid = np.full(regions or (1, 1), float(grid))
        if grid.ndim != 2 or grid.size == 0:
            raise TomoreconError(f"sigma_px must be a number or an (ny, nx) array, got shape "
                                 f"{grid.shape}")
        if regions is not None and grid.shape != regions:
            raise TomoreconError(f"regions {regions} does not match the shape {grid.shape} of "
                                 f"sigma_px")
    if not np.all(np.isfinite(grid)) or np.any(grid <= 0):
        raise TomoreconError(f"sigma_px must be finite and > 0 pixels, got {grid.tolist()}")
    return grid


@dataclass(frozen=True, eq=False, repr=False)
class GaussianPSF(CompactRepr):
    """A camera's Gaussian particle image model, uniform or varying over the image.

    Parameters / attributes
    -----------------------
    sigma_px : float or array_like, shape (ny, nx)
        Standard deviation of the particle images, pixels (``d_tau = 4 sigma``);
        one value for a uniform PSF, or one per region. Stored as a read-only
        (ny, nx) float64 array.
    regions : (ny, nx), optional
        The grid of regions: ``ny`` equal bands of rows by ``nx`` of columns.
        Default the shape of ``sigma_px`` ((1, 1) for one value, which a
        ``regions`` given with it broadcasts to).
    image_size_px : (width, height), optional
        The camera's image size (the order of the cameras' ``image_size_px``);
        required when there is more than one region, as it places the regions.
    n_particles : array_like of int, shape (ny, nx), optional
        Particle images each region's ``sigma`` was measured on
        (:func:`estimate_psf`).
    notes : tuple of str
        What the estimate had to do (regions given the global value).

    Notes
    -----
    Region ``(i, j)`` covers rows ``[i H / ny, (i + 1) H / ny) - 1/2`` and
    columns ``[j W / nx, (j + 1) W / nx) - 1/2`` in pixel coordinates; its
    ``sigma`` holds at its centre, and :meth:`sigma_at` interpolates bilinearly
    between the centres, constant beyond the outermost ones (Schanz et al.
    2013, doi:10.1088/0957-0233/24/2/024009, interpolate their per-region
    transfer functions the same way).
    """

    sigma_px: np.ndarray
    regions: tuple[int, int] | None = None
    image_size_px: tuple[int, int] | None = None
    n_particles: np.ndarray | None = None
    notes: tuple[str, ...] = ()

    _repr_fields = ("sigma_px", "regions", "image_size_px", "n_particles")

    def __post_init__(self) -> None:
        regions = None if self.regions is None else _check_regions(self.regions)
        grid = _sigma_grid(self.sigma_px, regions)
        grid.flags.writeable = False
        object.__setattr__(self, "sigma_px", grid)
        object.__setattr__(self, "regions", (int(grid.shape[0]), int(grid.shape[1])))
        size = self.image_size_px
        if size is not None:
            if isinstance(size, str | bytes) or not isinstance(size, Sequence | np.ndarray) \
                    or len(size) != 2:
                raise TomoreconError(f"image_size_px must be (width, height), got {size!r}")
            size = tuple(check_int("image_size_px", s, minimum=1) for s in size)
            object.__setattr__(self, "image_size_px", size)
        elif self.regions != (1, 1):
            raise TomoreconError(f"image_size_px: a PSF of {self.regions[0]} x "
                                 f"{self.regions[1]} regions needs the image size "
                                 f"(width, height) that places them")
        if self.n_particles is not None:
            n = np.array(self.n_particles)
            if n.shape != self.regions or n.dtype.kind not in "iu" or np.any(n < 0):
                raise TomoreconError(f"n_particles must be non-negative integers of shape "
                                     f"{self.regions} (one per region), got {n.tolist()!r}")
            n = n.astype(np.int64)
            n.flags.writeable = False
            object.__setattr__(self, "n_particles", n)
        if isinstance(self.notes, str) or not all(isinstance(s, str) for s in self.notes):
            raise TomoreconError(f"notes must be a sequence of strings, got {self.notes!r}")
        object.__setattr__(self, "notes", tuple(self.notes))

    @classmethod
    def from_diameter(cls, diameter_px: float) -> GaussianPSF:
        """The uniform PSF of particle images of diameter ``d_tau = 4 sigma`` pixels."""
        d = check_float("diameter_px", diameter_px, minimum=0.0, strict=True)
        return cls(d / 4.0)

    @property
    def uniform(self) -> bool:
        """True when every region has the same ``sigma`` (one value everywhere)."""
        return bool(np.all(self.sigma_px == self.sigma_px.flat[0]))

    @property
    def diameter_px(self) -> np.ndarray:
        """Particle image diameters ``d_tau = 4 sigma`` per region, pixels, (ny, nx)."""
        return 4.0 * self.sigma_px

    def sigma_at(self, uv: np.ndarray) -> np.ndarray:
        """``sigma`` at image points, pixels, bilinear between the region centres.

        Parameters
        ----------
        uv : ndarray, shape (N, 2)
            ``(u, v)`` pixel coordinates; a NaN row gives NaN.

        Returns
        -------
        ndarray, shape (N,)
        """
        uv = np.asarray(uv, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise TomoreconError(f"uv must have shape (N, 2), got shape {uv.shape}")
        if self.uniform:
            out = np.full(uv.shape[0], float(self.sigma_px.flat[0]))
            out[~np.isfinite(uv).all(axis=1)] = np.nan
            return out
        width, height = self.image_size_px
        ny, nx = self.regions
        with np.errstate(invalid="ignore"):
            fu = np.clip((uv[:, 0] + 0.5) * nx / width - 0.5, 0.0, nx - 1.0)
            fv = np.clip((uv[:, 1] + 0.5) * ny / height - 0.5, 0.0, ny - 1.0)
        ok = np.isfinite(fu) & np.isfinite(fv)
        fu, fv = np.where(ok, fu, 0.0), np.where(ok, fv, 0.0)
        j0 = np.minimum(np.floor(fu).astype(np.int64), max(nx - 2, 0))
        i0 = np.minimum(np.floor(fv).astype(np.int64), max(ny - 2, 0))
        j1, i1 = np.minimum(j0 + 1, nx - 1), np.minimum(i0 + 1, ny - 1)
        t, s = fu - j0, fv - i0
        g = self.sigma_px
        out = ((1 - s) * ((1 - t) * g[i0, j0] + t * g[i0, j1])
               + s * ((1 - t) * g[i1, j0] + t * g[i1, j1]))
        out[~ok] = np.nan
        return out

    def render(self, uv: np.ndarray, intensities: np.ndarray,
               shape: tuple[int, int]) -> np.ndarray:
        """Noise-free image of particle spots through this PSF, float64 counts.

        A uniform PSF renders exactly as :func:`render_spots`; otherwise every
        particle's spot has ``sigma_at`` its own position (particles grouped by
        window size, no Python loop over particles).

        Parameters
        ----------
        uv : ndarray, shape (N, 2)
            Pixel coordinates (NaN rows leave no signal).
        intensities : ndarray, shape (N,)
            Total signal of each particle, counts.
        shape : (height, width)
            Must match ``image_size_px`` when that is set.

        Returns
        -------
        ndarray, shape (height, width), float64
        """
        uv, inten, shape = _check_spots(uv, intensities, shape)
        if self.image_size_px is not None and shape != self.image_size_px[::-1]:
            raise TomoreconError(f"shape {shape} (height, width) does not match the PSF's "
                                 f"image_size_px {self.image_size_px} (width, height)")
        if self.uniform:
            return _render(uv, inten, shape, float(self.sigma_px.flat[0]))
        return _render(uv, inten, shape, self.sigma_at(uv))

    def to_dict(self) -> dict:
        """Plain values for a rig file: ``model = "gaussian"``, ``sigma_px`` (a number for
        one region, else rows of numbers), ``regions`` = ``[ny, nx]`` and, when set,
        ``image_size_px`` = ``[width, height]``, ``n_particles`` and ``notes``."""
        one = self.regions == (1, 1)
        out: dict = {"model": "gaussian",
                     "sigma_px": float(self.sigma_px[0, 0]) if one else self.sigma_px.tolist(),
                     "regions": list(self.regions)}
        if self.image_size_px is not None:
            out["image_size_px"] = list(self.image_size_px)
        if self.n_particles is not None:
            out["n_particles"] = (int(self.n_particles[0, 0]) if one
                                  else self.n_particles.tolist())
        if self.notes:
            out["notes"] = list(self.notes)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> GaussianPSF:
        """The PSF of :meth:`to_dict`; unknown keys are refused by name."""
        if not isinstance(data, dict):
            raise TomoreconError(f"psf: expected a table, got {data!r}")
        unknown = sorted(set(data) - set(_PSF_KEYS))
        if unknown:
            raise TomoreconError(f"psf: unknown key(s) {', '.join(unknown)}; allowed: "
                                 f"{', '.join(_PSF_KEYS)}")
        if data.get("model", "gaussian") != "gaussian":
            raise TomoreconError(f"psf: model must be 'gaussian', got {data['model']!r}")
        if "sigma_px" not in data:
            raise TomoreconError("psf: sigma_px is missing")
        regions = data.get("regions")
        n = data.get("n_particles")
        if isinstance(n, numbers.Integral) and not isinstance(n, bool):
            n = np.full(tuple(regions) if regions is not None else (1, 1), int(n))
        notes = data.get("notes", ())
        if isinstance(notes, str):
            raise TomoreconError(f"psf: notes must be a list of strings, got {notes!r}")
        return cls(data["sigma_px"], regions, data.get("image_size_px"), n, tuple(notes))

    def _repr_items(self) -> list[tuple[str, str]]:
        s = self.sigma_px
        sigma = (f"{s.flat[0]:.4g}" if self.uniform
                 else f"{s.min():.4g}..{s.max():.4g} over {shape_text(self.regions)}")
        items = [("sigma_px", sigma), ("regions", shape_text(self.regions))]
        if self.image_size_px is not None:
            items.append(("image_size_px", shape_text(self.image_size_px)))
        if self.n_particles is not None:
            items.append(("n_particles", str(int(self.n_particles.sum()))))
        return items


# --- the estimate ------------------------------------------------------------------------


def _frames(image: object) -> list[np.ndarray]:
    if isinstance(image, np.ndarray):
        items = [image]
    elif isinstance(image, Sequence) and not isinstance(image, str | bytes) and image \
            and all(isinstance(f, np.ndarray) for f in image):
        items = list(image)
    else:
        raise TomoreconError(f"image must be a 2D array or a non-empty sequence of 2D arrays "
                             f"(frames of one camera), got {type(image).__name__}")
    shape = items[0].shape
    for f in items:
        if f.ndim != 2 or min(f.shape) < 3:
            raise TomoreconError(f"image must be a 2D array of at least 3 x 3 pixels (or a "
                                 f"sequence of them), got shape {f.shape}")
        if f.shape != shape:
            raise TomoreconError(f"image: every frame must have the same shape, got {shape} "
                                 f"and {f.shape}")
    return items


def _spot_model(p: np.ndarray, cols: np.ndarray, rows: np.ndarray,
                jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Pixel-integrated Gaussian ``A wy wx + b`` on a window and its Jacobian."""
    amp, u0, v0, sig, b = p

    def axis(c: np.ndarray, x0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        hi, lo = (c + 0.5 - x0) / sig, (c - 0.5 - x0) / sig
        phi_hi, phi_lo = np.exp(-0.5 * hi * hi), np.exp(-0.5 * lo * lo)
        k = 1.0 / (math.sqrt(2.0 * math.pi) * sig)
        w = ndtr(hi) - ndtr(lo)
        return w, -k * (phi_hi - phi_lo), -k * (hi * phi_hi - lo * phi_lo)

    wx, dwx_du, dwx_ds = axis(cols, u0)
    wy, dwy_dv, dwy_ds = axis(rows, v0)
    model = amp * np.outer(wy, wx) + b
    if not jac:
        return model.ravel(), None
    J = np.column_stack([
        np.outer(wy, wx).ravel(),
        amp * np.outer(wy, dwx_du).ravel(),
        amp * np.outer(dwy_dv, wx).ravel(),
        amp * (np.outer(dwy_ds, wx) + np.outer(wy, dwx_ds)).ravel(),
        np.ones(wx.size * wy.size)])
    return model.ravel(), J


def _fit_spot(window: np.ndarray, r: int, c: int, h: int, u: float, v: float,
              sigma0: float) -> np.ndarray | None:
    """Least-squares fit ``(amplitude, u, v, sigma, offset)`` of one particle image."""
    from scipy.optimize import least_squares

    rows, cols = np.arange(r - h, r + h + 1.0), np.arange(c - h, c + h + 1.0)
    data = window.ravel()
    p0 = np.array([max(float(data.sum()), 1e-9), u, v, sigma0, 0.0])
    lo = [0.0, c - 1.0, r - 1.0, 0.1, -np.inf]
    hi = [np.inf, c + 1.0, r + 1.0, float(h), np.inf]
    p0 = np.clip(p0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    try:
        fit = least_squares(lambda p: _spot_model(p, cols, rows, False)[0] - data, p0,
                            jac=lambda p: _spot_model(p, cols, rows, True)[1],
                            bounds=(lo, hi), method="trf", x_scale="jac")
    except (ValueError, np.linalg.LinAlgError):
        return None
    p = fit.x
    if not fit.success or not np.all(np.isfinite(p)) or p[0] <= 0:
        return None
    # a width or centre at its bound is a failed fit (a blend, a hot pixel), not a measure
    if not (0.1 * 1.01 < p[3] < 0.99 * h) or abs(p[1] - c) > 0.99 or abs(p[2] - r) > 0.99:
        return None
    return p


def estimate_psf(image: np.ndarray | Sequence[np.ndarray], *,
                 regions: tuple[int, int] = (1, 1), threshold: float | None = None,
                 background: float | None = None, min_particles: int = 10,
                 isolation: float = 3.0) -> GaussianPSF:
    """Measure a camera's Gaussian PSF from its particle images, region by region.

    The optical transfer function calibration of Schanz et al. (2013) reduced
    to a Gaussian:

    1. detect the particle images of every frame (:func:`detect_particles
       <tomorecon.camera.selfcal.detect_particles>` with ``threshold`` and
       ``background``) and take a first width ``sigma_0`` from the log-curvature
       of their peaks (the median over all of them);
    2. keep the isolated ones: nearest other detection farther than
       ``isolation * d_tau_0 = 4 isolation sigma_0`` pixels, the fit window
       ``+-(ceil(3 sigma_0) + 1)`` inside the frame, no pixel at the image
       dtype's maximum (saturated);
    3. fit each one's window, less the background, with a pixel-integrated
       Gaussian ``A w(row; v) w(col; u) + b`` (amplitude, sub-pixel centre,
       ``sigma``, offset) by least squares (:func:`scipy.optimize.least_squares`);
    4. assign each fit to the region holding its centre and take the median
       ``sigma`` per region; a region with fewer than ``min_particles`` fits
       gets the median of all of them, which ``notes`` records.

    Parameters
    ----------
    image : ndarray (height, width) or a sequence of them
        One camera's recorded image(s), counts; several frames pool their
        particles. Background-subtracted images (:func:`tomorecon.preprocess.
        preprocess`) or raw ones (``background`` is then the level to remove).
    regions : (ny, nx), default (1, 1)
        Bands of rows by bands of columns, each with its own ``sigma``.
    threshold : float, optional
        Detection threshold above the background, counts (default that of
        :func:`detect_particles`).
    background : float, optional
        Counts; default each frame's median.
    min_particles : int, default 10
        Fits a region needs for its own ``sigma``; at least this many in all.
    isolation : float, default 3.0
        Required distance to the nearest other detection, in particle image
        diameters. Below about 2, a neighbour's spot reaches the fit window and
        widens the estimate.

    Returns
    -------
    GaussianPSF
        ``sigma_px`` per region, ``image_size_px`` of the frames, ``n_particles``
        (fits per region) and ``notes``.

    Raises
    ------
    TomoreconError
        For an image that is not 2D (or frames of different shapes), bad
        ``regions``, ``min_particles`` < 1, ``isolation`` <= 0, or fewer than
        ``min_particles`` isolated particle images in all.

    References
    ----------
    .. [1] D. Schanz, S. Gesemann, A. Schröder, B. Wieneke, M. Novara,
       "Non-uniform optical transfer functions in particle imaging: calibration
       and application to tomographic reconstruction", Meas. Sci. Technol. 24,
       024009 (2013), doi:10.1088/0957-0233/24/2/024009
    """
    from scipy.spatial import cKDTree

    frames = _frames(image)
    ny, nx = _check_regions(regions)
    min_particles = check_int("min_particles", min_particles, minimum=1)
    isolation = check_float("isolation", isolation, minimum=0.0, strict=True)
    height, width = frames[0].shape
    if ny > height or nx > width:
        raise TomoreconError(f"regions {(ny, nx)} must not exceed the image's {height} x {width} "
                             f"pixels")

    # 1. detections and a first width from the peaks' log-curvature
    found = []
    curv_sigma = []
    for f in frames:
        img = np.asarray(f, dtype=np.float64)
        bg = float(np.median(img)) if background is None else check_float("background",
                                                                          background)
        uv, heights = detect_particles(img, threshold=threshold, background=bg)
        a = img - bg
        r, c = np.floor(uv[:, 1] + 0.5).astype(np.int64), np.floor(uv[:, 0] + 0.5).astype(np.int64)
        r, c = np.clip(r, 1, height - 2), np.clip(c, 1, width - 2)
        la = np.log(np.maximum(a, 1e-3 * max(float(heights.min(initial=1.0)), 1.0)))
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in (la[r, c - 1] - 2 * la[r, c] + la[r, c + 1],
                      la[r - 1, c] - 2 * la[r, c] + la[r + 1, c]):
                var = -1.0 / k - 1.0 / 12.0  # pixel integration adds 1/12 px^2
                curv_sigma.append(np.sqrt(var[np.isfinite(var) & (k < 0) & (var > 0)]))
        found.append((f, a, uv, r, c))
    pooled = np.concatenate(curv_sigma) if curv_sigma else np.zeros(0)
    if pooled.size == 0:
        raise TomoreconError(f"image: no particle images found (threshold {threshold!r}); "
                             f"min_particles = {min_particles} isolated ones are needed")
    sigma0 = float(np.clip(np.median(pooled), 0.3, 20.0))
    h = math.ceil(3.0 * sigma0) + 1
    radius = isolation * 4.0 * sigma0

    # 2.-3. isolated particle images, fitted one by one
    fits = []
    for f, a, uv, r, c in found:
        if uv.shape[0] == 0:
            continue
        if uv.shape[0] > 1:
            dist = cKDTree(uv).query(uv, k=2)[0][:, 1]
        else:
            dist = np.full(1, np.inf)
        ok = ((dist > radius) & (r >= h) & (r <= height - 1 - h) & (c >= h)
              & (c <= width - 1 - h))
        top = np.iinfo(f.dtype).max if f.dtype.kind in "iu" else None
        for n in np.flatnonzero(ok):
            rows, cols = slice(r[n] - h, r[n] + h + 1), slice(c[n] - h, c[n] + h + 1)
            if top is not None and np.any(f[rows, cols] >= top):
                continue
            p = _fit_spot(a[rows, cols], int(r[n]), int(c[n]), h, float(uv[n, 0]),
                          float(uv[n, 1]), sigma0)
            if p is not None:
                fits.append(p)
    if len(fits) < min_particles:
        raise TomoreconError(f"min_particles: found {len(fits)} isolated particle image(s) "
                             f"(nearest neighbour beyond {radius:.3g} px = isolation "
                             f"{isolation:g} x d_tau {4 * sigma0:.3g} px), fewer than "
                             f"min_particles = {min_particles}; pool more frames, lower the "
                             f"seeding or the isolation")
    P = np.array(fits)
    sig = P[:, 3]
    iy = np.clip(np.floor((P[:, 2] + 0.5) * ny / height).astype(np.int64), 0, ny - 1)
    ix = np.clip(np.floor((P[:, 1] + 0.5) * nx / width).astype(np.int64), 0, nx - 1)

    # 4. median per region, the global median where a region has too few
    overall = float(np.median(sig))
    grid = np.full((ny, nx), overall)
    counts = np.zeros((ny, nx), dtype=np.int64)
    np.add.at(counts, (iy, ix), 1)
    notes = []
    for i in range(ny):
        for j in range(nx):
            if counts[i, j] >= min_particles:
                grid[i, j] = float(np.median(sig[(iy == i) & (ix == j)]))
            elif (ny, nx) != (1, 1):
                notes.append(f"region ({i}, {j}): {counts[i, j]} particle image(s), fewer than "
                             f"min_particles = {min_particles}; given the global median "
                             f"sigma {overall:.4g} px")
    return GaussianPSF(grid, (ny, nx), (width, height), counts, tuple(notes))
