"""The ghost level without ground truth: the depth profile of a volume and its slab SNR.

In an experiment the laser illuminates a slab thinner than the reconstructed
volume, so everything the reconstruction puts outside the slab is a ghost (or
noise). The mean intensity of every plane across the depth, and the ratio of
the mean inside the slab to the mean outside, measure the ghost level with no
ground truth at all: the standard check of tomographic PIV experiments
(Scarano 2013). numpy only.

References
----------
Scarano, F. (2013). Tomographic PIV: principles and practice. *Meas. Sci.
Technol.* 24, 012001. https://doi.org/10.1088/0957-0233/24/1/012001
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError

__all__ = ["SlabSNR", "depth_profile", "depth_summary", "detect_slab", "slab_snr"]


def _origin_voxel(grid_or_origin_voxel) -> tuple[np.ndarray, float]:
    """``(origin, voxel_size)`` of a VoxelGrid-like object or an ``(origin, voxel_size)`` pair."""
    g = grid_or_origin_voxel
    if hasattr(g, "origin") and hasattr(g, "voxel_size"):
        origin, voxel = g.origin, g.voxel_size
    elif isinstance(g, tuple | list) and len(g) == 2:
        origin, voxel = g
    else:
        raise TypeError("grid_or_origin_voxel must be a VoxelGrid or a pair (origin, "
                        f"voxel_size), got {type(g).__name__}")
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise TomoreconError(f"origin must be 3 finite numbers (mm), got {origin.tolist()!r}")
    voxel = float(voxel)
    if not (math.isfinite(voxel) and voxel > 0):
        raise TomoreconError(f"voxel_size must be a positive number (mm), got {voxel!r}")
    return origin, voxel


def depth_profile(volume: np.ndarray, grid_or_origin_voxel, axis: int = 2
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The mean intensity of every plane of a volume across one axis.

    Parameters
    ----------
    volume : ndarray, shape (nx, ny, nz)
        Voxel intensities (any real dtype; summed in float64).
    grid_or_origin_voxel : VoxelGrid or (origin, voxel_size)
        Where the volume lies: voxel ``i`` along ``axis`` has its centre at
        ``origin[axis] + (i + 1/2) voxel_size`` (mm).
    axis : {0, 1, 2}, default 2
        The depth axis (z for the usual rigs, whose cameras look along z).

    Returns
    -------
    centres : ndarray, shape (volume.shape[axis],)
        Plane centres, mm.
    mean : ndarray, shape (volume.shape[axis],)
        Mean intensity of each plane over all its voxels (voxels outside a
        region count as zeros, as the volume holds them).

    Raises
    ------
    TomoreconError
        For a volume that is not 3-D, an axis other than 0, 1, 2, or a bad
        origin or voxel size.
    """
    vol = np.asarray(volume)
    if vol.ndim != 3:
        raise TomoreconError(f"volume must be 3-D (nx, ny, nz), got shape {vol.shape}")
    if isinstance(axis, bool) or axis not in (0, 1, 2):
        raise TomoreconError(f"axis must be 0, 1 or 2, got {axis!r}")
    origin, voxel = _origin_voxel(grid_or_origin_voxel)
    other = tuple(a for a in range(3) if a != axis)
    n = vol.shape[axis]
    mean = (vol.sum(axis=other, dtype=np.float64) / (vol.size // n) if vol.size
            else np.zeros(n))
    centres = origin[axis] + (np.arange(n) + 0.5) * voxel
    return centres, np.asarray(mean, dtype=np.float64)


@dataclass(frozen=True, repr=False)
class SlabSNR(CompactRepr):
    """The slab signal-to-noise ratio of a depth profile.

    Attributes
    ----------
    snr : float
        ``inside / outside``; ``inf`` when nothing lies outside but something
        inside, ``nan`` when neither (or no plane lies outside the slab).
    inside, outside : float
        Mean intensity of the planes whose centres lie in ``[z0, z1]``, and of
        the others.
    z0, z1 : float
        The slab, mm.
    n_inside, n_outside : int
        Planes in each.
    """

    snr: float
    inside: float
    outside: float
    z0: float
    z1: float
    n_inside: int
    n_outside: int

    def to_dict(self) -> dict:
        return {"snr": self.snr, "inside": self.inside, "outside": self.outside,
                "z0_mm": self.z0, "z1_mm": self.z1, "n_inside": self.n_inside,
                "n_outside": self.n_outside}

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("snr", short_value(self.snr)), ("inside", short_value(self.inside)),
                ("outside", short_value(self.outside)),
                ("slab_mm", f"{short_value(self.z0)} to {short_value(self.z1)}")]


def _profile_pair(z, profile) -> tuple[np.ndarray, np.ndarray]:
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    p = np.asarray(profile, dtype=np.float64).reshape(-1)
    if z.shape != p.shape:
        raise TomoreconError(f"profile must have one value per z, got {p.size} values for "
                             f"{z.size} z")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(p))):
        raise TomoreconError("z and profile must be finite")
    return z, p


def slab_snr(z, profile, z0: float, z1: float) -> SlabSNR:
    """The mean intensity inside the slab ``[z0, z1]`` over the mean outside it.

    The ghost check of tomographic PIV experiments (Scarano 2013, section
    5.2): with the laser sheet thinner than the reconstructed depth, whatever
    the reconstruction puts outside the sheet is a ghost, so
    ``SNR = mean(profile inside) / mean(profile outside)`` measures the ghost
    level without ground truth.

    Parameters
    ----------
    z : array_like, shape (n,)
        Plane centres, mm (:func:`depth_profile`).
    profile : array_like, shape (n,)
        Mean intensity of each plane.
    z0, z1 : float
        The slab, mm, ``z0 <= z1``; a plane is inside when its centre is.

    Returns
    -------
    SlabSNR

    Raises
    ------
    TomoreconError
        For mismatched or non-finite inputs, ``z0 > z1``, or a slab with no
        plane inside.

    References
    ----------
    Scarano, F. (2013). Tomographic PIV: principles and practice. *Meas.
    Sci. Technol.* 24, 012001. https://doi.org/10.1088/0957-0233/24/1/012001
    """
    z, p = _profile_pair(z, profile)
    z0, z1 = float(z0), float(z1)
    if not (math.isfinite(z0) and math.isfinite(z1)) or z0 > z1:
        raise TomoreconError(f"slab: expected finite z0 <= z1 (mm), got {z0!r} to {z1!r}")
    inside = (z >= z0) & (z <= z1)
    n_in = int(inside.sum())
    if n_in == 0:
        raise TomoreconError(f"slab: no plane centre lies in [{z0:g}, {z1:g}] mm (planes from "
                             f"{z.min(initial=math.nan):g} to {z.max(initial=math.nan):g} mm)")
    m_in = float(p[inside].mean())
    n_out = int(z.size - n_in)
    m_out = float(p[~inside].mean()) if n_out else math.nan
    if n_out == 0 or (m_out == 0.0 and m_in == 0.0):
        snr = math.nan
    elif m_out == 0.0:
        snr = math.inf
    else:
        snr = m_in / m_out
    return SlabSNR(snr, m_in, m_out, z0, z1, n_in, n_out)


def detect_slab(z, profile, *, min_contrast: float = 2.0, n_iter: int = 20
                ) -> tuple[float, float]:
    """The illuminated slab of a depth profile that declares none: its half-level width.

    The profile is split into a bright level (the sheet's plateau) and a dark
    one (the ghosts and noise outside) by the iterative intermeans threshold
    of Ridler and Calvard (1978): ``t = (mean above t + mean below t) / 2``,
    from ``t`` = half the maximum. The slab runs from the first to the last
    crossing of ``t``, each placed between plane centres by linear
    interpolation (clipped to the outermost centres). For a top-hat sheet
    blurred by the particle images this is the half-level width, whose edges
    are the sheet's; for a Gaussian sheet it comes out somewhat wider than the
    FWHM, since its plateau level lies below the peak. A profile whose bright
    planes are on average less than ``min_contrast`` times as bright as its
    dark ones shows no sheet (the noise of a volume lit through its whole
    depth): the slab is then the whole range.

    Parameters
    ----------
    z, profile : array_like, shape (n,)
        Plane centres (mm, increasing) and mean intensities (:func:`depth_profile`).
    min_contrast : float, default 2.0
        The least ratio of the bright planes' mean to the dark ones' that
        counts as a sheet.
    n_iter : int, default 20
        Iterations of the threshold at most (it settles in a few).

    Returns
    -------
    z0, z1 : float
        The slab, mm: the outermost plane centres (the whole range) when the
        profile is flat or shows no sheet.

    Raises
    ------
    TomoreconError
        For mismatched or non-finite inputs, or fewer than one plane.

    References
    ----------
    Ridler, T. W., Calvard, S. (1978). Picture thresholding using an iterative
    selection method. *IEEE Trans. Syst. Man Cybern.* 8, 630-632.
    https://doi.org/10.1109/TSMC.1978.4310039
    """
    z, p = _profile_pair(z, profile)
    if z.size == 0:
        raise TomoreconError("profile: needs at least one plane")
    if z.size > 1 and np.any(np.diff(z) <= 0):
        raise TomoreconError("z must increase from plane to plane")
    lo, hi = float(p.min()), float(p.max())
    if not hi > lo:
        return float(z[0]), float(z[-1])
    t = 0.5 * (lo + hi)
    for _ in range(max(1, int(n_iter))):
        above, below = p[p > t], p[p <= t]
        new = 0.5 * (float(above.mean()) + float(below.mean()))
        if new == t:
            break
        t = new
    bright, dark = float(p[p > t].mean()), float(p[p <= t].mean())
    if not bright >= float(min_contrast) * dark:  # no sheet stands out of the noise
        return float(z[0]), float(z[-1])
    idx = np.flatnonzero(p > t)
    i0, i1 = int(idx[0]), int(idx[-1])
    return _crossing(z, p, t, i0, i0 - 1), _crossing(z, p, t, i1, i1 + 1)


def _crossing(z: np.ndarray, p: np.ndarray, t: float, inner: int, outer: int) -> float:
    """Where the profile crosses ``t`` between the plane ``inner`` (above) and ``outer``."""
    if not 0 <= outer < z.size:
        return float(z[inner])
    f = (p[inner] - t) / (p[inner] - p[outer])  # in (0, 1]: p[outer] <= t < p[inner]
    return float(z[inner] + f * (z[outer] - z[inner]))


def depth_summary(volume: np.ndarray, grid_or_origin_voxel, slab: tuple[float, float] | None
                  = None, axis: int = 2) -> dict:
    """The depth profile and slab SNR of a volume, JSON-ready, for reports and records.

    Parameters
    ----------
    volume, grid_or_origin_voxel, axis
        As :func:`depth_profile`.
    slab : (z0, z1), optional
        The declared illuminated slab, mm; default: :func:`detect_slab`.

    Returns
    -------
    dict
        ``{"depth_profile": {"z_mm": [...], "mean": [...]}, "snr": {"snr",
        "inside", "outside", "z0_mm", "z1_mm", "n_inside", "n_outside",
        "slab": "declared" | "detected"}}``; ``snr`` may be ``inf`` or ``nan``
        (see :class:`SlabSNR`).
    """
    z, prof = depth_profile(volume, grid_or_origin_voxel, axis)
    source = "declared" if slab is not None else "detected"
    if slab is None:
        slab = detect_slab(z, prof)
    z0, z1 = (float(v) for v in slab)
    inside = (z >= z0) & (z <= z1)
    if not inside.any():  # a slab thinner than a plane: take the plane holding its middle
        mid = 0.5 * (z0 + z1)
        k = int(np.argmin(np.abs(z - mid)))
        z0 = z1 = float(z[k])
    snr = slab_snr(z, prof, z0, z1).to_dict()
    snr.update(z0_mm=float(slab[0]), z1_mm=float(slab[1]), slab=source)
    return {"depth_profile": {"z_mm": z.tolist(), "mean": prof.tolist()}, "snr": snr}
