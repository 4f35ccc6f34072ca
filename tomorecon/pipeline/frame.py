"""Reconstruction of one frame: camera images and a rig back to a volume, no ground truth.

The reduced path of :mod:`tomorecon.pipeline.case` without the scoring: the
active voxels and rays straight from the images
(:func:`tomorecon.projection.find_active_set`, the paper's Proposition 2.2 read
off the zero pixels), the weights only for them, stored or computed on the fly
(:func:`tomorecon.projection.reduced_projector`), and one :func:`~tomorecon.solvers.solve`.
Synthetic cases (:func:`tomorecon.pipeline.case.reconstruct_case`) and recorded
series (:func:`tomorecon.pipeline.series.reconstruct_series`) both come here,
so a frame read from TIFF files and the same frame rendered in memory give the
same volume.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from tomorecon.camera.rig import CameraRig
from tomorecon.core import progress
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory
from tomorecon.geometry.volume import VoxelGrid
from tomorecon.projection.active import ActiveSet, find_active_set
from tomorecon.projection.footprints import ProjectorChoice, reduced_projector
from tomorecon.solvers import METHODS, SolveResult, solve

__all__ = ["FrameReconstruction", "reconstruct_images"]

#: Working memory of an iterative solve on the reduced path, per active voxel and per
#: active ray (the solution, its start, the back projection and the update's
#: temporaries in float64; the forward products, ratios and per-part buffers).
RED_PER_VOXEL = 48
RED_PER_RAY = 8 * 12

@dataclass(frozen=True, eq=False, repr=False)
class FrameReconstruction(CompactRepr):
    """One frame's reconstructed volume, with the reduced system that gave it.

    Attributes
    ----------
    volume : ndarray, shape grid.shape
        Reconstructed intensity (counts), zero outside the active voxels.
    result : SolveResult
    active : ActiveSet
    projector : ProjectorChoice
    system : Projector
        The reduced projector (rows: active pixels, columns: active voxels).
    zero_threshold : float
        Pixels at or below it measured zero.
    timings : dict
        Seconds of the stages (``active_set``, ``weights``, ``solve``, ``volume``).
    """

    volume: np.ndarray
    result: SolveResult
    active: ActiveSet | None
    projector: ProjectorChoice | None
    system: object
    zero_threshold: float
    timings: dict
    particles: object = None  # IPRResult, for method "ipr" (no active set, no weights)

    @property
    def seconds(self) -> float:
        return float(sum(self.timings.values()))

    def _repr_items(self) -> list[tuple[str, str]]:
        size = (f"{self.particles.n_particles:,} particles" if self.active is None
                else f"{self.active.m_red:,}x{self.active.n_red:,}")
        return [("volume", shape_text(self.volume.shape)),
                ("method", short_value(self.result.method)),
                ("status", short_value(self.result.status)),
                ("reduced" if self.active is not None else "found", size),
                ("seconds", short_value(self.seconds))]

    def to_dict(self) -> dict:
        """What a store records of the frame (JSON-ready)."""
        res = self.result
        if self.active is None:  # IPR: particles, no reduced system
            return {"method": res.method, "status": res.status.value, "message": res.message,
                    "n_iter": res.n_iter, "n_particles": int(self.particles.n_particles),
                    "zero_threshold": self.zero_threshold, "timings": dict(self.timings)}
        return {"method": res.method, "status": res.status.value, "message": res.message,
                "n_iter": res.n_iter, "m_red": int(self.active.m_red),
                "n_red": int(self.active.n_red), "n_rows_full": int(self.active.n_rows_full),
                "n_region": int(self.active.n_region), "zero_threshold": self.zero_threshold,
                "projector": self.projector.to_dict(),
                "dark_rays": int(res.info.get("dark_rays", 0)),
                "timings": dict(self.timings)}


def reconstruct_images(images, rig: CameraRig, grid: VoxelGrid, *, method: str = "smart",
                       zero_threshold: float = 0.0, footprint: str = "box",
                       projector: str = "auto", max_memory: int | None = None,
                       extra_bytes: float = 0.0, **options) -> FrameReconstruction:
    """Reconstruct one frame's volume from preprocessed camera images.

    Parameters
    ----------
    images : sequence of ndarray
        One image per camera of ``rig``, in its order, counts above the
        background (preprocessed: :mod:`tomorecon.preprocess`), shape ``cam.shape``.
    rig : CameraRig
    grid : VoxelGrid
    method : {"smart", "mart", "l1", "lp"}
        LP and l1 need the reduced system stored and small: for synthetic cases
        and comparisons rather than lab frames.
    zero_threshold : float
        Pixels at or below it measure zero: their lines of sight are empty
        (Proposition 2.2), which is what makes the system small.
    footprint : {"box", "gaussian"}
    projector : {"auto", "stored", "onthefly"}
        The reduced system's weights: stored as a matrix, computed from the
        footprints in every sweep, or stored when they fit in ``max_memory``.
    max_memory : int, optional
        Bytes the reconstruction may take (default the machine's memory);
        every stage estimates its memory first and refuses above it.
    extra_bytes : float
        Memory the caller holds beside the reconstruction (counted against
        ``max_memory``).
    **options
        Passed to :func:`tomorecon.solvers.solve` (``n_sweeps``, ``relaxation``, ...).

    Returns
    -------
    FrameReconstruction

    Raises
    ------
    TomoreconError
        For a bad method or projector, images that do not fit the rig, a camera
        that sees none of the volume, or an estimate above ``max_memory``.
    """
    if method not in METHODS:
        raise TomoreconError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "ipr":
        return ipr_frame(images, rig, grid, zero_threshold=zero_threshold,
                         max_memory=max_memory, **options)
    if projector not in ("auto", "stored", "onthefly"):
        raise TomoreconError(f"projector must be one of auto, stored, onthefly, got "
                             f"{projector!r}")
    timings: dict = {}
    t = time.perf_counter()
    active = find_active_set(rig, grid, images, zero_threshold, footprint=footprint,
                             max_memory=max_memory)
    timings["active_set"] = time.perf_counter() - t
    t = time.perf_counter()
    working = (float(RED_PER_VOXEL) * active.n_red + float(RED_PER_RAY) * active.m_red
               + 4.0 * grid.n_voxels + float(extra_bytes))
    system, choice = reduced_projector(active, projector, working_bytes=working,
                                       max_memory=max_memory)
    timings["weights"] = time.perf_counter() - t
    t = time.perf_counter()
    with progress.task(f"{method} reconstruction", total=None):
        res = solve(system, active.b, method, reduce=False, **options)
    # rays that measured light although every voxel they see is proven empty (noise
    # above the zero threshold): what the full path's solver reports as dark rays
    dark = int(np.count_nonzero(system.forward(np.ones(system.n_cells)) == 0))
    message = res.message + (f"; {dark} ray(s) above zero_tol cross only cells proven "
                             f"empty (noise), left unexplained" if dark else "")
    res = dataclasses.replace(res, info={**res.info, "dark_rays": dark}, message=message)
    timings["solve"] = time.perf_counter() - t
    t = time.perf_counter()
    vol = system.volume(res.x)
    timings["volume"] = time.perf_counter() - t
    return FrameReconstruction(vol, res, active, choice, system, float(zero_threshold), timings)


def rig_sigmas(rig: CameraRig) -> list[float] | None:
    """Each camera's particle image width (px) from the rig's PSFs, or None without them."""
    psfs = getattr(rig, "psfs", None)
    if not psfs or any(p is None for p in psfs):
        return None
    return [float(np.median(p.sigma_px)) for p in psfs]


def ipr_frame(images, rig: CameraRig, grid: VoxelGrid, *, sigma_px=None,
              zero_threshold: float = 0.0, max_memory: int | None = None,
              **options) -> FrameReconstruction:
    """One frame by Iterative Particle Reconstruction, its particles drawn into ``grid``.

    The particles (:func:`tomorecon.camera.ipr.ipr`) are drawn as voxel-integrated
    Gaussians of the particle image width at the volume (as the synthetic true
    volumes are), so that a volume store, Q and the PIV take them like any
    reconstruction. ``sigma_px`` is the particle image width, px (one, or one per
    camera); by default the rig's PSFs (``tomorecon psf``).

    Raises
    ------
    TomoreconError
        Naming ``sigma_px`` when neither it nor the rig's PSFs give the width.
    """
    from tomorecon.camera.ipr import ipr
    from tomorecon.solvers.result import SolveStatus
    from tomorecon.synthesis.case import true_volume, world_pixel_size

    if sigma_px is None:
        sigma_px = rig_sigmas(rig)
        if sigma_px is None:
            raise TomoreconError("sigma_px: IPR needs each camera's particle image width: a "
                                 "rig with PSFs (tomorecon psf) or sigma_px")
    t0 = time.perf_counter()
    parts = ipr(list(images), rig, grid, sigma_px=sigma_px, max_memory=max_memory, **options)
    t1 = time.perf_counter()
    check_memory(8.0 * grid.n_voxels, f"drawing {parts.n_particles:,} IPR particles into "
                                      f"{grid.n_voxels:,} voxels", max_memory)
    sigma_mm = float(np.mean(sigma_px)) * world_pixel_size(rig, grid.center)
    vol = true_volume(grid, parts.positions, parts.intensities, sigma_mm,
                      progress_name="IPR particles")
    residual = float(np.sqrt(sum(float(np.sum(r * r)) for r in parts.residual_images)))
    last = parts.history[-1] if parts.history else None
    message = (f"{parts.n_particles:,} particles after {len(parts.history)} outer iterations"
               + ("" if last is None else f" (last: {last.added} added, {last.removed} "
                                          f"removed)"))
    res = SolveResult(parts.intensities, SolveStatus.COMPLETED, message, "ipr",
                      len(parts.history), residual, t1 - t0, info={"ipr": parts.to_dict()})
    timings = {"solve": t1 - t0, "volume": time.perf_counter() - t1}
    return FrameReconstruction(vol, res, None, None, None, float(zero_threshold), timings,
                               parts)
