"""A synthetic case as a series of frames, rendered one frame at a time.

:class:`CaseFrames` is the :class:`~tomorecon.core.protocols.FrameSource` of a
synthetic case: frame ``k`` is the case's particle field advected ``k`` time
steps by its flow, imaged by its true rig. Frames 0 and 1 are bit for bit the
two frames :func:`~tomorecon.synthesis.case.run_case` renders, so a time
series of a case starts where the two-frame experiment does.
"""

from __future__ import annotations

import numpy as np

from tomorecon.camera.rig import CameraRig
from tomorecon.core.checks import check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_count
from tomorecon.geometry.volume import VoxelGrid
from tomorecon.synthesis.case import (
    _PARTICLE_BYTES,
    CaseConfig,
    _check_visibility,
    _n_particles,
    _region_test,
    true_volume,
    used_rig,
    world_pixel_size,
)
from tomorecon.synthesis.flows import advect, make_flow
from tomorecon.synthesis.particles import Particles, seed_particles
from tomorecon.synthesis.render import render_images, render_memory

__all__ = ["CaseFrames"]

# Advected frames kept besides frame 0: reading frames in order (k, k + 1, ...) then
# costs one advection a frame, and the cache stays a few particle sets however long
# the series (all of them would be n_frames x 24 bytes a particle).
_KEPT_FRAMES = 2


class CaseFrames(CompactRepr):
    """The frames of a synthetic case, each rendered only when read.

    Parameters
    ----------
    case : CaseConfig
    n_frames : int, default 2
        Frames ``0 .. n_frames - 1``, a time step ``case.flow.dt`` apart; >= 1.
    max_memory : int, optional
        Bytes rendering one frame may take, checked at construction and by
        every rendering; default the machine's memory.

    Attributes
    ----------
    camera_names, image_shapes, frames, bit_depth
        As the :class:`~tomorecon.core.protocols.FrameSource` protocol says,
        from the case's true rig and ``case.imaging.bit_depth``.
    rig : CameraRig
        The true rig, which renders the images.
    used_rig : CameraRig
        The rig a reconstruction uses: the true rig with the case's
        ``calibration_error`` (:func:`~tomorecon.synthesis.case.used_rig`).
    grid : VoxelGrid

    Raises
    ------
    TomoreconError
        For ``n_frames`` < 1, a camera that sees none of the volume, or one
        frame needing more than ``max_memory``.

    Notes
    -----
    Frame 0's particles are seeded as :func:`run_case` seeds them (the first
    child of ``SeedSequence(case.seed)``); frame ``k`` is frame ``k - 1``
    advected over ``dt`` from ``t = (k - 1) dt`` with ``case.flow.n_steps`` RK4
    steps, so frame 1 is ``run_case``'s second particle set. Frame ``k`` is
    rendered with ``default_rng(SeedSequence(case.seed, spawn_key=(k + 1,)))``,
    the stream ``run_case`` renders frames 0 and 1 with (its second and third
    children). A frame is thus the same however, wherever and in whatever
    order it is read. Reaching frame ``k`` costs ``k`` advections from frame 0,
    fewer from a frame read recently (a few are kept, not pickled).

    Unlike :func:`run_case`, reading a frame does not check that every camera
    records a particle image above the zero threshold.
    """

    def __init__(self, case: CaseConfig, n_frames: int = 2, *, max_memory: int | None = None):
        if not isinstance(case, CaseConfig):
            raise TypeError(f"case must be a CaseConfig, got {type(case).__name__}")
        self._case = case
        self._n_frames = check_int("n_frames", n_frames, minimum=1)
        self._max_memory = max_memory
        self._grid = case.volume.build()
        self._rig = case.rig.build(self._grid.center)  # the true rig: it renders the images
        n = _n_particles(case, self._rig)
        im = case.imaging
        images = sum((8.0 + (1.0 if im.bit_depth == 8 else 2.0) + 4.0) * cam.n_pixels
                     for cam in self._rig)  # the rendered images and their float32 copies
        need = (_PARTICLE_BYTES * n + images
                + render_memory(self._rig, n, im.diameter_px, im.bit_depth))
        check_memory(need, f"rendering case {case.name!r} frame by frame", max_memory,
                     detail=f"{len(self._rig)} cameras, {format_count(n)} particles")
        _check_visibility(self._rig, self._grid)
        self._cache: dict[int, np.ndarray] = {}
        self._intensities: np.ndarray | None = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        # the particle sets are recomputed where they are needed, identically
        state["_cache"], state["_intensities"] = {}, None
        return state

    # --- the FrameSource protocol ---

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(cam.name for cam in self._rig)

    @property
    def image_shapes(self) -> tuple[tuple[int, int], ...]:
        return tuple(tuple(cam.shape) for cam in self._rig)

    @property
    def frames(self) -> tuple[int, ...]:
        return tuple(range(self._n_frames))

    @property
    def bit_depth(self) -> int:
        return int(self._case.imaging.bit_depth)

    def __len__(self) -> int:
        return self._n_frames

    @property
    def case(self) -> CaseConfig:
        return self._case

    @property
    def rig(self) -> CameraRig:
        return self._rig

    @property
    def used_rig(self) -> CameraRig:
        return used_rig(self._case, self._rig)

    @property
    def grid(self) -> VoxelGrid:
        return self._grid

    def read(self, frame: int) -> list[np.ndarray]:
        """Every camera's image of one frame, float32 counts, rendered now.

        Raises
        ------
        TomoreconError
            For a frame not in :attr:`frames`.
        """
        p = self.particles(frame)
        im = self._case.imaging
        gen = np.random.default_rng(np.random.SeedSequence(self._case.seed,
                                                           spawn_key=(int(frame) + 1,)))
        rendered = render_images(self._rig, p, diameter_px=im.diameter_px,
                                 background=im.background, read_noise=im.read_noise,
                                 shot_noise=im.shot_noise, gain=im.gain,
                                 bit_depth=im.bit_depth, rng=gen, max_memory=self._max_memory,
                                 progress_name=f"rendering frame {int(frame)}")
        return [np.asarray(r.image, dtype=np.float32) for r in rendered]

    def describe(self) -> dict:
        """What the source is, for provenance (JSON-ready)."""
        return {"kind": "synthetic", "case": self._case.name, "seed": self._case.seed,
                "frames": self._n_frames}

    # --- ground truth ---

    def particles(self, frame: int) -> Particles:
        """The true particles of one frame: positions (mm) and intensities (counts).

        With the case's ``illumination``, the intensities are the seeded ones
        times the light sheet's profile at the frame's depths, as
        :func:`~tomorecon.synthesis.case.run_case` scales them.
        """
        k = self._check_frame(frame)
        positions = self._positions(k)
        return self._case.lit(Particles(positions, self._intensities))

    def true_volume(self, frame: int) -> np.ndarray:
        """The true voxel volume of one frame, as :func:`run_case` builds its two.

        See :func:`tomorecon.synthesis.case.true_volume`; shape ``grid.shape``.
        """
        p = self.particles(frame)
        sigma_mm = (self._case.imaging.diameter_px / 4.0
                    * world_pixel_size(self._rig, self._grid.center))
        return true_volume(self._grid, p.positions, p.intensities, sigma_mm,
                           progress_name=f"true volume frame {int(frame)}")

    def _check_frame(self, frame: int) -> int:
        if isinstance(frame, bool) or not isinstance(frame, int | np.integer) \
                or not 0 <= frame < self._n_frames:
            raise TomoreconError(f"frame: {frame!r} is not a frame of case "
                                 f"{self._case.name!r} (frames 0 to {self._n_frames - 1})")
        return int(frame)

    def _seed(self) -> np.ndarray:
        case, grid = self._case, self._grid
        gen = np.random.default_rng(np.random.SeedSequence(case.seed, spawn_key=(0,)))
        lo, hi = grid.bounds
        n_pixels = round(float(np.mean([cam.n_pixels for cam in self._rig])))
        sd = case.seeding
        p0 = seed_particles(lo, hi, count=sd.count, ppp=sd.ppp if sd.count is None else None,
                            n_pixels=n_pixels, contains=_region_test(grid), rng=gen,
                            intensity=sd.intensity, intensity_mean=sd.intensity_mean,
                            intensity_spread=sd.intensity_spread)
        self._intensities = p0.intensities
        return p0.positions

    def _positions(self, k: int) -> np.ndarray:
        if 0 not in self._cache:
            self._cache[0] = self._seed()
        start = max(j for j in self._cache if j <= k)
        x = self._cache[start]
        if start < k:
            fc = self._case.flow
            flow = make_flow(fc.kind, **fc.params)
            for j in range(start + 1, k + 1):
                x = advect(x, flow, fc.dt, n_steps=fc.n_steps, t0=(j - 1) * fc.dt)
            x.flags.writeable = False
            self._cache[k] = x
            for j in [j for j in self._cache if j != 0][:-_KEPT_FRAMES]:  # oldest first
                del self._cache[j]
        return x

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("case", short_value(self._case.name, 24)),
                ("frames", short_value(self._n_frames)),
                ("cameras", str(len(self._rig))),
                ("bit_depth", str(self.bit_depth))]
