"""Pinhole cameras with lens distortion and Scheimpflug tilt (OpenCV conventions).

Conventions
-----------
* World coordinates in millimetres. A camera maps a world point X to camera
  coordinates ``X_c = R X + t`` (``R`` from the Rodrigues vector ``rvec``),
  looks along its +z axis, and projects with :func:`cv2.projectPoints`
  (intrinsics ``K``, distortion ``(k1, k2, p1, p2, k3)``, and the tilted-sensor
  model of a Scheimpflug lens, angles ``tau_x, tau_y``: OpenCV's
  ``CALIB_TILTED_MODEL``, the last two of its 14 distortion coefficients).
* Pixel coordinates ``(u, v)``: u along image columns, v along rows, the
  centre of pixel ``(row, col)`` at ``(u, v) = (col, row)``; a pixel covers
  ``[u - 1/2, u + 1/2] x [v - 1/2, v + 1/2]``. Images are arrays of shape
  ``(height, width)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from tomorecon.camera.model import CameraModelBase, check_pixels, check_points
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError


def _cv2():
    """OpenCV, with its own log silenced: tomorecon reports problems itself, in one line."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    return cv2


def _vec(name: str, value: object, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise TomoreconError(f"{name} must be {n} finite numbers, got {value!r}")
    return arr


@dataclass(frozen=True, eq=False, repr=False)
class PinholeCamera(CameraModelBase, CompactRepr):
    """A calibrated pinhole camera with lens distortion and optional Scheimpflug tilt.

    Attributes
    ----------
    image_size : (int, int)
        ``(width, height)`` in pixels.
    focal_px : (float, float)
        ``(fx, fy)``, focal length in pixels.
    principal_point : (float, float)
        ``(cx, cy)`` in pixels.
    rvec : ndarray, shape (3,)
        Rodrigues rotation, world to camera.
    tvec : ndarray, shape (3,)
        Translation, world to camera, mm.
    distortion : ndarray, shape (5,)
        ``(k1, k2, p1, p2, k3)``.
    pixel_pitch : float
        Pixel size on the sensor, mm (for magnification and reporting).
    name : str
    tilt : (float, float)
        ``(tau_x, tau_y)``, the sensor's tilt about the camera's x and y axes in
        radians (Scheimpflug lens; OpenCV's tilted model). ``(0, 0)``: none.

    References
    ----------
    .. [1] OpenCV, "Camera calibration and 3D reconstruction" (``calib3d``):
       the distortion and tilted-sensor models, ``cv::projectPoints``.
    .. [2] T. Scheimpflug, British patent 1196 (1904); A. K. Prasad, "Stereoscopic
       particle image velocimetry", Exp. Fluids 29, 103-116 (2000),
       doi:10.1007/s003480000143 (the Scheimpflug condition in PIV).
    """

    model: ClassVar[str] = "pinhole"

    image_size: tuple[int, int]
    focal_px: tuple[float, float]
    principal_point: tuple[float, float]
    rvec: np.ndarray
    tvec: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    pixel_pitch: float = 0.01
    name: str = "camera"
    tilt: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for key in ("image_size", "focal_px", "principal_point"):
            value = getattr(self, key)
            if not isinstance(value, Sequence | np.ndarray) or len(value) != 2:
                raise TomoreconError(f"{key} must be 2 numbers, got {value!r}")
        w = check_int("image_size width", self.image_size[0], minimum=1)
        h = check_int("image_size height", self.image_size[1], minimum=1)
        object.__setattr__(self, "image_size", (w, h))
        fx = check_float("focal_px fx", self.focal_px[0], minimum=0.0, strict=True)
        fy = check_float("focal_px fy", self.focal_px[1], minimum=0.0, strict=True)
        object.__setattr__(self, "focal_px", (fx, fy))
        cx, cy = (check_float("principal_point", c) for c in self.principal_point)
        object.__setattr__(self, "principal_point", (cx, cy))
        object.__setattr__(self, "rvec", _vec("rvec", self.rvec, 3))
        object.__setattr__(self, "tvec", _vec("tvec", self.tvec, 3))
        object.__setattr__(self, "distortion", _vec("distortion", self.distortion, 5))
        object.__setattr__(self, "pixel_pitch",
                           check_float("pixel_pitch", self.pixel_pitch, minimum=0.0, strict=True))
        tau = _vec("tilt", self.tilt, 2)
        if np.any(np.abs(tau) >= np.pi / 4):
            raise TomoreconError(f"tilt must be two angles in radians below pi/4 in magnitude "
                                 f"(a Scheimpflug tilt is a few degrees), got {self.tilt!r}")
        object.__setattr__(self, "tilt", (float(tau[0]), float(tau[1])))
        object.__setattr__(self, "name", str(self.name))

    # --- constructors ------------------------------------------------------------------

    @classmethod
    def look_at(cls, position: Sequence[float], target: Sequence[float], *,
                focal_length: float, pixel_pitch: float, image_size: tuple[int, int],
                up: Sequence[float] = (0.0, 1.0, 0.0), distortion: Sequence[float] = (0,) * 5,
                name: str = "camera", tilt: Sequence[float] = (0.0, 0.0)) -> PinholeCamera:
        """A camera at ``position`` looking at ``target``.

        Parameters
        ----------
        position, target : 3 floats, mm
        focal_length : float
            Lens focal length, mm.
        pixel_pitch : float
            Pixel size, mm.
        image_size : (width, height)
        up : 3 floats
            World direction that appears upwards (towards -v) in the image.
        tilt : (tau_x, tau_y), radians
            Scheimpflug tilt of the sensor.
        """
        f = check_float("focal_length", focal_length, minimum=0.0, strict=True)
        p = check_float("pixel_pitch", pixel_pitch, minimum=0.0, strict=True)
        pos, tgt, upv = _vec("position", position, 3), _vec("target", target, 3), _vec(
            "up", up, 3)
        z = tgt - pos
        if np.linalg.norm(z) == 0:
            raise TomoreconError("position and target must differ")
        z /= np.linalg.norm(z)
        # image v grows downwards, so the camera's +y is -up (made orthogonal to z),
        # and x = y cross z completes a right-handed frame
        y = -(upv - np.dot(upv, z) * z)
        if np.linalg.norm(y) < 1e-12:
            raise TomoreconError("up must not be parallel to the viewing direction")
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        R = np.vstack([x, y, z])
        rvec = _cv2().Rodrigues(R)[0].ravel()
        if not isinstance(image_size, Sequence | np.ndarray) or len(image_size) != 2:
            raise TomoreconError(f"image_size must be (width, height), got {image_size!r}")
        w = check_int("image_size width", image_size[0], minimum=1)
        h = check_int("image_size height", image_size[1], minimum=1)
        return cls((w, h), (f / p, f / p), ((w - 1) / 2.0, (h - 1) / 2.0), rvec, -R @ pos,
                   np.asarray(distortion, dtype=np.float64), p, name, tuple(tilt))

    # --- geometry ----------------------------------------------------------------------

    def _repr_items(self) -> list[tuple[str, str]]:
        center = tuple(round(float(c), 6) + 0.0 for c in self.center)  # no -0 or 1e-14
        distorted = bool(np.any(self.distortion != 0))
        items = [("name", short_value(self.name, 24)),
                ("image_size", shape_text(self.image_size) + " px"),
                ("focal_px", short_value(self.focal_px)),
                ("principal_point", short_value(self.principal_point)),
                ("pixel_pitch", short_value(self.pixel_pitch)),
                ("center", short_value(center)), ("distortion", short_value(distorted))]
        if self.tilted:
            items.append(("tilt", short_value(self.tilt)))
        return items

    @property
    def tilted(self) -> bool:
        """Whether the sensor is tilted (a Scheimpflug lens)."""
        return self.tilt != (0.0, 0.0)

    @property
    def tilt_matrix(self) -> np.ndarray:
        """OpenCV's 3 x 3 tilt projection matrix of the sensor (identity without tilt)."""
        return tilt_matrix(*self.tilt)

    def opencv_distortion(self) -> np.ndarray:
        """The distortion vector to give OpenCV: 5 coefficients, or 14 with a tilt."""
        if not self.tilted:
            return self.distortion.copy()
        out = np.zeros(14)
        out[:5] = self.distortion
        out[12:] = self.tilt
        return out

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix, 3 x 3."""
        (fx, fy), (cx, cy) = self.focal_px, self.principal_point
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def R(self) -> np.ndarray:
        """Rotation world to camera, 3 x 3."""
        return _cv2().Rodrigues(self.rvec)[0]

    @property
    def center(self) -> np.ndarray:
        """Projection centre in world coordinates, mm."""
        return -self.R.T @ self.tvec

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction in world coordinates."""
        return self.R[2].copy()

    @property
    def focal_length(self) -> float:
        """Focal length in mm (``fx * pixel_pitch``)."""
        return self.focal_px[0] * self.pixel_pitch

    def depth(self, points: object) -> np.ndarray:
        """Distance along the optical axis, ``z`` in camera coordinates, mm."""
        P = check_points(points)
        return P @ self.R[2] + self.tvec[2]

    def project(self, points: object) -> np.ndarray:
        """Pixel coordinates ``(u, v)`` of world points.

        The model of ``cv2.projectPoints`` (Brown-Conrady distortion ``k1, k2,
        p1, p2, k3``), evaluated in numpy by :func:`project_points`: the one
        projection that rendering and weight matrices share. The tests hold it
        to OpenCV's to 1e-9 px.

        Parameters
        ----------
        points : array_like, shape (N, 3), mm

        Returns
        -------
        ndarray, shape (N, 2)
            NaN for points at or behind the camera.
        """
        return project_points(self, check_points(points))

    def back_project(self, pixels: object) -> tuple[np.ndarray, np.ndarray]:
        """Lines of sight through pixel coordinates (undistorted with ``cv2.undistortPoints``).

        Parameters
        ----------
        pixels : array_like, shape (N, 2)
            ``(u, v)`` pixel coordinates.

        Returns
        -------
        origins : ndarray, shape (N, 3)
            The projection centre, mm.
        directions : ndarray, shape (N, 3)
            Unit directions in world coordinates; ``origin + s direction`` for
            ``s > 0`` projects back onto the pixel.
        """
        uv = check_pixels(pixels)
        cv2 = _cv2()
        # 50 iterations to 1e-12: OpenCV's default of 5 leaves ~1e-3 px with distortion.
        # OpenCV 5 takes the criteria in undistortPoints, 4.x in undistortPointsIter.
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        src = uv.reshape(-1, 1, 2)
        try:
            xy = cv2.undistortPoints(src, self.K, self.opencv_distortion(), criteria=criteria)
        except (TypeError, cv2.error):
            xy = cv2.undistortPointsIter(src, self.K, self.opencv_distortion(), None, None,
                                         criteria)
        xy = xy.reshape(-1, 2)
        d_cam = np.column_stack([xy, np.ones(xy.shape[0])])
        d = d_cam @ self.R  # R^T d_cam for every row
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.repeat(self.center[None, :], uv.shape[0], axis=0), d

    def magnification(self, point: object) -> float:
        """Lateral magnification at a world point, sensor mm per world mm: ``f / z``.

        The pinhole model puts the image plane at the focal length, so an object
        at depth z along the optical axis is imaged at scale ``f / z`` (what
        :meth:`project` does).
        """
        z = float(self.depth(point)[0])
        if z <= 0:
            raise TomoreconError("point must lie in front of the camera")
        return self.focal_length / z

    # --- serialisation -----------------------------------------------------------------

    def to_dict(self) -> dict:
        """Plain values, units in the key names (see :mod:`tomorecon.io.rig_files`)."""
        out = {
            "model": "pinhole",
            "name": self.name,
            "image_size_px": [self.width, self.height],
            "focal_length_px": list(self.focal_px),
            "principal_point_px": list(self.principal_point),
            "pixel_pitch_mm": self.pixel_pitch,
            "rvec_rad": self.rvec.tolist(),
            "tvec_mm": self.tvec.tolist(),
            "distortion": self.distortion.tolist(),
        }
        if self.tilted:
            out["tilt_rad"] = list(self.tilt)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> PinholeCamera:
        """Inverse of :meth:`to_dict`; unknown keys are rejected by name."""
        allowed = {"model", "name", "image_size_px", "focal_length_px", "principal_point_px",
                   "pixel_pitch_mm", "rvec_rad", "tvec_mm", "distortion", "tilt_rad"}
        if data.get("model", "pinhole") != "pinhole":
            raise TomoreconError(f"camera: model must be 'pinhole' here, got {data['model']!r}")
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise TomoreconError(f"camera: unknown key(s) {', '.join(unknown)}; allowed: "
                                 f"{', '.join(sorted(allowed))}")
        missing = sorted({"image_size_px", "focal_length_px", "rvec_rad", "tvec_mm"} -
                         set(data))
        if missing:
            raise TomoreconError(f"camera: missing key(s) {', '.join(missing)}")
        for key, n in (("image_size_px", 2), ("focal_length_px", 2), ("principal_point_px", 2),
                       ("rvec_rad", 3), ("tvec_mm", 3), ("distortion", 5), ("tilt_rad", 2)):
            value = data.get(key, [0] * n)
            if not isinstance(value, Sequence | np.ndarray) or isinstance(value, str) or len(
                    value) != n:
                raise TomoreconError(f"camera: {key} must be a list of {n} numbers, got {value!r}")
        w, h = data["image_size_px"]
        pp = data.get("principal_point_px", [(w - 1) / 2.0, (h - 1) / 2.0])
        return cls((w, h), tuple(data["focal_length_px"]), tuple(pp), data["rvec_rad"],
                   data["tvec_mm"], data.get("distortion", [0.0] * 5),
                   data.get("pixel_pitch_mm", 0.01), data.get("name", "camera"),
                   tuple(data.get("tilt_rad", (0.0, 0.0))))


def project_points(cam: PinholeCamera, points: np.ndarray) -> np.ndarray:
    """Pixel coordinates of world points, shape (N, 2): the camera model in numpy.

    Same model as ``cv2.projectPoints`` (Brown-Conrady distortion ``k1, k2, p1,
    p2, k3``); the tests hold the two to 1e-9 px. OpenCV's Python binding always
    computes the Jacobians too, which makes it ~20x slower on the millions of
    points a weight matrix needs. NaN for points at or behind the camera.
    ``points`` must be an (N, 3) float array (mm); :meth:`PinholeCamera.project`
    checks it first.
    """
    P = np.asarray(points, dtype=np.float64)
    Xc = P @ cam.R.T + cam.tvec
    z = Xc[:, 2]
    k1, k2, p1, p2, k3 = cam.distortion
    # points on the camera plane divide by zero; they become NaN below
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = Xc[:, 0] / z, Xc[:, 1] / z
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        if cam.tilted:
            T = cam.tilt_matrix
            w = T[2, 0] * xd + T[2, 1] * yd + T[2, 2]
            xd, yd = ((T[0, 0] * xd + T[0, 1] * yd + T[0, 2]) / w,
                      (T[1, 0] * xd + T[1, 1] * yd + T[1, 2]) / w)
    (fx, fy), (cx, cy) = cam.focal_px, cam.principal_point
    uv = np.column_stack([fx * xd + cx, fy * yd + cy])
    uv[~(z > 0)] = np.nan
    return uv


def tilt_matrix(tau_x: float, tau_y: float) -> np.ndarray:
    """OpenCV's tilt projection matrix (``computeTiltProjectionMatrix``), 3 x 3.

    The sensor is rotated by ``tau_x`` about the x axis, then ``tau_y`` about
    the y axis, and the ideal image is projected onto it along the optical
    axis: normalised coordinates ``(x, y)`` map to ``(x', y')`` with
    ``(x' w, y' w, w) = T (x, y, 1)``.
    """
    cx, sx, cy, sy = np.cos(tau_x), np.sin(tau_x), np.cos(tau_y), np.sin(tau_y)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    rot_y = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    rot = rot_y @ rot_x
    proj_z = np.array([[rot[2, 2], 0.0, -rot[0, 2]], [0.0, rot[2, 2], -rot[1, 2]],
                       [0.0, 0.0, 1.0]])
    return proj_z @ rot

