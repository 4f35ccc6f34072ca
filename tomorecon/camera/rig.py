"""Camera rigs: several calibrated cameras looking at one measurement volume."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tomorecon.camera.model import CameraModel
from tomorecon.camera.pinhole import PinholeCamera, _vec
from tomorecon.camera.polynomial import PolynomialCamera
from tomorecon.camera.psf import GaussianPSF
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError


@dataclass(frozen=True, eq=False, repr=False)
class CameraRig(CompactRepr):
    """A set of cameras looking at one measurement volume.

    Attributes
    ----------
    cameras : tuple of camera models
        :class:`PinholeCamera` or :class:`PolynomialCamera`, mixed freely.
    provenance : dict
        Where the calibration came from (written by ``tomorecon calibrate`` and
        ``tomorecon selfcal``): plain values a TOML file can hold.
    psfs : tuple of (GaussianPSF or None), optional
        Each camera's particle image model (:mod:`tomorecon.camera.psf`), in
        camera order, None for a camera without one; None (the default) for a
        rig without any.
    """

    cameras: tuple[CameraModel, ...]
    provenance: dict = field(default_factory=dict)
    psfs: tuple[GaussianPSF | None, ...] | None = None

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise TomoreconError("cameras: a rig needs at least one camera")
        for c in cams:
            if not isinstance(c, PinholeCamera | PolynomialCamera):
                raise TomoreconError(f"cameras must be camera models (PinholeCamera or "
                                     f"PolynomialCamera), got {type(c)!r}")
        object.__setattr__(self, "cameras", cams)
        if not isinstance(self.provenance, dict):
            raise TomoreconError(f"provenance must be a dict, got {type(self.provenance)!r}")
        object.__setattr__(self, "provenance", dict(self.provenance))
        if self.psfs is not None:
            psfs = tuple(self.psfs)
            if len(psfs) != len(cams):
                raise TomoreconError(f"psfs must hold one PSF (or None) per camera, "
                                     f"{len(cams)}, got {len(psfs)}")
            for p in psfs:
                if p is not None and not isinstance(p, GaussianPSF):
                    raise TomoreconError(f"psfs must hold GaussianPSF objects or None, "
                                         f"got {type(p).__name__}")
            for cam, p in zip(cams, psfs, strict=True):
                if (p is not None and p.image_size_px is not None
                        and tuple(p.image_size_px) != tuple(cam.image_size)):
                    raise TomoreconError(f"psfs: the PSF of camera {cam.name!r} is for images "
                                         f"of {p.image_size_px} px, the camera's are "
                                         f"{tuple(cam.image_size)}")
            object.__setattr__(self, "psfs", None if all(p is None for p in psfs) else psfs)

    @property
    def models(self) -> tuple[str, ...]:
        """The model of each camera (``"pinhole"`` or ``"polynomial"``)."""
        return tuple(c.model for c in self.cameras)

    def replace_cameras(self, cameras, **provenance) -> CameraRig:
        """The same rig with new cameras, its provenance extended by ``provenance``.

        The PSFs stay when the new cameras are as many as the old (a recalibration
        of the same cameras), and are dropped otherwise.
        """
        cameras = tuple(cameras)
        psfs = self.psfs if self.psfs is not None and len(cameras) == len(self.psfs) else None
        return CameraRig(cameras, {**self.provenance, **provenance}, psfs)

    def psf(self, i: int) -> GaussianPSF | None:
        """Camera ``i``'s PSF, or None when it has none."""
        return None if self.psfs is None else self.psfs[i]

    def with_psfs(self, psfs) -> CameraRig:
        """The same rig with the PSFs ``psfs`` (one per camera, or None)."""
        return CameraRig(self.cameras, self.provenance, None if psfs is None else tuple(psfs))

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def __getitem__(self, i: int) -> CameraModel:
        return self.cameras[i]

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def n_pixels(self) -> int:
        return sum(c.n_pixels for c in self.cameras)

    def _repr_items(self) -> list[tuple[str, str]]:
        names = [short_value(c.name, 16).strip("'") for c in self.cameras]
        sizes = [shape_text(c.image_size) for c in self.cameras]
        if len(set(sizes)) == 1:
            cams, size = names, sizes[0] + " px"
        else:
            cams, size = [f"{n} {s}" for n, s in zip(names, sizes, strict=True)], "mixed"
        text = ", ".join(cams)
        if len(text) > 120:
            text = ", ".join([*cams[:3], "...", cams[-1]])
        return [("n_cameras", str(len(self.cameras))), ("cameras", f"[{text}]"),
                ("image_size", size), ("n_pixels", short_value(self.n_pixels))]

    def to_dict(self) -> dict:
        cams = [c.to_dict() for c in self.cameras]
        for entry, p in zip(cams, self.psfs or (), strict=False):
            if p is not None:
                entry["psf"] = p.to_dict()
        out = {"units": {"length": "mm", "angle": "rad", "image": "px"}, "cameras": cams}
        if self.provenance:
            out["provenance"] = dict(self.provenance)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> CameraRig:
        unknown = sorted(set(data) - {"units", "cameras", "provenance"})
        if unknown:
            raise TomoreconError(f"rig: unknown key(s) {', '.join(unknown)}; allowed: cameras, "
                                 f"provenance, units")
        units = data.get("units", {"length": "mm", "angle": "rad", "image": "px"})
        expected = {"length": "mm", "angle": "rad", "image": "px"}
        for key, unit in units.items():
            if expected.get(key) != unit:
                raise TomoreconError(f"rig: units.{key} must be {expected.get(key, '(none)')!r}, "
                                     f"got {unit!r}")
        prov = data.get("provenance", {})
        if not isinstance(prov, dict):
            raise TomoreconError(f"rig: provenance must be a table, got {prov!r}")
        cams, psfs = [], []
        for c in data.get("cameras", []):
            if isinstance(c, dict) and "psf" in c:
                c = dict(c)
                p = c.pop("psf")
                try:
                    psfs.append(GaussianPSF.from_dict(p))
                except ValueError as exc:
                    raise TomoreconError(f"camera {c.get('name', len(cams))!r}: {exc}") from exc
            else:
                psfs.append(None)
            cams.append(camera_from_dict(c))
        return cls(tuple(cams), prov, tuple(psfs))


def camera_from_dict(data: dict) -> CameraModel:
    """A camera model from its ``to_dict`` form; ``model`` names it (default ``"pinhole"``)."""
    if not isinstance(data, dict):
        raise TomoreconError(f"camera: expected a table, got {data!r}")
    kind = data.get("model", "pinhole")
    if kind == "pinhole":
        return PinholeCamera.from_dict(data)
    if kind == "polynomial":
        return PolynomialCamera.from_dict(data)
    raise TomoreconError(f"camera: model must be 'pinhole' or 'polynomial', got {kind!r}")

def _ring_positions(target: np.ndarray, distance: float, tilt_deg: float,
                    azimuths_deg: Sequence[float]) -> list[np.ndarray]:
    """Positions on a cone of half-angle ``tilt`` around the -z axis through ``target``.

    The cameras sit on the side z < target_z and look towards +z; azimuth 0 is
    the +x direction.
    """
    t = math.radians(tilt_deg)
    out = []
    for az in azimuths_deg:
        a = math.radians(az)
        offset = np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), -math.cos(t)])
        out.append(target + distance * offset)
    return out

def _rig(positions, target, *, focal_length, pixel_pitch, image_size, names):
    up = np.array([0.0, 1.0, 0.0])
    cams = []
    for pos, name in zip(positions, names, strict=True):
        view = target - pos
        u = up if abs(np.dot(view, up)) < 0.99 * np.linalg.norm(view) else np.array([1.0, 0, 0])
        cams.append(PinholeCamera.look_at(pos, target, focal_length=focal_length,
                                          pixel_pitch=pixel_pitch, image_size=image_size, up=u,
                                          name=name))
    return CameraRig(tuple(cams))

def _common(distance, focal_length, pixel_pitch, image_size, target):
    distance = check_float("distance", distance, minimum=0.0, strict=True)
    check_float("focal_length", focal_length, minimum=0.0, strict=True)
    check_float("pixel_pitch", pixel_pitch, minimum=0.0, strict=True)
    if len(image_size) != 2:
        raise TomoreconError(f"image_size must be (width, height), got {image_size!r}")
    return distance, _vec("target", target, 3)

def circular_rig(n_cameras: int, tilt: float, *, distance: float, focal_length: float,
                 pixel_pitch: float, image_size: tuple[int, int],
                 target: Sequence[float] = (0.0, 0.0, 0.0), azimuth0: float = 0.0) -> CameraRig:
    """n cameras equally spaced in azimuth on a cone around the z axis.

    Parameters
    ----------
    n_cameras : int
        2 to 16.
    tilt : float
        Viewing angle between each camera's axis and the z axis, degrees (0 to 89).
    distance : float
        Distance from the camera centres to ``target``, mm.
    focal_length, pixel_pitch : float
        mm.
    image_size : (width, height)
    target : 3 floats, mm
        The point every camera looks at (the volume centre).
    azimuth0 : float
        Azimuth of the first camera, degrees.
    """
    n_cameras = check_int("n_cameras", n_cameras, minimum=2, maximum=16)
    tilt = check_float("tilt", tilt)
    if not 0.0 < tilt < 89.0:
        raise TomoreconError(f"tilt must lie strictly between 0 and 89 degrees (at 0 every "
                             f"camera would sit at the same place), got {tilt}")
    distance, tgt = _common(distance, focal_length, pixel_pitch, image_size, target)
    az = [azimuth0 + 360.0 * k / n_cameras for k in range(n_cameras)]
    return _rig(_ring_positions(tgt, distance, tilt, az), tgt, focal_length=focal_length,
                pixel_pitch=pixel_pitch, image_size=image_size,
                names=[f"cam{k + 1}" for k in range(n_cameras)])

def cross_rig(tilt: float = 30.0, **kwargs) -> CameraRig:
    """Four cameras in a cross: tilted by ``+-tilt`` about the x and about the y axis.

    The usual TomoPIV arrangement (for example 4 cameras at +-30 degrees).
    Keyword arguments as :func:`circular_rig`.
    """
    return circular_rig(4, tilt, **kwargs)

def inline_rig(angles: Sequence[float], *, distance: float, focal_length: float,
               pixel_pitch: float, image_size: tuple[int, int],
               target: Sequence[float] = (0.0, 0.0, 0.0)) -> CameraRig:
    """Cameras in line: in the x-z plane at the given viewing angles about the y axis.

    Parameters
    ----------
    angles : sequence of float
        Angle of each camera's axis from the z axis, degrees, in (-89, 89), for
        example ``(-30, 0, 30)``.
    """
    angles = [check_float("angles", a) for a in angles]
    if len(angles) < 2:
        raise TomoreconError("angles must list at least two cameras")
    if any(not -89.0 < a < 89.0 for a in angles):
        raise TomoreconError(f"angles must lie in (-89, 89) degrees, got {angles}")
    distance, tgt = _common(distance, focal_length, pixel_pitch, image_size, target)
    positions = [tgt + distance * np.array([math.sin(math.radians(a)), 0.0,
                                            -math.cos(math.radians(a))]) for a in angles]
    return _rig(positions, tgt, focal_length=focal_length, pixel_pitch=pixel_pitch,
                image_size=image_size, names=[f"cam{k + 1}" for k in range(len(angles))])
