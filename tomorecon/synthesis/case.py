"""A whole synthetic experiment: rig, volume, seeding, images, flow, ground truth.

The configuration is one frozen dataclass per section, in internal units (mm,
seconds, degrees, pixels, counts); :mod:`tomorecon.io.cases` reads it from a
TOML case file with units. :func:`run_case` turns it into numbers (never
files): two particle sets a time step apart, their camera images, and the true
voxel volumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy.special import erf

from tomorecon.camera.rig import CameraRig, circular_rig, inline_rig
from tomorecon.core import progress
from tomorecon.core.checks import RNGLike
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_count
from tomorecon.geometry.volume import VoxelGrid, cylinder_region, load_region
from tomorecon.solvers.config import ReconstructionConfig


@dataclass(frozen=True, repr=False)
class RigConfig(CompactRepr):
    arrangement: str  # "cross" | "circular" | "inline"
    distance: float  # mm
    focal_length: float  # mm
    pixel_pitch: float  # mm
    image_size: tuple[int, int]  # px
    tilt: float = 30.0  # deg (cross, circular)
    n_cameras: int = 4  # circular
    angles: tuple[float, ...] = ()  # deg (inline)

    def _camera_count(self) -> int:
        return {"inline": len(self.angles), "cross": 4}.get(self.arrangement, self.n_cameras)

    @property
    def camera_count(self) -> int:
        """How many cameras the rig has (4 for a cross, one per angle inline)."""
        return self._camera_count()

    def _repr_items(self) -> list[tuple[str, str]]:
        items = [("arrangement", short_value(self.arrangement)),
                 ("cameras", short_value(self._camera_count())),
                 ("image_size", shape_text(self.image_size) + " px")]
        if self.arrangement == "inline":
            items.append(("angles", short_value(self.angles)))
        else:
            items.append(("tilt", short_value(self.tilt)))
        return items + [(n, short_value(getattr(self, n)))
                        for n in ("distance", "focal_length", "pixel_pitch")]

    def build(self, target: np.ndarray) -> CameraRig:
        common = {"distance": self.distance, "focal_length": self.focal_length,
                  "pixel_pitch": self.pixel_pitch, "image_size": self.image_size,
                  "target": target}
        if self.arrangement == "cross":
            return circular_rig(4, self.tilt, **common)
        if self.arrangement == "circular":
            return circular_rig(self.n_cameras, self.tilt, **common)
        if self.arrangement == "inline":
            return inline_rig(self.angles, **common)
        raise TomoreconError(f"rig.arrangement must be 'cross', 'circular' or 'inline', got "
                             f"{self.arrangement!r}")


@dataclass(frozen=True, repr=False)
class VolumeConfig(CompactRepr):
    center: tuple[float, float, float]  # mm
    size: tuple[float, float, float]  # mm
    voxel_size: float  # mm
    region: str = "box"  # "box" | "cylinder" | a mesh file
    radius: float | None = None  # mm, cylinder
    height: float | None = None  # mm, cylinder (along z)

    def build(self) -> VoxelGrid:
        c, s = np.asarray(self.center, float), np.asarray(self.size, float)
        lo, hi = c - s / 2, c + s / 2
        if self.region == "box":
            region = None
        elif self.region == "cylinder":
            r = self.radius if self.radius is not None else min(s[0], s[1]) / 2
            h = self.height if self.height is not None else s[2]
            region = cylinder_region(r, h, center=c)
        else:
            region = load_region(self.region)
        grid = VoxelGrid.from_bounds(lo, hi, self.voxel_size, region=region)
        return grid


@dataclass(frozen=True, repr=False)
class SeedingConfig(CompactRepr):
    ppp: float | None = 0.05
    count: int | None = None
    intensity: str = "constant"
    intensity_mean: float = 1000.0  # counts per particle image
    intensity_spread: float = 0.0


@dataclass(frozen=True, repr=False)
class ImagingConfig(CompactRepr):
    diameter_px: float = 3.0  # e^-2 particle image diameter d_tau = 4 sigma
    background: float = 0.0  # counts
    read_noise: float = 0.0  # counts
    shot_noise: bool = False
    gain: float = 1.0  # electrons per count
    bit_depth: int = 16


@dataclass(frozen=True, repr=False)
class FlowConfig(CompactRepr):
    kind: str = "uniform"
    dt: float = 1e-3  # s
    params: dict = field(default_factory=dict)  # internal units (mm, s, rad)
    n_steps: int = 4

    _repr_fields = ("kind", "params", "dt", "n_steps")


@dataclass(frozen=True, repr=False)
class IlluminationConfig(CompactRepr):
    """A light sheet: the slab of the volume the laser illuminates.

    Particles are seeded in the whole volume; a particle's image intensity
    (and its intensity in the true volume) is its seeded intensity times the
    sheet's profile at its depth ``z``, in every frame (a particle that leaves
    the sheet goes dark):

    * ``"tophat"``: 1 for ``|z - center_z| <= thickness / 2``, else 0;
    * ``"gaussian"``: ``exp(-4 ln 2 (z - center_z)^2 / thickness^2)``, so
      ``thickness`` is the full width at half maximum.

    Parameters
    ----------
    profile : {"tophat", "gaussian"}
    thickness : float
        Full width (top-hat) or FWHM (Gaussian), mm; > 0.
    center_z : float, optional
        The sheet's centre, mm; default the volume's centre z.
    """

    profile: str
    thickness: float
    center_z: float | None = None

    PROFILES: ClassVar[tuple[str, ...]] = ("tophat", "gaussian")

    def __post_init__(self) -> None:
        if self.profile not in self.PROFILES:
            raise TomoreconError(f"illumination.profile: must be tophat or gaussian, got "
                                 f"{self.profile!r}")
        t = self.thickness
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) \
                or not t > 0:
            raise TomoreconError(f"illumination.thickness: expected a positive length (mm), "
                                 f"got {t!r}")
        object.__setattr__(self, "thickness", float(t))
        c = self.center_z
        if c is not None:
            if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
                raise TomoreconError(f"illumination.center_z: expected a finite length (mm), "
                                     f"got {c!r}")
            object.__setattr__(self, "center_z", float(c))

    def center(self, volume_center_z: float) -> float:
        """The sheet's centre z, mm: ``center_z``, or the volume's centre when not given."""
        return float(volume_center_z) if self.center_z is None else self.center_z

    def slab(self, volume_center_z: float) -> tuple[float, float]:
        """``(z0, z1)``, mm: the top-hat's extent, or the Gaussian's half-maximum width."""
        c, h = self.center(volume_center_z), self.thickness / 2.0
        return (c - h, c + h)

    def weights(self, z: np.ndarray, volume_center_z: float) -> np.ndarray:
        """The profile at depths ``z`` (mm): factors in [0, 1] of the particles' intensities."""
        d = np.asarray(z, dtype=np.float64) - self.center(volume_center_z)
        if self.profile == "tophat":
            return (np.abs(d) <= self.thickness / 2.0).astype(np.float64)
        return np.exp(-4.0 * math.log(2.0) * d * d / (self.thickness * self.thickness))

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("profile", short_value(self.profile)),
                ("thickness", short_value(self.thickness)),
                ("center_z", short_value(self.center_z))]


@dataclass(frozen=True, repr=False)
class CalibrationErrorConfig(CompactRepr):
    """How the rig used for reconstruction differs from the rig that renders the images.

    The case's ``[rig]`` is the true rig: it renders the images. The rig the
    reconstruction uses is the true one with, per camera ``c``:

    * ``rotation_deg[c] = (a, b, g)``: a rotation of the camera about its own
      centre, about its own x, y and z axes (x along image columns, y along
      rows, z the optical axis), degrees, applied as ``R_x(a) R_y(b) R_z(g)``
      on the camera side (``R' = dR R``);
    * ``translation_mm[c]``: a displacement of the camera centre, world mm;
    * ``focal_pct[c]``: both focal lengths scaled by ``1 + focal_pct / 100``;
    * ``principal_point_px[c]``: a shift of the principal point, px.

    ``random`` (a dict of standard deviations ``rotation_deg``,
    ``translation_mm``, ``focal_pct``, ``principal_point_px`` and a ``seed``)
    draws every component from a normal distribution instead; it excludes the
    explicit lists. Empty tuples mean no error of that kind.
    """

    rotation_deg: tuple = ()
    translation_mm: tuple = ()
    focal_pct: tuple = ()
    principal_point_px: tuple = ()
    random: dict | None = None

    _KEYS: ClassVar[dict[str, int]] = {"rotation_deg": 3, "translation_mm": 3, "focal_pct": 1,
                                       "principal_point_px": 2}

    def __post_init__(self) -> None:
        for key, width in self._KEYS.items():
            rows = getattr(self, key)
            if not isinstance(rows, list | tuple):
                raise TomoreconError(f"calibration_error.{key}: expected a list, one entry per "
                                     f"camera, got {rows!r}")
            out = []
            for c, row in enumerate(rows):
                arr = np.asarray(row, dtype=np.float64).reshape(-1)
                if arr.shape != (width,) or not np.all(np.isfinite(arr)):
                    what = "a number" if width == 1 else f"{width} numbers"
                    raise TomoreconError(f"calibration_error.{key}[{c}]: expected {what}, got "
                                         f"{row!r}")
                out.append(float(arr[0]) if width == 1 else tuple(arr.tolist()))
            object.__setattr__(self, key, tuple(out))
        if self.random is not None:
            if any(getattr(self, k) for k in self._KEYS):
                raise TomoreconError("calibration_error.random: give either random or the "
                                     "per-camera lists, not both")
            allowed = {*self._KEYS, "seed"}
            extra = sorted(set(self.random) - allowed)
            if extra:
                raise TomoreconError(f"calibration_error.random.{extra[0]}: unknown key; "
                                     f"allowed: {', '.join(sorted(allowed))}")
            for k, v in self.random.items():
                if isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0 \
                        or not math.isfinite(v) or (k == "seed" and not isinstance(v, int)):
                    what = "an integer >= 0" if k == "seed" else "a number >= 0"
                    raise TomoreconError(f"calibration_error.random.{k}: expected {what}, "
                                         f"got {v!r}")

    def check_cameras(self, n_cameras: int) -> None:
        """Every per-camera list must have one entry per camera."""
        for key in self._KEYS:
            rows = getattr(self, key)
            if rows and len(rows) != n_cameras:
                raise TomoreconError(f"calibration_error.{key}: expected {n_cameras} entries "
                                     f"(one per camera), got {len(rows)}")

    def per_camera(self, n_cameras: int) -> dict[str, np.ndarray]:
        """The error of every camera: arrays ``(n_cameras, width)`` by key (drawn if random)."""
        self.check_cameras(n_cameras)
        if self.random is not None:
            gen = np.random.default_rng(int(self.random.get("seed", 0)))
            return {k: gen.normal(0.0, float(self.random.get(k, 0.0)), (n_cameras, w))
                    for k, w in self._KEYS.items()}
        return {k: (np.asarray(getattr(self, k), float).reshape(n_cameras, w)
                    if getattr(self, k) else np.zeros((n_cameras, w)))
                for k, w in self._KEYS.items()}

    def apply(self, rig: CameraRig) -> CameraRig:
        """The rig the reconstruction uses: ``rig`` (the true one) with this error."""
        from dataclasses import replace

        err = self.per_camera(len(rig))
        cams = []
        for c, cam in enumerate(rig):
            a, b, g = np.radians(err["rotation_deg"][c])
            dR = _rot_x(a) @ _rot_y(b) @ _rot_z(g)
            R = dR @ cam.R
            center = np.asarray(cam.center) + err["translation_mm"][c]
            scale = 1.0 + err["focal_pct"][c][0] / 100.0
            pp = np.asarray(cam.principal_point) + err["principal_point_px"][c]
            cams.append(replace(cam, rvec=_rodrigues(R), tvec=-R @ center,
                                focal_px=(cam.focal_px[0] * scale, cam.focal_px[1] * scale),
                                principal_point=(float(pp[0]), float(pp[1]))))
        return replace(rig, cameras=tuple(cams))

    def _repr_items(self) -> list[tuple[str, str]]:
        if self.random is not None:
            return [("random", short_value(self.random))]
        return [(k, short_value(len(getattr(self, k)))) for k in self._KEYS
                if getattr(self, k)]


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rodrigues(R: np.ndarray) -> np.ndarray:
    """The rotation vector of a rotation matrix (the inverse of Rodrigues' formula)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


@dataclass(frozen=True, repr=False)
class CaseConfig(CompactRepr):
    """A synthetic experiment. Internal units: mm, s, degrees, pixels, counts.

    ``calibration_error``, when given, makes the rig the reconstruction uses
    differ from the true rig ``rig`` builds (see :class:`CalibrationErrorConfig`).
    """

    name: str
    seed: int
    rig: RigConfig
    volume: VolumeConfig
    seeding: SeedingConfig
    imaging: ImagingConfig
    flow: FlowConfig
    reconstruction: ReconstructionConfig
    description: str = ""
    calibration_error: CalibrationErrorConfig | None = None
    illumination: IlluminationConfig | None = None

    def __post_init__(self) -> None:
        if self.calibration_error is not None:
            self.calibration_error.check_cameras(self.rig.camera_count)
        if self.illumination is not None and not isinstance(self.illumination,
                                                            IlluminationConfig):
            raise TypeError(f"illumination must be an IlluminationConfig, got "
                            f"{type(self.illumination).__name__}")

    @property
    def light_sheet(self) -> tuple[float, float] | None:
        """The declared illuminated slab ``(z0, z1)``, mm, or None without ``illumination``.

        See :meth:`IlluminationConfig.slab` (for a Gaussian sheet, its FWHM).
        """
        if self.illumination is None:
            return None
        return self.illumination.slab(self.volume.center[2])

    def lit(self, particles):
        """``particles`` with their intensities scaled by the light sheet at their depth.

        The same object when the case declares no ``illumination`` (bit for
        bit the images and volumes of a case without a sheet).
        """
        if self.illumination is None:
            return particles
        from tomorecon.synthesis.particles import Particles

        w = self.illumination.weights(particles.positions[:, 2], self.volume.center[2])
        return Particles(particles.positions, particles.intensities * w)

    @property
    def zero_threshold(self) -> float:
        """Counts above background at or below which a pixel measures zero.

        ``reconstruction.zero_threshold``, by default 3 read-noise standard
        deviations: the rule the reconstruction applies (and the one
        :func:`run_case` holds every camera's particle images to).
        """
        zt = self.reconstruction.zero_threshold
        return float(zt) if zt is not None else 3.0 * float(self.imaging.read_noise)

    def _repr_items(self) -> list[tuple[str, str]]:
        rig, vol, seed = self.rig, self.volume, self.seeding
        size = "x".join(short_value(s, 12) for s in vol.size)
        seeding = (f"ppp {short_value(seed.ppp)}" if seed.count is None
                   else f"{short_value(seed.count)} particles")
        return [("name", short_value(self.name, 24)), ("seed", short_value(self.seed)),
                ("rig", f"{rig.arrangement}, {rig._camera_count()} cameras, "
                        f"{shape_text(rig.image_size)} px"),
                ("volume", f"{size} mm {vol.region}, voxel {short_value(vol.voxel_size)} mm"),
                ("seeding", seeding), ("flow", short_value(self.flow.kind, 16)),
                ("method", short_value(self.reconstruction.method, 16))] + (
            [] if self.calibration_error is None else [("calibration_error", "yes")]) + (
            [] if self.illumination is None else
            [("illumination", f"{self.illumination.profile} "
                              f"{short_value(self.illumination.thickness)} mm")])


@dataclass(frozen=True, eq=False, repr=False)
class SyntheticExperiment(CompactRepr):
    """Everything :func:`run_case` computes for a case (two frames).

    ``rig`` is the rig the reconstruction uses; ``true_rig`` the one that
    rendered the images (the same object unless the case declares a
    ``calibration_error``). ``calibration_disparity`` then holds, per camera,
    the RMS and max over the volume of ``|project_true(X) - project_used(X)|``,
    px (:func:`tomorecon.camera.selfcal.projection_disparity`), and
    ``calibration_shift_mm`` the largest displacement of a point triangulated
    with the used rig from perfect detections of the true one (the part of the
    error common to all cameras, which moves the reconstruction as a whole and
    which self-calibration cannot see).
    """

    case: CaseConfig
    rig: CameraRig
    grid: VoxelGrid
    particles: tuple  # (Particles at t0, Particles at t0 + dt)
    images: tuple  # (list of RenderedImage, list of RenderedImage)
    volumes: tuple  # (true volume t0, true volume t0 + dt), arrays of grid.shape
    sigma_voxels: float
    true_rig: CameraRig | None = None
    calibration_disparity: dict | None = None  # {"rms_px": [...], "max_px": [...]}
    calibration_shift_mm: float | None = None

    def __post_init__(self) -> None:
        if self.true_rig is None:
            object.__setattr__(self, "true_rig", self.rig)

    @property
    def ppp(self) -> list[float]:
        return [r.ppp for r in self.images[0]]

    @property
    def source_density(self) -> list[float]:
        return [r.source_density for r in self.images[0]]

    def with_rig(self, rig: CameraRig) -> SyntheticExperiment:
        """The same images, to be reconstructed with ``rig`` (a calibration read from a file).

        The rig must have the case's cameras: as many, with the same image
        sizes, in the same order. ``calibration_disparity`` and
        ``calibration_shift_mm`` are recomputed against the true rig, so a
        report says how far the given calibration is from the truth.
        """
        if not isinstance(rig, CameraRig):
            raise TypeError(f"rig must be a CameraRig, got {type(rig).__name__}")
        true = self.true_rig
        if len(rig) != len(true):
            raise TomoreconError(f"rig: has {len(rig)} cameras, the case's images come from "
                                 f"{len(true)}")
        for c, (mine, theirs) in enumerate(zip(rig, true, strict=True)):
            if mine.image_size != theirs.image_size:
                raise TomoreconError(
                    f"rig: camera {c} ({mine.name!r}) has images of {mine.width} x "
                    f"{mine.height} px, the case's camera {c} ({theirs.name!r}) records "
                    f"{theirs.width} x {theirs.height}")
        from dataclasses import replace

        disparity, shift = calibration_disparity(true, rig, self.grid)
        return replace(self, rig=rig, calibration_disparity=disparity,
                       calibration_shift_mm=shift)

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("case", short_value(self.case.name, 24)),
                ("cameras", str(len(self.rig))),
                ("grid", shape_text(self.grid.shape)),
                ("particles", short_value(self.particles[0].n)),
                ("ppp", short_value(float(np.mean(self.ppp)))),
                ("source_density", short_value(float(np.mean(self.source_density)))),
                ("sigma_voxels", short_value(self.sigma_voxels))] + (
            [] if self.calibration_disparity is None else
            [("disparity_rms_px", short_value(self.calibration_disparity["rms_px"])),
             ("disparity_max_px", short_value(self.calibration_disparity["max_px"]))])


def world_pixel_size(rig: CameraRig, point: np.ndarray) -> float:
    """Mean size in mm of one pixel's footprint at ``point`` over the cameras.

    From each camera's Jacobian there
    (:meth:`~tomorecon.camera.model.CameraModelBase.pixel_size_at`),
    so any camera model; for an untilted, undistorted pinhole it is
    ``pixel_pitch * depth / focal_length`` at the image centre.
    """
    sizes = [float(cam.pixel_size_at(np.asarray(point, float))[0]) for cam in rig]
    return float(np.mean(sizes))


# Grids of more voxels than this get a float32 true volume by default (half the
# memory; Q changes by about 1e-8). Smaller ones stay float64, bit for bit as before.
FLOAT32_VOXELS = 1 << 24

# Entries (particles x window voxels) of one chunk of true_volume on a grid of at
# most _VOLUME_SPAN voxels: bounds its temporaries (the weights, indices, masks and
# selections, measured 24-36 bytes an entry) beside one float64 bincount of the grid.
_VOLUME_CHUNK_ENTRIES = 1 << 22

# Larger grids (and float32 volumes) are accumulated in x-slabs, the particles
# sorted by x: in chunks of at most _SLAB_CHUNK_ENTRIES entries (8 MB arrays, which
# the allocator reuses instead of faulting fresh pages in for every chunk) whose
# windows span at most _VOLUME_SPAN voxels (but one window's planes at least), into
# two float64 slab buffers of that size (the planes not yet final, swapped as the
# slab moves on).
_SLAB_CHUNK_ENTRIES = 1 << 20
_VOLUME_SPAN = 1 << 23


def _volume_dtype(grid: VoxelGrid, dtype: object = None) -> np.dtype:
    if dtype is None:
        return np.dtype(np.float32 if grid.n_voxels > FLOAT32_VOXELS else np.float64)
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise TomoreconError(f"dtype must be float32 or float64, got {dt}")
    return dt


def _in_order(grid: VoxelGrid, dt: np.dtype) -> bool:
    """Whether :func:`true_volume` accumulates the whole grid in particle order."""
    return dt == np.float64 and grid.n_voxels <= _VOLUME_SPAN


def _window_width(sigma_mm: float, voxel_size: float) -> int:
    sig = max(sigma_mm / voxel_size, 1e-6)
    return 2 * (math.ceil(3 * sig) + 1) + 1


def true_volume(grid: VoxelGrid, positions: np.ndarray, intensities: np.ndarray,
                sigma_mm: float, *, dtype: object = None,
                progress_name: str = "true volume") -> np.ndarray:
    """The exact volume: each particle a voxel-integrated 3D Gaussian of std ``sigma_mm``.

    Its sum over the voxels is the particle's intensity (away from the grid's
    border), the same units as a reconstruction from images whose weights sum
    to one per voxel and camera.

    ``dtype`` is float64 or float32; by default float64 up to
    :data:`FLOAT32_VOXELS` voxels and float32 above (a lab-size grid of 1.6e8
    voxels: 0.64 GB instead of 1.28). The sums are always taken in float64 and
    rounded once, so a float32 volume is the float64 one to float32 rounding.
    A float64 volume of at most ``2^23`` voxels is accumulated in particle
    order; larger grids and float32 volumes slab by slab along x, the particles
    sorted by x, so that no temporary spans the whole grid. The chunks of
    particles are reported as the :mod:`tomorecon.core.progress` task
    ``progress_name``.
    """
    dt = _volume_dtype(grid, dtype)
    vol = np.zeros(grid.n_voxels, dtype=dt)
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    intensities = np.asarray(intensities, dtype=np.float64).reshape(-1)
    if positions.shape[0] == 0:
        return vol.reshape(grid.shape)
    s = grid.voxel_size
    rel = (positions - grid.origin) / s  # continuous voxel coordinates, centres at i + 1/2
    in_order = _in_order(grid, dt)
    if not in_order:  # x-slabs: particles sorted by the plane they lie in
        order = np.argsort(np.floor(rel[:, 0]), kind="stable")
        rel, intensities = rel[order], intensities[order]
    sig = max(sigma_mm / s, 1e-6)
    half = math.ceil(3 * sig) + 1
    offs = np.arange(-half, half + 1)
    axes = []
    for a in range(3):
        base = np.floor(rel[:, a]).astype(np.int64)
        if offs.size <= grid.shape[a]:
            idx = base[:, None] + offs[None, :]
        else:  # a window wider than the grid: the grid's whole axis, cut to the window
            idx = np.broadcast_to(np.arange(grid.shape[a])[None, :],
                                  (base.size, grid.shape[a]))
        lo = (idx - rel[:, a][:, None]) / (sig * math.sqrt(2))
        hi = (idx + 1 - rel[:, a][:, None]) / (sig * math.sqrt(2))
        w = 0.5 * (erf(hi) - erf(lo))
        if offs.size > grid.shape[a]:
            w = np.where(np.abs(idx - base[:, None]) <= half, w, 0.0)
        axes.append((idx, w))
    if in_order:
        _accumulate_in_order(vol, grid.shape, axes, intensities, progress_name)
    else:
        _accumulate_slabs(vol, grid.shape, axes, intensities, progress_name)
    return vol.reshape(grid.shape)


def _chunk_entries(axes: list, intensities: np.ndarray, p: slice,
                   shape: tuple[int, int, int], mask: bool = True):
    """Flat voxel indices and weights of the window voxels of particles ``p``.

    With ``mask``, only the entries inside the grid with a positive weight;
    without, every entry (the windows must lie inside the grid).
    """
    (ix, wx), (iy, wy), (iz, wz) = axes
    nx, ny, nz = shape
    w = (wx[p, :, None, None] * wy[p, None, :, None] * wz[p, None, None, :]
         * intensities[p, None, None, None])
    if not mask:
        flat = ((ix[p, :, None, None] * ny + iy[p, None, :, None]) * nz
                + iz[p, None, None, :])
        return flat.ravel(), w.ravel()
    X = np.broadcast_to(ix[p, :, None, None], w.shape)
    Y = np.broadcast_to(iy[p, None, :, None], w.shape)
    Z = np.broadcast_to(iz[p, None, None, :], w.shape)
    ok = (X >= 0) & (X < nx) & (Y >= 0) & (Y < ny) & (Z >= 0) & (Z < nz) & (w > 0)
    return (X[ok] * ny + Y[ok]) * nz + Z[ok], w[ok]


def _accumulate_in_order(vol: np.ndarray, shape: tuple[int, int, int], axes: list,
                         intensities: np.ndarray, progress_name: str) -> None:
    """Add the particles' windows to ``vol`` (float64, flat), in particle order."""
    n = intensities.shape[0]
    per_particle = math.prod(w.shape[1] for _, w in axes)
    chunk = max(1, _VOLUME_CHUNK_ENTRIES // per_particle)
    starts = range(0, n, chunk)
    with progress.task(progress_name, total=len(starts), unit="chunk") as t:
        for c in starts:
            flat, w = _chunk_entries(axes, intensities, slice(c, c + chunk), shape)
            vol += np.bincount(flat, weights=w, minlength=vol.size)
            t.advance()


def _accumulate_slabs(vol: np.ndarray, shape: tuple[int, int, int], axes: list,
                      intensities: np.ndarray, progress_name: str) -> None:
    """Add the particles' windows to ``vol`` (flat) slab by slab along x.

    The particles are sorted by x, so the chunks' first planes never decrease:
    every plane before the current chunk's first is final and is written to
    ``vol`` (rounded once to its dtype) from the float64 slab buffer.
    """
    (ix, wx), (iy, _), (iz, _) = axes
    nx, ny, nz = shape
    plane = ny * nz
    n = intensities.shape[0]
    per_particle = math.prod(w.shape[1] for _, w in axes)
    chunk = max(1, _SLAB_CHUNK_ENTRIES // per_particle)
    x_first = np.clip(ix[:, 0], 0, nx)  # each window's planes [x_first, x_last)
    x_last = np.clip(ix[:, -1] + 1, 0, nx)
    inside = ((ix[:, 0] >= 0) & (ix[:, -1] < nx) & (iy[:, 0] >= 0) & (iy[:, -1] < ny)
              & (iz[:, 0] >= 0) & (iz[:, -1] < nz))
    max_planes = max(1, _VOLUME_SPAN // max(plane, 1), wx.shape[1])
    bounds = []  # (first particle, last + 1, x_lo, x_hi) of each chunk with planes
    start = 0
    while start < n:
        limit = int(x_first[start]) + max_planes - wx.shape[1]
        stop = min(start + chunk, max(start + 1, int(np.searchsorted(x_first, limit, "right"))))
        x_lo, x_hi = int(x_first[start]), int(x_last[start:stop].max())
        if x_hi > x_lo:
            bounds.append((start, stop, x_lo, x_hi))
        start = stop
    if not bounds:
        return
    cap = max(x_hi - x_lo for _, _, x_lo, x_hi in bounds)
    bufs = [np.zeros(cap * plane), np.zeros(cap * plane)]
    used = [0, 0]  # planes of each buffer that may hold nonzeros
    cur, a_lo = 0, bounds[0][2]  # bufs[cur] holds planes [a_lo, a_lo + cap)
    with progress.task(progress_name, total=len(bounds), unit="chunk") as t:
        for c0, c1, x_lo, x_hi in bounds:
            if x_lo > a_lo:  # planes [a_lo, x_lo) are final; the rest moves to the other buffer
                shift, a, b = x_lo - a_lo, bufs[cur], bufs[1 - cur]
                done = min(shift, used[cur])
                vol[a_lo * plane:(a_lo + done) * plane] = a[:done * plane]
                keep = max(used[cur] - shift, 0)
                b[:keep * plane] = a[shift * plane:(shift + keep) * plane]
                b[keep * plane:used[1 - cur] * plane] = 0.0
                used[1 - cur], cur, a_lo = keep, 1 - cur, x_lo
            a = bufs[cur]
            p = np.arange(c0, c1)
            for sel, mask in ((p[inside[c0:c1]], False), (p[~inside[c0:c1]], True)):
                if sel.size:
                    flat, w = _chunk_entries(axes, intensities, sel, shape, mask=mask)
                    np.add.at(a, flat - a_lo * plane, w)
            used[cur] = max(used[cur], x_hi - a_lo)
            t.advance()
    vol[a_lo * plane:(a_lo + used[cur]) * plane] = bufs[cur][:used[cur] * plane]


def true_volume_memory(grid: VoxelGrid, n_particles: int, sigma_mm: float,
                       dtype: object = None) -> float:
    """Estimated peak memory, bytes, of :func:`true_volume`.

    The volume (4 or 8 bytes a voxel, see ``dtype`` there); per particle, its
    position and intensity copies and sort (64 bytes), its per-axis window
    indices and weights (16 bytes per window voxel of each axis) and the
    temporaries of one axis (40 bytes); and the accumulation. In particle order
    (float64, at most ``2^23`` voxels): one float64 ``bincount`` of the grid and
    the chunk temporaries, 40 bytes per (particle, window voxel) entry, in
    chunks of at most 2^22 entries but never less than one particle's window.
    In slabs: two float64 slab buffers of at most ``2^23`` voxels (but one
    window's planes at least) and the temporaries of chunks of at most 2^20
    entries.
    """
    dt = _volume_dtype(grid, dtype)
    width = _window_width(sigma_mm, grid.voxel_size)
    widths = [min(width, n) for n in grid.shape]
    per_particle = math.prod(widths)
    if _in_order(grid, dt):
        entries = max(min(_VOLUME_CHUNK_ENTRIES, n_particles * per_particle), per_particle)
        accumulate = 8.0 * grid.n_voxels
    else:
        entries = max(min(_SLAB_CHUNK_ENTRIES, n_particles * per_particle), per_particle)
        plane = grid.shape[1] * grid.shape[2]
        accumulate = 16.0 * min(grid.n_voxels, max(_VOLUME_SPAN, widths[0] * plane))
    return (float(dt.itemsize) * grid.n_voxels + 40.0 * entries + accumulate
            + (16.0 * sum(widths) + 40.0 * max(widths) + 112.0) * n_particles)


# Seeding, advection (RK4 stages) and both particle sets, per particle: measured with
# tracemalloc 296 bytes at the advection's peak (10^4 and 3 x 10^5 particles).
_PARTICLE_BYTES = 320


def _n_particles(case: CaseConfig, rig: CameraRig) -> int:
    sd = case.seeding
    if sd.count is not None:
        return int(sd.count)
    n_pixels = round(float(np.mean([cam.n_pixels for cam in rig])))
    return round(float(sd.ppp or 0.0) * n_pixels)


def case_memory(case: CaseConfig) -> float:
    """Estimated peak memory, bytes, of :func:`run_case`, from the case's sizes alone.

    The particles (``_PARTICLE_BYTES`` each), two frames of camera images
    (:func:`tomorecon.synthesis.render.render_memory`) and the two true volumes
    (:func:`true_volume_memory`), in the order :func:`run_case` holds them.
    """
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    return _case_memory(case, grid, rig)


def _case_memory(case: CaseConfig, grid: VoxelGrid, rig: CameraRig) -> float:
    from tomorecon.synthesis.render import render_memory

    n = _n_particles(case, rig)
    im = case.imaging
    per_kept = 8.0 + (1.0 if im.bit_depth == 8 else 2.0)
    images = sum(per_kept * cam.n_pixels for cam in rig)  # one frame, kept
    render = render_memory(rig, n, im.diameter_px, im.bit_depth)
    sigma_mm = im.diameter_px / 4.0 * world_pixel_size(rig, grid.center)
    # the first volume, kept, while the second is built
    volumes = (float(_volume_dtype(grid).itemsize) * grid.n_voxels
               + true_volume_memory(grid, n, sigma_mm))
    return float(_PARTICLE_BYTES) * n + max(images + render, 2 * images + volumes)


def _sees_box(cam, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether some pixel's line of sight crosses the box ``[lo, hi]`` (mm).

    The box projects onto the convex hull of its projected corners; the
    camera sees it when a pixel centre of the image lies in that hull. A
    camera with a corner at or behind its centre (inside or beside the box) is
    taken to see it.
    """
    from scipy.spatial import ConvexHull, QhullError

    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    uv = cam.project(corners)
    if not np.all(np.isfinite(uv)):
        return True
    try:
        eq = ConvexHull(uv).equations  # rows (a, b, c): a u + b v + c <= 0 inside
    except QhullError:  # all corners on one line or point: a box seen edge-on
        eq = None
    v_lo, v_hi = max(math.ceil(uv[:, 1].min()), 0), min(math.floor(uv[:, 1].max()),
                                                         cam.height - 1)
    if v_lo > v_hi:
        return False
    if eq is None:
        return bool(np.any((uv[:, 0] >= -0.5) & (uv[:, 0] <= cam.width - 0.5)))
    rows = np.arange(v_lo, v_hi + 1, dtype=np.float64)
    lower = np.zeros_like(rows)
    upper = np.full_like(rows, cam.width - 1.0)
    ok = np.ones(rows.shape, bool)
    eps = 1e-9
    for a, b, c in eq:
        bound = -(b * rows + c)  # a u <= bound
        if a > eps:
            upper = np.minimum(upper, bound / a)
        elif a < -eps:
            lower = np.maximum(lower, bound / a)
        else:
            ok &= bound >= -eps
    return bool(np.any(ok & (np.ceil(lower - 1e-9) <= np.floor(upper + 1e-9))))


def _cameras_text(names: list[str]) -> tuple[str, str]:
    """``("camera 'cam1' (camera 0)", "sees")`` or the plural, for messages."""
    if len(names) == 1:
        return f"camera {names[0]}", "sees"
    return f"cameras {', '.join(names)}", "see"


def _check_visibility(rig: CameraRig, grid: VoxelGrid) -> None:
    lo, hi = grid.bounds
    blind = [f"{cam.name!r} (camera {c})" for c, cam in enumerate(rig)
             if not _sees_box(cam, lo, hi)]
    if blind:
        who, verb = _cameras_text(blind)
        raise TomoreconError(f"rig: {who} {verb} none of the measurement volume (no pixel's "
                             f"line of sight crosses it); check rig.distance, rig.focal_length, "
                             f"rig.pixel_pitch and rig.image_size")


def _check_signal(case: CaseConfig, images: list, frame: int) -> None:
    zt = case.zero_threshold
    quiet = [f"{r.camera_name!r} (camera {c}, brightest pixel {r.signal.max(initial=0.0):.3g})"
             for c, r in enumerate(images) if not float(r.signal.max(initial=0.0)) > zt]
    if quiet:
        who, verb = _cameras_text(quiet)
        raise TomoreconError(
            f"rig: {who} {verb} the volume only as noise: no particle image above the zero "
            f"threshold of {zt:g} counts in frame {frame}; check the rig (magnification, "
            f"image size), seeding.intensity_mean and reconstruction.zero_threshold")


def run_case(case: CaseConfig, *, max_memory: int | None = None) -> SyntheticExperiment:
    """Seed, advect, render and voxelise a case. Deterministic in ``case.seed``.

    The true volumes are float64, or float32 on grids of more than
    :data:`FLOAT32_VOXELS` voxels (see :func:`true_volume`). Rendering each
    frame and building each true volume are :mod:`tomorecon.core.progress`
    tasks ("rendering frame 0", "true volume frame 0", ...).

    Before anything large is allocated, the peak memory is estimated
    (:func:`case_memory`) and every camera is checked to see the volume; after
    the first frame is rendered, every camera must record some particle image
    brighter than the reconstruction's zero threshold
    (:attr:`CaseConfig.zero_threshold`).

    Parameters
    ----------
    case : CaseConfig
    max_memory : int, optional
        Bytes the synthesis may take; default the machine's memory.

    Raises
    ------
    TomoreconError
        When the estimate exceeds ``max_memory``, or naming the cameras that see
        none of the volume or see it only as noise.
    """
    from tomorecon.synthesis.flows import advect, make_flow
    from tomorecon.synthesis.particles import Particles, seed_particles
    from tomorecon.synthesis.render import render_images

    grid = case.volume.build()
    rig = case.rig.build(grid.center)  # the true rig: it renders the images
    n_est = _n_particles(case, rig)
    sizes = sorted({f"{cam.width} x {cam.height}" for cam in rig})
    check_memory(_case_memory(case, grid, rig), f"synthesising case {case.name!r}", max_memory,
                 detail=f"{len(rig)} cameras of {', '.join(sizes)} px, 2 true volumes of "
                        f"{' x '.join(map(str, grid.shape))} voxels, "
                        f"{format_count(n_est)} particles")
    _check_visibility(rig, grid)
    ss = np.random.SeedSequence(case.seed)
    rng_seed, rng_img0, rng_img1 = (np.random.default_rng(s) for s in ss.spawn(3))
    lo, hi = grid.bounds
    contains = _region_test(grid)
    n_pixels = round(float(np.mean([cam.n_pixels for cam in rig])))
    sd = case.seeding
    p0 = seed_particles(lo, hi, count=sd.count, ppp=sd.ppp if sd.count is None else None,
                        n_pixels=n_pixels, contains=contains, rng=rng_seed,
                        intensity=sd.intensity, intensity_mean=sd.intensity_mean,
                        intensity_spread=sd.intensity_spread)
    flow = make_flow(case.flow.kind, **case.flow.params)
    p1 = Particles(advect(p0.positions, flow, case.flow.dt, n_steps=case.flow.n_steps),
                   p0.intensities.copy())
    p0, p1 = case.lit(p0), case.lit(p1)  # the light sheet, at each frame's depths
    im = case.imaging
    kw = {"diameter_px": im.diameter_px, "background": im.background,
          "read_noise": im.read_noise, "shot_noise": im.shot_noise, "gain": im.gain,
          "bit_depth": im.bit_depth}
    imgs0 = render_images(rig, p0, rng=rng_img0, max_memory=max_memory,
                          progress_name="rendering frame 0", **kw)
    _check_signal(case, imgs0, 0)
    imgs1 = render_images(rig, p1, rng=rng_img1, max_memory=max_memory,
                          progress_name="rendering frame 1", **kw)
    sigma_mm = im.diameter_px / 4.0 * world_pixel_size(rig, grid.center)
    vols = tuple(true_volume(grid, p.positions, p.intensities, sigma_mm,
                             progress_name=f"true volume frame {f}")
                 for f, p in enumerate((p0, p1)))
    used, disparity, shift = _used_rig(case, rig, grid)
    return SyntheticExperiment(case, used, grid, (p0, p1), (imgs0, imgs1), vols,
                               sigma_mm / grid.voxel_size, rig, disparity, shift)


def used_rig(case: CaseConfig, true_rig: CameraRig | None = None) -> CameraRig:
    """The rig a case's reconstruction uses: the true rig with its ``calibration_error``.

    ``true_rig`` defaults to the case's own (``case.rig.build``, at the volume's
    centre).
    """
    if true_rig is None:
        true_rig = case.rig.build(case.volume.build().center)
    if case.calibration_error is None:
        return true_rig
    return case.calibration_error.apply(true_rig)


def _used_rig(case: CaseConfig, rig: CameraRig, grid: VoxelGrid):
    if case.calibration_error is None:
        return rig, None, None
    used = case.calibration_error.apply(rig)
    disparity, shift = calibration_disparity(rig, used, grid)
    return used, disparity, shift


def calibration_disparity(true_rig: CameraRig, rig: CameraRig,
                          grid: VoxelGrid) -> tuple[dict, float]:
    """How far a rig is from the true one over the volume, per camera, px.

    Returns ``({"rms_px", "max_px", "gauge_rms_px", "gauge_max_px"}, shift_mm)``:
    the point-by-point disparity ``|true_c(X) - rig_c(X)|``
    (:func:`~tomorecon.camera.selfcal.projection_disparity`), the disparity
    up to a common motion of all cameras, which no self-calibration can see
    and which moves the reconstruction as a whole without blurring it
    (:func:`~tomorecon.camera.selfcal.consistency_disparity`), and that
    motion's largest shift of a point, mm.
    """
    from tomorecon.camera.selfcal import consistency_disparity, projection_disparity

    rms, mx = projection_disparity(true_rig, rig, grid)
    g_rms, g_max, shift = consistency_disparity(rig, true_rig, grid)
    return {"rms_px": rms.tolist(), "max_px": mx.tolist(), "gauge_rms_px": g_rms.tolist(),
            "gauge_max_px": g_max.tolist()}, float(shift)


def _region_test(grid: VoxelGrid):
    """Whether points lie in the grid's region, for seeding; None for a box."""
    if grid.region is None:
        return None
    from tomorecon.geometry.volume import region_contains

    region = grid.region

    def contains(p):
        return region_contains(region, p)

    return contains


def render_calibration_frames(case: CaseConfig, n_frames: int, *, rng: RNGLike = None,
                              max_memory: int | None = None) -> tuple[list, list]:
    """Particle images of ``n_frames`` fresh seedings of a case, rendered by its true rig.

    What a self-calibration records: independent particle fields (no flow),
    seeded as the case says and imaged as the case says, by the rig that
    renders the case's images (its true rig, calibration error or not).

    Parameters
    ----------
    case : CaseConfig
    n_frames : int
        >= 1.
    rng : numpy Generator or seed, optional
        Default: derived from ``case.seed`` (a stream apart from :func:`run_case`'s).

    Returns
    -------
    images : list over frames of list over cameras of ndarray (height, width)
        Counts.
    particles : list of Particles
        The true particles of every frame.
    """
    from tomorecon.core.checks import as_generator, check_int
    from tomorecon.synthesis.particles import seed_particles
    from tomorecon.synthesis.render import render_images

    n_frames = check_int("n_frames", n_frames, minimum=1)
    gen = (np.random.default_rng(np.random.SeedSequence([case.seed, 0x5E1FCA1]))
           if rng is None else as_generator(rng))
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    lo, hi = grid.bounds
    contains = _region_test(grid)
    n_pixels = round(float(np.mean([cam.n_pixels for cam in rig])))
    sd, im = case.seeding, case.imaging
    kw = {"diameter_px": im.diameter_px, "background": im.background,
          "read_noise": im.read_noise, "shot_noise": im.shot_noise, "gain": im.gain,
          "bit_depth": im.bit_depth}
    images, particles = [], []
    for f in range(n_frames):
        p = seed_particles(lo, hi, count=sd.count, ppp=sd.ppp if sd.count is None else None,
                           n_pixels=n_pixels, contains=contains, rng=gen,
                           intensity=sd.intensity, intensity_mean=sd.intensity_mean,
                           intensity_spread=sd.intensity_spread)
        p = case.lit(p)
        rendered = render_images(rig, p, rng=gen, max_memory=max_memory,
                                 progress_name=f"rendering calibration frame {f}", **kw)
        images.append([r.image for r in rendered])
        particles.append(p)
    return images, particles


__all__ = [
    "FLOAT32_VOXELS",
    "CalibrationErrorConfig",
    "CaseConfig",
    "FlowConfig",
    "IlluminationConfig",
    "ImagingConfig",
    "RigConfig",
    "SeedingConfig",
    "SyntheticExperiment",
    "VolumeConfig",
    "calibration_disparity",
    "case_memory",
    "render_calibration_frames",
    "run_case",
    "true_volume",
    "true_volume_memory",
    "used_rig",
    "world_pixel_size",
]
