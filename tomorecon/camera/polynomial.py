"""The polynomial camera model of Soloff, Adrian and Liu (1997).

A calibration that needs no physical camera at all: each image coordinate is a
polynomial in the world point, cubic in X and Y and quadratic in Z,

    u = sum_j a_j m_j(x, y, z),   v = sum_j b_j m_j(x, y, z),

over the 19 monomials :data:`TERMS` of the normalised coordinates
``(x, y, z) = (X - origin) / scale`` (normalised so the least-squares fit is well
conditioned). It absorbs lens distortion, Scheimpflug tilt and refraction through
flat windows alike, which is why most TomoPIV labs calibrate with it, and it is
valid only inside the volume it was fitted in (``origin +- scale``): outside it
the cubic terms extrapolate freely.

A pixel's line of sight has no closed form: :meth:`PolynomialCamera.back_project`
solves for the points on two planes of constant Z at the front and back of the
calibrated depth (Newton's method on the 2 x 2 system, to 1e-10 px) and joins
them. The model's "projection centre" (:attr:`PolynomialCamera.center`, used
to draw the camera and to orient lines of sight) is the least-squares meeting
point of the lines of sight of a 5 x 5 grid of pixels.

References
----------
.. [1] S. M. Soloff, R. J. Adrian, Z.-C. Liu, "Distortion compensation for
   generalized stereoscopic particle image velocimetry", Meas. Sci. Technol. 8,
   1441-1454 (1997), doi:10.1088/0957-0233/8/12/008
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from tomorecon.camera.model import CameraModelBase, check_pixels, check_points
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError

#: The 19 monomials, as exponents (of x, y, z), in coefficient order.
TERMS: tuple[tuple[int, int, int], ...] = (
    (0, 0, 0),
    (1, 0, 0), (0, 1, 0), (0, 0, 1),
    (2, 0, 0), (1, 1, 0), (0, 2, 0), (1, 0, 1), (0, 1, 1), (0, 0, 2),
    (3, 0, 0), (2, 1, 0), (1, 2, 0), (0, 3, 0), (2, 0, 1), (1, 1, 1), (0, 2, 1), (1, 0, 2),
    (0, 1, 2),
)
N_TERMS = len(TERMS)
_EXP = np.array(TERMS, dtype=np.int64)  # (19, 3)


def polynomial_terms(xyz: np.ndarray) -> np.ndarray:
    """The 19 monomials of normalised points, shape (N, 19), in :data:`TERMS` order."""
    xyz = np.asarray(xyz, dtype=np.float64)
    powers = [np.stack([np.ones(len(xyz)), c, c * c, c * c * c]) for c in xyz.T]  # 3 x (4, N)
    return (powers[0][_EXP[:, 0]] * powers[1][_EXP[:, 1]] * powers[2][_EXP[:, 2]]).T


def polynomial_term_gradients(xyz: np.ndarray) -> np.ndarray:
    """Derivatives of the monomials with respect to the normalised coordinates, (N, 19, 3)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    n = len(xyz)
    powers = [np.stack([np.ones(n), c, c * c, c * c * c]) for c in xyz.T]
    out = np.zeros((n, N_TERMS, 3))
    for axis in range(3):
        e = _EXP[:, axis]
        factors = []
        for other in range(3):
            if other == axis:
                factors.append(e[:, None] * powers[other][np.maximum(e - 1, 0)])
            else:
                factors.append(powers[other][_EXP[:, other]])
        out[:, :, axis] = (factors[0] * factors[1] * factors[2]).T
    return out


def _triple(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise TomoreconError(f"{name} must be 3 finite numbers (mm), got {value!r}")
    return arr


@dataclass(frozen=True, eq=False, repr=False)
class PolynomialCamera(CameraModelBase, CompactRepr):
    """A camera calibrated as a polynomial mapping from the volume to the image (Soloff et al.).

    Attributes
    ----------
    image_size : (int, int)
        ``(width, height)`` in pixels.
    coefficients : ndarray, shape (2, 19)
        Coefficients of u (row 0) and v (row 1), px, in :data:`TERMS` order,
        on normalised coordinates.
    origin : ndarray, shape (3,)
        Centre of the calibrated volume, mm.
    scale : ndarray, shape (3,)
        Half extent of the calibrated volume per axis, mm (``(X - origin) /
        scale`` lies in ``[-1, 1]`` inside it).
    pixel_pitch : float
        Pixel size on the sensor, mm (reporting only).
    name : str
    """

    image_size: tuple[int, int]
    coefficients: np.ndarray
    origin: np.ndarray
    scale: np.ndarray
    pixel_pitch: float = 0.01
    name: str = "camera"

    model: ClassVar[str] = "polynomial"

    def __post_init__(self) -> None:
        if not hasattr(self.image_size, "__len__") or len(self.image_size) != 2:
            raise TomoreconError(f"image_size must be 2 numbers, got {self.image_size!r}")
        w = check_int("image_size width", self.image_size[0], minimum=1)
        h = check_int("image_size height", self.image_size[1], minimum=1)
        object.__setattr__(self, "image_size", (w, h))
        c = np.asarray(self.coefficients, dtype=np.float64)
        if c.shape != (2, N_TERMS) or not np.all(np.isfinite(c)):
            raise TomoreconError(f"coefficients must be 2 x {N_TERMS} finite numbers (u and v), "
                                 f"got shape {c.shape}")
        object.__setattr__(self, "coefficients", c)
        object.__setattr__(self, "origin", _triple("origin", self.origin))
        scale = _triple("scale", self.scale)
        if np.any(scale <= 0):
            raise TomoreconError(f"scale must be 3 positive numbers (mm), got {self.scale!r}")
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "pixel_pitch",
                           check_float("pixel_pitch", self.pixel_pitch, minimum=0.0, strict=True))
        object.__setattr__(self, "name", str(self.name))

    # --- fitting -----------------------------------------------------------------------

    @classmethod
    def fit(cls, world: object, image: object, image_size: tuple[int, int], *,
            name: str = "camera", pixel_pitch: float = 0.01,
            origin: object = None, scale: object = None) -> PolynomialCamera:
        """The least-squares polynomial through calibration points.

        Parameters
        ----------
        world : array_like, shape (N, 3)
            Points of the calibration target, mm.
        image : array_like, shape (N, 2)
            Where the camera saw them, px.
        image_size : (width, height)
        origin, scale : 3 floats, optional
            The normalisation; by default the centre and half extent of the
            points' bounding box.

        Raises
        ------
        TomoreconError
            Fewer than 19 points, fewer than 3 distinct Z levels (the Z^2 terms
            are then undetermined), or a rank-deficient design (the points do
            not spread in X and Y on every level).
        """
        X = check_points(world)
        uv = check_pixels(image)
        if len(uv) != len(X):
            raise TomoreconError(f"world and image must hold the same number of points, got "
                                 f"{len(X)} and {len(uv)}")
        if len(X) < N_TERMS:
            raise TomoreconError(f"world: the polynomial model has {N_TERMS} coefficients per "
                                 f"axis and needs at least {N_TERMS} points, got {len(X)}")
        levels = np.unique(np.round(X[:, 2], 9))
        if levels.size < 3:
            raise TomoreconError(f"world: the polynomial model is quadratic in Z and needs "
                                 f"points on at least 3 Z levels, got {levels.size} "
                                 f"({', '.join(f'{z:g}' for z in levels)} mm)")
        lo, hi = X.min(axis=0), X.max(axis=0)
        origin = (lo + hi) / 2 if origin is None else _triple("origin", origin)
        scale = np.maximum((hi - lo) / 2, 1e-9) if scale is None else _triple("scale", scale)
        M = polynomial_terms((X - origin) / scale)
        rank = np.linalg.matrix_rank(M)
        if rank < N_TERMS:
            raise TomoreconError(f"world: the points determine only {rank} of the polynomial's "
                                 f"{N_TERMS} terms; spread them over X, Y and at least 3 Z levels")
        coef, *_ = np.linalg.lstsq(M, uv, rcond=None)
        return cls(tuple(image_size), coef.T, origin, scale, pixel_pitch, name)

    # --- geometry ----------------------------------------------------------------------

    def _normalised(self, P: np.ndarray) -> np.ndarray:
        return (P - self.origin) / self.scale

    def project(self, points: object) -> np.ndarray:
        """Pixel coordinates ``(u, v)`` of world points, shape (N, 2)."""
        P = check_points(points)
        return polynomial_terms(self._normalised(P)) @ self.coefficients.T

    def project_jacobian(self, points: object, **_: object) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates and their exact derivatives, px per mm: (N, 2) and (N, 2, 3)."""
        P = check_points(points)
        xyz = self._normalised(P)
        uv = polynomial_terms(xyz) @ self.coefficients.T
        G = polynomial_term_gradients(xyz)  # (N, 19, 3)
        J = np.einsum("aj,njb->nab", self.coefficients, G) / self.scale
        return uv, J

    def points_at_depth(self, pixels: object, z: float, *, tol_px: float = 1e-10,
                        max_iter: int = 50) -> np.ndarray:
        """The world points on the plane ``Z = z`` that project onto ``pixels``, (N, 3).

        Newton's method on the 2 x 2 system in (X, Y), started from the
        inversion of the model's linear part at the volume centre. Points
        that do not converge to ``tol_px`` are NaN.
        """
        uv = check_pixels(pixels)
        z = check_float("z", z)
        c0 = np.array([self.origin[0], self.origin[1], z])
        uv0, J0 = self.project_jacobian(c0)
        A = J0[0][:, :2]
        if abs(np.linalg.det(A)) < 1e-300:
            raise TomoreconError(f"camera {self.name!r}: the plane Z = {z:g} mm is seen edge-on")
        XY = c0[:2] + np.linalg.solve(A, (uv - uv0[0]).T).T
        P = np.column_stack([XY, np.full(len(uv), z)])
        done = np.zeros(len(uv), bool)
        for _ in range(max_iter):
            pred, J = self.project_jacobian(P)
            r = uv - pred
            done = np.all(np.abs(r) < tol_px, axis=1)
            if done.all():
                break
            A = J[:, :, :2]
            det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
            ok = np.abs(det) > 1e-300
            safe = np.where(ok, det, 1.0)
            dx = (A[:, 1, 1] * r[:, 0] - A[:, 0, 1] * r[:, 1]) / safe
            dy = (-A[:, 1, 0] * r[:, 0] + A[:, 0, 0] * r[:, 1]) / safe
            P[:, 0] += np.where(ok, dx, 0.0)
            P[:, 1] += np.where(ok, dy, 0.0)
        P[~done] = np.nan
        return P

    def _raw_lines(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z0, z1 = self.origin[2] - self.scale[2], self.origin[2] + self.scale[2]
        a = self.points_at_depth(uv, z0)
        b = self.points_at_depth(uv, z1)
        d = b - a
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return a, d

    @functools.cached_property
    def _centre_estimate(self) -> np.ndarray:
        u = np.linspace(0, self.width - 1, 5)
        v = np.linspace(0, self.height - 1, 5)
        uu, vv = np.meshgrid(u, v)
        a, d = self._raw_lines(np.column_stack([uu.ravel(), vv.ravel()]))
        ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(d), axis=1)
        a, d = a[ok], d[ok]
        if len(a) < 2:
            raise TomoreconError(f"camera {self.name!r}: its lines of sight could not be found")
        # minimise sum |(I - d d^T)(c - a)|^2
        Pm = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        A = Pm.sum(axis=0)
        b = np.einsum("nij,nj->i", Pm, a)
        s = np.linalg.svd(A, compute_uv=False)
        if s[-1] < 1e-9 * s[0]:  # parallel lines of sight (telecentric): a far point
            axis = d.mean(axis=0)
            axis /= np.linalg.norm(axis)
            return self.origin - axis * 100.0 * float(np.max(self.scale))
        return np.linalg.solve(A, b)

    @property
    def center(self) -> np.ndarray:
        """Where the lines of sight meet (least squares): the model's projection centre, mm."""
        return self._centre_estimate.copy()

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit line of sight through the image centre, pointing away from :attr:`center`."""
        _, d = self.back_project([[(self.width - 1) / 2, (self.height - 1) / 2]])
        return d[0]

    def back_project(self, pixels: object) -> tuple[np.ndarray, np.ndarray]:
        """Lines of sight through pixel coordinates.

        Returns
        -------
        origins : ndarray, shape (N, 3)
            The point of each line nearest :attr:`center`, mm.
        directions : ndarray, shape (N, 3)
            Unit directions pointing away from the camera; every point
            ``origin + s direction`` projects onto the pixel (to the model's
            curvature along the line, which the polynomial allows but a lens
            does not: zero for a model fitted to a pinhole camera).
        """
        uv = check_pixels(pixels)
        a, d = self._raw_lines(uv)
        c = self._centre_estimate
        s = np.einsum("ij,ij->i", c - a, d)
        origins = a + s[:, None] * d
        # point away from the camera: towards the volume centre
        flip = np.einsum("ij,ij->i", self.origin - origins, d) < 0
        d[flip] *= -1
        return origins, d

    def depth(self, points: object) -> np.ndarray:
        """Distance from :attr:`center` along :attr:`optical_axis`, mm."""
        return (check_points(points) - self.center) @ self.optical_axis

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("name", short_value(self.name, 24)),
                ("image_size", shape_text(self.image_size) + " px"),
                ("terms", str(N_TERMS)), ("origin", short_value(tuple(self.origin))),
                ("scale", short_value(tuple(self.scale)))]

    # --- serialisation -----------------------------------------------------------------

    def to_dict(self) -> dict:
        """Plain values, units in the key names (see :mod:`tomorecon.io.rig_files`)."""
        return {
            "model": "polynomial",
            "name": self.name,
            "image_size_px": [self.width, self.height],
            "pixel_pitch_mm": self.pixel_pitch,
            "origin_mm": self.origin.tolist(),
            "scale_mm": self.scale.tolist(),
            "terms": self.term_names(),
            "u_px": self.coefficients[0].tolist(),
            "v_px": self.coefficients[1].tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> PolynomialCamera:
        """Inverse of :meth:`to_dict`; unknown keys are rejected by name."""
        allowed = {"model", "name", "image_size_px", "pixel_pitch_mm", "origin_mm", "scale_mm",
                   "terms", "u_px", "v_px"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise TomoreconError(f"camera: unknown key(s) {', '.join(unknown)}; allowed: "
                                 f"{', '.join(sorted(allowed))}")
        missing = sorted({"image_size_px", "origin_mm", "scale_mm", "u_px", "v_px"} - set(data))
        if missing:
            raise TomoreconError(f"camera: missing key(s) {', '.join(missing)}")
        expected = cls.term_names()
        if "terms" in data and list(data["terms"]) != expected:
            raise TomoreconError(f"camera: terms must be {expected}, got {data['terms']!r}")
        for key, n in (("image_size_px", 2), ("origin_mm", 3), ("scale_mm", 3),
                       ("u_px", N_TERMS), ("v_px", N_TERMS)):
            value = data[key]
            if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != n:
                raise TomoreconError(f"camera: {key} must be a list of {n} numbers, got {value!r}")
        return cls(tuple(data["image_size_px"]), np.array([data["u_px"], data["v_px"]], float),
                   data["origin_mm"], data["scale_mm"], data.get("pixel_pitch_mm", 0.01),
                   data.get("name", "camera"))

    @staticmethod
    def term_names() -> list[str]:
        """The monomials' names as written in rig files (``x2y`` is X^2 Y)."""
        return ["".join(f"{a}{p}" if p > 1 else a for a, p in zip("xyz", e, strict=True) if p)
                or "1" for e in TERMS]
