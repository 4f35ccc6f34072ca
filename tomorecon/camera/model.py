"""What every camera model offers: the interface that weights, rendering and calibration use.

A camera model maps world points (mm) to pixel coordinates ``(u, v)`` (u along
columns, v along rows, pixel ``(row, col)`` centred at ``(col, row)``). Two
models implement it: :class:`~tomorecon.camera.pinhole.PinholeCamera` (OpenCV's
pinhole with lens distortion and Scheimpflug tilt) and
:class:`~tomorecon.camera.polynomial.PolynomialCamera` (the polynomial mapping
of Soloff et al. 1997). Everything downstream (weight matrices, the lab-scale
kernels, rendering, scenes, calibration) asks only for what
:class:`CameraModel` lists.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from tomorecon.core.errors import TomoreconError


def _coordinates(name: str, value: object, width: int, what: str) -> np.ndarray:
    """``value`` as a finite float64 array (N, width); one row may be given as ``width`` numbers."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == width:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != width:
        raise TomoreconError(f"{name} must have shape (N, {width}) ({what}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise TomoreconError(f"{name} must be finite")
    return arr


def check_points(points: object) -> np.ndarray:
    """World points as a finite float64 array of shape (N, 3) (or one point as 3 numbers)."""
    return _coordinates("points", points, 3, "world coordinates in mm")


def check_pixels(pixels: object) -> np.ndarray:
    """Pixel coordinates as a finite float64 array of shape (N, 2)."""
    return _coordinates("pixels", pixels, 2, "u, v in px")


@runtime_checkable
class CameraModel(Protocol):
    """A calibrated camera: project, differentiate, look back along a pixel, serialise."""

    model: str
    name: str
    image_size: tuple[int, int]
    pixel_pitch: float

    @property
    def width(self) -> int: ...

    @property
    def height(self) -> int: ...

    @property
    def shape(self) -> tuple[int, int]: ...

    @property
    def n_pixels(self) -> int: ...

    @property
    def center(self) -> np.ndarray: ...

    @property
    def optical_axis(self) -> np.ndarray: ...

    def project(self, points: object) -> np.ndarray: ...

    def project_jacobian(self, points: object) -> tuple[np.ndarray, np.ndarray]: ...

    def back_project(self, pixels: object) -> tuple[np.ndarray, np.ndarray]: ...

    def to_dict(self) -> dict: ...


class CameraModelBase:
    """Shared parts of the camera models (sizes, pixel grid, a numerical Jacobian)."""

    image_size: tuple[int, int]

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @property
    def shape(self) -> tuple[int, int]:
        """Image array shape ``(height, width)``."""
        return (self.image_size[1], self.image_size[0])

    @property
    def n_pixels(self) -> int:
        return self.image_size[0] * self.image_size[1]

    def pixel_centers(self) -> np.ndarray:
        """``(u, v)`` of every pixel, in C order of an image of shape (height, width)."""
        v, u = np.mgrid[0:self.height, 0:self.width]
        return np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)

    def project_jacobian(self, points: object, *, step_mm: float = 1e-3
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates and their derivatives with respect to the world point.

        Central differences of :meth:`project` over ``+-step_mm`` (truncation
        error ``O(step^2)`` times the third derivative: about 1e-9 px/mm for the
        pinhole model at 1e-3 mm). Models with a closed form override it.

        Returns
        -------
        uv : ndarray, shape (N, 2)
        J : ndarray, shape (N, 2, 3)
            ``J[i, a, b] = d uv[i, a] / d X[i, b]``, px per mm.
        """
        P = check_points(points)
        n = P.shape[0]
        offsets = np.eye(3) * step_mm
        stacked = np.concatenate([P] + [P + d for d in offsets] + [P - d for d in offsets])
        uv_all = self.project(stacked).reshape(7, n, 2)
        J = (uv_all[1:4] - uv_all[4:7]) / (2.0 * step_mm)  # (3, n, 2)
        return uv_all[0], np.transpose(J, (1, 2, 0))

    def pixel_size_at(self, points: object) -> np.ndarray:
        """The world size of one pixel at each point, mm: ``1 / sqrt(s1 s2)`` of the Jacobian.

        ``s1, s2`` are the singular values of the 2 x 3 Jacobian (px/mm), so the
        value is the edge of the square in a plane facing the camera that
        images onto one pixel's area.
        """
        _, J = self.project_jacobian(points)
        s = np.linalg.svd(J, compute_uv=False)
        return 1.0 / np.sqrt(s[:, 0] * s[:, 1])
