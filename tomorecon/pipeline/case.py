"""Reconstruction of camera data: a synthetic case's images back to its volume.

Two paths lead from the images to the volume:

* the **reduced path** (``projector="stored" | "onthefly" | "auto"``, the
  default): the active voxels and rays straight from the images
  (:func:`tomorecon.projection.find_active_set`), then weights only for them,
  stored or computed on the fly (:func:`tomorecon.projection.reduced_projector`).
  Memory follows the active set, not the grid: this is the lab-scale path.
* the **full path** (``projector="full"``, or a ``system`` given): the whole
  weight matrix (:func:`tomorecon.projection.weight_matrix`), reduced by
  :func:`tomorecon.projection.reduce_system` inside the solver. It is the
  reference the reduced path is tested against, and what the Monte-Carlo
  seeding thresholds need.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from tomorecon.camera.rig import CameraRig
from tomorecon.core import progress
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_count
from tomorecon.core.threads import using_threads
from tomorecon.metrics.depth import depth_summary
from tomorecon.metrics.peaks import ParticleMatch, detect_peaks, match_particles
from tomorecon.metrics.quality import fixed_order_dot, reconstruction_quality
from tomorecon.pipeline.frame import reconstruct_images
from tomorecon.preprocess.background import preprocess
from tomorecon.projection.active import ActiveSet
from tomorecon.projection.footprints import ProjectorChoice
from tomorecon.projection.weights import ImagingSystem, weight_matrix, weight_matrix_memory
from tomorecon.solvers import SolveResult, solve
from tomorecon.synthesis.case import CaseConfig, SyntheticExperiment, run_case
from tomorecon.theory.verdicts import SeedingVerdict, ghost_estimate, seeding_verdict


@dataclass(frozen=True, eq=False, repr=False)
class CaseReconstruction(CompactRepr):
    """A reconstructed case frame, scored against its true volume."""

    experiment: SyntheticExperiment
    system: object  # ImagingSystem (full path) or the reduced projector (reduced path)
    result: SolveResult
    volume: np.ndarray
    quality: float
    zero_threshold: float
    seconds: float
    weight_seconds: float
    match: ParticleMatch | None = None
    detected: np.ndarray | None = None  # peak positions, mm
    seeding: SeedingVerdict | None = None
    ghost_estimate: float | None = None
    active: ActiveSet | None = None
    projector: ProjectorChoice | None = None
    timings: dict | None = None
    seeding_note: str | None = None

    @property
    def path(self) -> str:
        """``"reduced"`` (active set from the images), ``"full"`` (whole weight matrix) or
        ``"particles"`` (IPR: no weights at all)."""
        if self.result.method == "ipr":
            return "particles"
        return "reduced" if self.active is not None else "full"

    @property
    def m_red(self) -> int | None:
        if self.active is not None:
            return self.active.m_red
        return None if self.result.reduced is None else self.result.reduced.m_red

    @property
    def n_red(self) -> int | None:
        if self.active is not None:
            return self.active.n_red
        return None if self.result.reduced is None else self.result.reduced.n_red

    @property
    def full_shape(self) -> tuple[int, int]:
        """``(m, n)`` of the full system: its rows (pixels) and columns (voxels)."""
        if self.active is not None:
            return (self.active.n_rows_full, self.active.n_region)
        if self.system is None:  # IPR: the pixels of the cameras and the voxels of the grid
            exp = self.experiment
            return (sum(cam.n_pixels for cam in exp.rig), exp.grid.n_voxels)
        return (self.system.n_rays, self.system.n_cells)

    def _repr_items(self) -> list[tuple[str, str]]:
        res, m = self.result, self.match
        items = [("case", short_value(self.experiment.case.name, 24)),
                 ("method", short_value(res.method)), ("status", short_value(res.status)),
                 ("quality", short_value(self.quality)),
                 ("particles", short_value(self.experiment.particles[0].n))]
        if m is not None:
            items += [("n_ghosts", short_value(m.n_ghosts)), ("n_missed", short_value(m.n_missed))]
        if self.m_red is not None:
            mf, nf = self.full_shape
            items.append(("reduced", f"{self.m_red:,}x{self.n_red:,} of {mf:,}x{nf:,}"))
        if self.seeding is not None:
            items.append(("seeding", short_value(self.seeding.prediction, 40)))
        return [*items, ("seconds", short_value(self.seconds))]

    def depth(self) -> dict:
        """The depth profile and slab SNR of the reconstruction, JSON-ready.

        See :func:`tomorecon.metrics.depth_summary`.
        The slab is the case's declared light sheet (``[illumination]``), or
        the one detected from the profile when the case declares none.
        """
        g = self.experiment.grid
        return depth_summary(self.volume, (g.origin, g.voxel_size),
                             self.experiment.case.light_sheet)

    def verdict(self):
        """The ground truth and the Monte-Carlo verdict, reconciled into one voice.

        See :func:`tomorecon.theory.evidence.reconcile`: the ground truth
        (Q >= 0.75 and at most 0.2 ghosts per particle) is believed over the
        thresholds when they disagree.
        """
        from tomorecon.theory.evidence import ground_truth_finding, reconcile, threshold_finding

        findings = []
        if self.match is not None:
            findings.append(ground_truth_finding(self.quality, self.match.n_ghosts,
                                                 self.match.n_missed, self.match.n_true))
        if self.seeding is not None:
            findings.append(threshold_finding(self.seeding))
        return reconcile(findings)

    def to_dict(self) -> dict:
        exp = self.experiment
        mf, nf = self.full_shape
        return {**self.depth(), "verdict": self.verdict().to_dict(),
            "case": exp.case.name, "method": self.result.method,
            "particles": int(exp.particles[0].n),
            "particles_lit": int(np.count_nonzero(exp.particles[0].intensities > 0)),
            "n_cameras": len(exp.rig),
            "grid_shape": list(exp.grid.shape), "voxel_size_mm": exp.grid.voxel_size,
            "path": self.path,
            "n_rays": mf, "n_cells": nf,
            "nnz": self.system.nnz if self.active is None and self.system is not None
            else None,
            "m_red": self.m_red, "n_red": self.n_red,
            "nnz_reduced": (self.projector.nnz if self.projector is not None else
                            None if self.result.reduced is None
                            else int(self.result.reduced.projector.as_matrix().nnz)),
            "projector": None if self.projector is None else self.projector.to_dict(),
            "ppp": exp.ppp, "source_density": exp.source_density,
            "quality": self.quality, "exact": None, "unique": None,
            "n_ghosts": None if self.match is None else self.match.n_ghosts,
            "n_missed": None if self.match is None else self.match.n_missed,
            "particles_found": None if self.match is None else self.match.to_dict(),
            "seeding": None if self.seeding is None else self.seeding.to_dict(),
            "seeding_note": self.seeding_note,
            "ghost_estimate_per_particle": self.ghost_estimate,
            "status": self.result.status.value, "message": self.result.message,
            "n_iter": self.result.n_iter, "zero_threshold": self.zero_threshold,
            "weight_seconds": self.weight_seconds, "solve_seconds": self.result.seconds,
            "seconds": self.seconds, "timings": self.timings,
            "rig_provenance": dict(exp.rig.provenance),
            "calibration_disparity_px": exp.calibration_disparity,
            "calibration_shift_mm": exp.calibration_shift_mm,
        }


# Working memory of the reduction and an iterative solve beside the weight matrix,
# per nonzero of W: measured with tracemalloc 60-63 bytes (SMART on tiny, inline3,
# benchmark4); HiGHS (lp) allocates outside Python's view and is not counted.
_SOLVE_PER_NNZ = 72


PROJECTORS = ("auto", "stored", "onthefly", "full")
#: The full weight matrix is built for the seeding thresholds only up to this size.
_THRESHOLD_MATRIX_BYTES = 2 << 30


def reconstruct_case(case: CaseConfig, method: str | None = None, *, frame: int = 0,
                     experiment: SyntheticExperiment | None = None, thresholds: bool = True,
                     system: ImagingSystem | None = None, projector: str = "auto",
                     threads: int | None = None,
                     peak_threshold: float = 0.2, match_radius_voxels: float = 2.0,
                     max_memory: int | None = None, rig: CameraRig | None = None,
                     **options) -> CaseReconstruction:
    """Render a case (or take its experiment), reconstruct one frame, score it.

    The images are background-subtracted and clipped at zero; pixels at or
    below ``zero_threshold`` counts (default: 3 read-noise standard deviations)
    count as zero measurements in the reduction.

    Parameters
    ----------
    projector : {"auto", "stored", "onthefly", "full"}
        The reduced path's projector (see the module docstring): ``"stored"``
        keeps the reduced matrix (float32 weights, int32 indices),
        ``"onthefly"`` computes weights from the footprints, ``"auto"`` stores
        it when it fits in the memory budget. ``"full"`` builds the whole
        weight matrix first (the reference path). Giving ``system`` (a weight
        matrix, :class:`~tomorecon.projection.ImagingSystem`) implies ``"full"``
        and reuses it; a reduced projector from an earlier call is not reused,
        since it belongs to that frame's images.
    threads : int, optional
        Threads of the compiled kernels (default: every core).
    rig : CameraRig, optional
        Reconstruct with this rig instead of the case's (a calibration read
        from a file: ``tomorecon calibrate`` or ``tomorecon selfcal``); the
        images are still the case's, rendered by its true rig
        (:meth:`~tomorecon.synthesis.case.SyntheticExperiment.with_rig`).

    Ghosts: peaks of the reconstruction above ``peak_threshold`` times a
    typical particle's peak (:func:`particle_peaks`) are matched to the true
    particles within ``match_radius_voxels``.
    With ``thresholds``, Monte-Carlo critical sparsities of the full weight
    matrix (a few trials on a coarse grid of k, zero tolerance scaled to one
    particle) place the seeding, beside the usual rough ghost-count estimate
    of the tomographic PIV literature
    (:func:`tomorecon.theory.verdicts.ghost_estimate`, cf. Elsinga et al.
    (2006, 2011)); they need the full matrix, which is built for them only up
    to 2 GiB (beyond, ``seeding_note`` says why there is no verdict).

    Every stage estimates its memory first and refuses above ``max_memory``
    bytes (default: the machine's memory).
    """
    if projector not in PROJECTORS:
        raise TomoreconError(f"projector must be one of {', '.join(PROJECTORS)}, got "
                             f"{projector!r}")
    if not isinstance(system, ImagingSystem):
        system = None
    if rig is not None:
        if experiment is None:
            experiment = run_case(case, max_memory=max_memory)
        experiment = experiment.with_rig(rig)
    with using_threads(threads):
        return _reconstruct_case(case, method, frame, experiment, thresholds, system,
                                 "full" if isinstance(system, ImagingSystem) else projector,
                                 peak_threshold, match_radius_voxels, max_memory, options)


def _reconstruct_case(case, method, frame, experiment, thresholds, system, projector,
                      peak_threshold, match_radius_voxels, max_memory, options):
    t0 = time.perf_counter()
    timings: dict = {}
    if experiment is None:
        exp = run_case(case, max_memory=max_memory)
        timings["synthesis"] = time.perf_counter() - t0
    else:
        exp = experiment
    rc = case.reconstruction
    method = method or rc.method
    zt = case.zero_threshold
    imgs = preprocess([r.image for r in exp.images[frame]], case.imaging.background)
    opts = dict(options)
    if method in ("mart", "smart"):
        opts.setdefault("n_sweeps", rc.n_sweeps)
        opts.setdefault("relaxation", rc.relaxation)
    g = exp.grid
    active = choice = None
    t = time.perf_counter()
    if method == "ipr":  # particle space: no weights, no voxels until the particles are drawn
        res, vol, particles = _reconstruct_ipr(case, exp, imgs, max_memory, opts)
        timings["solve"] = time.perf_counter() - t
        t = time.perf_counter()
        q = reconstruction_quality(vol, exp.volumes[frame])
        weight_seconds = 0.0
    elif projector == "full":
        if system is None:
            system = weight_matrix(exp.rig, g, footprint=rc.footprint, max_memory=max_memory)
        timings["weights"] = time.perf_counter() - t
        check_memory(float(_SOLVE_PER_NNZ) * system.nnz + 64.0 * g.n_voxels,
                     f"reconstructing case {case.name!r} with {method}", max_memory,
                     detail=f"{format_count(system.nnz)} weights")
        t = time.perf_counter()
        with progress.task(f"{method} reconstruction", total=None):
            res = solve(system, system.measurements(imgs), method, zero_tol=zt, **opts)
        timings["solve"] = time.perf_counter() - t
        t = time.perf_counter()
        vol = system.volume(res.x)
        q = reconstruction_quality(vol, exp.volumes[frame])
        weight_seconds = system.build_seconds
    else:
        frame_rec = reconstruct_images(imgs, exp.rig, g, method=method, zero_threshold=zt,
                                       footprint=rc.footprint, projector=projector,
                                       max_memory=max_memory, **opts)
        res, active, choice = frame_rec.result, frame_rec.active, frame_rec.projector
        system, vol = frame_rec.system, frame_rec.volume
        ft = frame_rec.timings
        timings.update(active_set=ft["active_set"], weights=ft["weights"], solve=ft["solve"])
        weight_seconds = ft["weights"]
        t = time.perf_counter() - ft["volume"]
        q = sparse_quality(res.x, active.cols, exp.volumes[frame])
    # a light sheet leaves the particles outside it dark: only the lit ones are in the
    # images, to be found (all of them without a sheet)
    truth = exp.particles[frame]
    lit = truth.positions if case.illumination is None else \
        truth.positions[truth.intensities > 0]
    if method == "ipr":  # the particles themselves, not peaks of a volume drawn from them
        pos, heights = particles.positions, particles.intensities
    else:
        pos, heights = particle_peaks(vol, g, len(lit), peak_threshold)
    match = match_particles(pos, lit,
                            match_radius_voxels * g.voxel_size, heights)
    timings["scoring"] = time.perf_counter() - t
    n_p = len(lit)
    estimate = ghost_estimate(float(np.mean(exp.ppp)), case.imaging.diameter_px, len(exp.rig),
                              g.shape[2])
    verdict, note = None, None
    if thresholds and n_p > 0:
        full = system if isinstance(system, ImagingSystem) else None
        if full is None:
            _, nbytes = weight_matrix_memory(exp.rig, g, footprint=rc.footprint)
            if nbytes <= _THRESHOLD_MATRIX_BYTES:
                full = weight_matrix(exp.rig, g, footprint=rc.footprint, max_memory=max_memory)
            else:
                note = (f"no seeding verdict: the Monte-Carlo thresholds need the full weight "
                        f"matrix, about {nbytes / 2**30:.1f} GiB to build (limit 2 GiB)")
        if full is not None:
            from tomorecon.theory.critical import critical_sparsities

            t = time.perf_counter()
            mean_i = float(np.mean(truth.intensities[truth.intensities > 0]
                                   if case.illumination is not None
                                   else truth.intensities)) or 1.0
            k_grid = np.unique(np.round(np.geomspace(max(1, n_p / 16), 16 * n_p,
                                                     12)).astype(int))
            crit = critical_sparsities(full, "mc", n_trials=2, rng=case.seed, tol=zt / mean_i,
                                       k_grid=k_grid, max_memory=max_memory)
            verdict = seeding_verdict(crit, n_p, perturbed=True,
                                      extra=f"rough ghost estimate {estimate:.2g} per particle")
            timings["thresholds"] = time.perf_counter() - t
    return CaseReconstruction(exp, system, res, vol, q, zt, time.perf_counter() - t0,
                              weight_seconds, match, pos, verdict, estimate, active, choice,
                              timings, note)


#: Local maxima below this fraction of the volume's maximum are never particle candidates.
_PEAK_FLOOR = 0.01


def particle_peaks(volume: np.ndarray, grid, n_particles: int, fraction: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Peaks above ``fraction`` of a typical particle's peak: positions (mm) and heights.

    The typical peak is the median height of the ``n_particles`` brightest
    local maxima (all of them when there are fewer). A threshold relative to
    the volume's maximum instead would follow its brightest voxel: at dense
    seedings two particles overlapping double it, and a varying share of
    ordinary particles falls below the bar (on benchmark4 at 0.05 ppp the
    missed fraction then ranged from 0.09 to 0.38 over three seedings of equal
    Q). Maxima under 1 % of the maximum are never candidates.
    """
    top = float(volume.max()) if volume.size else 0.0
    pos, h = detect_peaks_in_slabs(volume, origin=grid.origin, voxel_size=grid.voxel_size,
                                   threshold=_PEAK_FLOOR * top)
    if not h.size:
        return pos, h
    n = max(1, min(int(n_particles), h.size))
    typical = float(np.median(np.partition(h, h.size - n)[h.size - n:]))
    keep = h > fraction * typical
    return pos[keep], h[keep]


def _reconstruct_ipr(case, exp, imgs, max_memory, options):
    """Iterative Particle Reconstruction of preprocessed images: result, volume, particles.

    :func:`tomorecon.pipeline.frame.ipr_frame` with the particle image width of
    the rig's PSFs where it has them, else the case's ``d_tau = 4 sigma``.
    """
    from tomorecon.pipeline.frame import ipr_frame, rig_sigmas

    sigma = rig_sigmas(exp.rig) or case.imaging.diameter_px / 4.0
    rec = ipr_frame(imgs, exp.rig, exp.grid, sigma_px=sigma, max_memory=max_memory,
                    **options)
    return rec.result, rec.volume, rec.particles


def sparse_quality(x_red: np.ndarray, cols: np.ndarray, truth: np.ndarray) -> float:
    """Quality Q of a reconstruction that is ``x_red`` on the voxels ``cols`` and 0 elsewhere.

    The same Q as :func:`tomorecon.metrics.reconstruction_quality` on the full
    volumes, without building them: the cross and own sums of the
    reconstruction only visit its voxels.
    """
    t = np.asarray(truth).reshape(-1)
    x = np.asarray(x_red, dtype=np.float64)
    tc = t[cols].astype(np.float64)
    # fixed-order sums, not BLAS: Q must not depend on the thread count of the process
    cross = fixed_order_dot(x, tc)
    e1 = fixed_order_dot(x, x)
    e0 = fixed_order_dot(t, t)
    if e1 == 0.0 and e0 == 0.0:
        return 1.0
    if e1 == 0.0 or e0 == 0.0:
        return 0.0
    return cross / np.sqrt(e1 * e0)


#: Volumes larger than this are searched for peaks slab by slab.
_PEAK_SLAB_VOXELS = 1 << 24


def detect_peaks_in_slabs(volume: np.ndarray, *, origin, voxel_size: float,
                          threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tomorecon.metrics.detect_peaks`, slab by slab along x for large volumes.

    Every slab is searched with a one-plane halo on each side, and keeps the
    peaks on its own planes: the same peaks as one search of the whole volume
    (a plateau of equal maxima across a slab boundary, which needs exactly equal
    values in neighbouring voxels, could be reported once per slab), with
    temporaries bounded by the slab.
    """
    nx, ny, nz = volume.shape
    plane = ny * nz
    if volume.size <= _PEAK_SLAB_VOXELS or nx < 3:
        return detect_peaks(volume, origin=origin, voxel_size=voxel_size, threshold=threshold)
    planes = max(1, _PEAK_SLAB_VOXELS // plane)
    origin = np.asarray(origin, dtype=np.float64)
    pos_parts, h_parts = [], []
    with progress.task("peaks", total=nx, unit="plane") as bar:
        for x0 in range(0, nx, planes):
            x1 = min(nx, x0 + planes)
            lo, hi = max(0, x0 - 1), min(nx, x1 + 1)
            o = origin + np.array([lo * voxel_size, 0.0, 0.0])
            pos, h, idx = detect_peaks(volume[lo:hi], origin=o, voxel_size=voxel_size,
                                       threshold=threshold, return_index=True)
            ix = idx[:, 0] + lo
            own = (ix >= x0) & (ix < x1)  # a voxel of the slab's own planes saw all its
            pos_parts.append(pos[own])  # neighbours (through the halo): as in one search
            h_parts.append(h[own])
            bar.advance(x1 - x0)
    return np.concatenate(pos_parts), np.concatenate(h_parts)
