"""Calibrating cameras from target correspondences: pinhole (OpenCV) and polynomial fits.

A calibration target (a dot grid traversed to several Z positions, or a plate
with two levels) gives, per camera, world points ``(N, 3)`` in mm, the image
points where the camera saw them ``(N, 2)`` in px, and a label per point
naming the plane (view or level) it belongs to. :func:`calibrate_camera` fits
one camera model to them and reports the fit: the RMS reprojection error over
all points and per plane, and the residuals. :func:`calibrate_rig` does it for
every camera of a rig and records what was done in the rig's ``provenance``.

Conventions
-----------
* Residuals are *measured minus model*, px.
* An RMS is ``sqrt(mean(|r|^2))`` over points, ``|r|`` the length of a
  point's 2-D residual: the figure OpenCV's ``calibrateCamera`` returns.
"""

from __future__ import annotations

import datetime
import math
import re
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np

from tomorecon.camera.pinhole import PinholeCamera, _cv2
from tomorecon.core.checks import as_real_array, check_bool, check_float
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError

__all__ = [
    "DISTORTION_TERMS",
    "CameraCalibration",
    "RigCalibration",
    "calibrate_camera",
    "calibrate_rig",
    "decompose_projection_matrix",
    "direct_linear_transform",
]

Model = Literal["pinhole", "polynomial"]
MODELS = ("pinhole", "polynomial")

#: OpenCV's five Brown-Conrady coefficients, in the order of ``PinholeCamera.distortion``.
DISTORTION_TERMS = ("k1", "k2", "p1", "p2", "k3")

#: Coefficients of the Soloff polynomial per image axis (cubic in X, Y, quadratic in Z).
N_POLYNOMIAL_TERMS = 19

#: A point within this distance of the model is never an outlier, px. Gross
#: outliers (a dot matched to the wrong grid node, merged with a neighbour or a
#: speck) miss by a good part of the dot spacing; below 0.1 px a residual is
#: what labs accept as calibration error, and dropping it would hide the
#: model's error (a polynomial's at the corners of a distorted image) rather
#: than bad data.
OUTLIER_FLOOR_PX = 0.1

#: Rounds of the robust refit (fit, drop points beyond the threshold, refit).
MAX_ROBUST_ROUNDS = 5

# Levenberg-Marquardt stopping rule for cv2.calibrateCamera: OpenCV's default
# of 30 iterations stops tilted fits short of the optimum.
_LM_ITERATIONS = 500

# Largest tilt angle the DLT's principal point may suggest as a start, rad (about 17 deg).
_MAX_TILT_GUESS = 0.3

# Relative size of the third singular value of the centred world points below
# which they are taken as coplanar.
_COPLANAR = 1e-9


# --- results -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class CameraCalibration(CompactRepr):
    """One camera fitted to target correspondences, and how well it fits.

    Attributes
    ----------
    camera : PinholeCamera or PolynomialCamera
        The fitted camera.
    model : {"pinhole", "polynomial"}
    rms_px : float
        RMS reprojection error over the points kept (the inliers), px.
    rms_per_plane : dict
        ``{plane label: RMS}`` over the inliers of each plane, px, in the order
        the labels first appear (a plane with no inlier left is absent).
    residuals : ndarray, shape (N, 2)
        Measured minus model, px, for every point (outliers included).
    world : ndarray, shape (N, 3)
        The world points, mm.
    image : ndarray, shape (N, 2)
        The measured image points, px.
    planes : ndarray, shape (N,)
        The plane label of every point.
    inliers : ndarray of bool, shape (N,)
        The points the final fit used; the others were dropped as outliers.
    options : dict
        The options of the fit (distortion terms, tilt, tied focal lengths,
        outlier threshold).
    """

    camera: object
    model: str
    rms_px: float
    rms_per_plane: dict
    residuals: np.ndarray
    world: np.ndarray
    image: np.ndarray
    planes: np.ndarray
    inliers: np.ndarray
    options: dict = field(default_factory=dict)

    _repr_fields: ClassVar[tuple[str, ...]] = ("model", "rms_px", "n_points", "n_outliers",
                                               "n_planes")

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise TomoreconError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        n = np.asarray(self.world).shape[0]
        for key, shape in (("world", (n, 3)), ("image", (n, 2)), ("residuals", (n, 2)),
                           ("planes", (n,)), ("inliers", (n,))):
            arr = np.asarray(getattr(self, key))
            if arr.shape != shape:
                raise TomoreconError(f"{key} must have shape {shape}, got {arr.shape}")
        object.__setattr__(self, "inliers", np.asarray(self.inliers, dtype=bool))
        object.__setattr__(self, "rms_px", check_float("rms_px", self.rms_px, minimum=0.0))

    @property
    def name(self) -> str:
        """The camera's name."""
        return self.camera.name

    @property
    def n_points(self) -> int:
        """Number of correspondences given (outliers included)."""
        return int(self.world.shape[0])

    @property
    def n_outliers(self) -> int:
        """Number of points the robust refit dropped."""
        return int(np.count_nonzero(~self.inliers))

    @property
    def n_planes(self) -> int:
        return len(self.rms_per_plane)

    @property
    def max_error_px(self) -> float:
        """Largest residual length over the inliers, px."""
        r = np.linalg.norm(self.residuals[self.inliers], axis=1)
        return float(r.max()) if r.size else 0.0


@dataclass(frozen=True, eq=False, repr=False)
class RigCalibration(CompactRepr):
    """Every camera of a rig calibrated: the rig (with its provenance) and each fit.

    Attributes
    ----------
    rig : CameraRig
        The fitted cameras; ``rig.provenance`` records the fit.
    calibrations : tuple of CameraCalibration
        One per camera, in the rig's order.
    """

    rig: object
    calibrations: tuple

    _repr_fields: ClassVar[tuple[str, ...]] = ("rig", "rms_px")

    def __post_init__(self) -> None:
        cals = tuple(self.calibrations)
        if not cals or not all(isinstance(c, CameraCalibration) for c in cals):
            raise TomoreconError("calibrations must be one CameraCalibration per camera")
        if len(cals) != len(self.rig):
            raise TomoreconError(f"calibrations: {len(cals)} fits for {len(self.rig)} cameras")
        object.__setattr__(self, "calibrations", cals)

    @property
    def rms_px(self) -> tuple[float, ...]:
        """RMS reprojection error per camera, px."""
        return tuple(c.rms_px for c in self.calibrations)

    def __getitem__(self, i: int) -> CameraCalibration:
        return self.calibrations[i]

    def __len__(self) -> int:
        return len(self.calibrations)

    def __iter__(self):
        return iter(self.calibrations)


# --- the direct linear transform ---------------------------------------------------------


def _normalising_transform(points: np.ndarray) -> np.ndarray:
    """Hartley's similarity: centroid to the origin, mean distance to sqrt(dim)."""
    dim = points.shape[1]
    centroid = points.mean(axis=0)
    spread = np.mean(np.linalg.norm(points - centroid, axis=1))
    if not spread > 0:
        raise TomoreconError("points must not all coincide")
    s = math.sqrt(dim) / spread
    T = np.eye(dim + 1)
    T[:dim, :dim] *= s
    T[:dim, dim] = -s * centroid
    return T


def direct_linear_transform(world: object, image: object) -> np.ndarray:
    """The 3 x 4 camera matrix ``P`` with ``(u w, v w, w) = P (X, Y, Z, 1)``, by DLT.

    The direct linear transform solves the 11 parameters of a projective camera
    from at least 6 non-coplanar points by linear least squares, with
    Hartley's normalisation of both point sets so that the system is well
    conditioned. Lens distortion is ignored: the result is meant as the initial
    guess of a nonlinear fit, or as the camera itself for distortion-free
    points.

    Parameters
    ----------
    world : array_like, shape (N, 3)
        World points, mm; N >= 6, not all in one plane.
    image : array_like, shape (N, 2)
        Their image points, px.

    Returns
    -------
    ndarray, shape (3, 4)
        Scaled to unit Frobenius norm, with ``det(P[:, :3]) > 0``.

    Raises
    ------
    TomoreconError
        For fewer than 6 points, coplanar points, shapes that disagree or
        values that are not finite.

    References
    ----------
    .. [1] Abdel-Aziz, Y. I. and Karara, H. M. (1971/2015). Direct linear
       transformation from comparator coordinates into object space coordinates
       in close-range photogrammetry. Photogramm. Eng. Remote Sens. 81(2),
       103-107. doi:10.14358/PERS.81.2.103
    .. [2] Hartley, R. I. (1997). In defense of the eight-point algorithm. IEEE
       Trans. Pattern Anal. Mach. Intell. 19(6), 580-593. doi:10.1109/34.601246
    """
    X, uv = _check_pair(world, image)
    if X.shape[0] < 6:
        raise TomoreconError(f"world: the DLT needs at least 6 points, got {X.shape[0]}")
    if _coplanar(X):
        raise TomoreconError("world: the DLT needs points that are not all in one plane "
                             "(several Z planes or a two-level target)")
    Tw, Ti = _normalising_transform(X), _normalising_transform(uv)
    Xh = np.column_stack([X, np.ones(len(X))]) @ Tw.T
    xh = np.column_stack([uv, np.ones(len(uv))]) @ Ti.T
    n = len(X)
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xh
    A[0::2, 8:12] = -xh[:, :1] * Xh
    A[1::2, 4:8] = Xh
    A[1::2, 8:12] = -xh[:, 1:2] * Xh
    _, s, vt = np.linalg.svd(A, full_matrices=False)
    if s[-2] <= 1e-12 * s[0]:
        raise TomoreconError("world: the points do not determine a camera (degenerate layout)")
    P = np.linalg.solve(Ti, vt[-1].reshape(3, 4)) @ Tw
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    return P / np.linalg.norm(P)


def decompose_projection_matrix(P: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``P = s K [R | t]``: intrinsics, rotation and translation of a camera matrix.

    An RQ decomposition of ``P[:, :3]`` with the signs fixed so that ``K`` has
    a positive diagonal and ``R`` is a proper rotation; ``K`` is scaled to
    ``K[2, 2] = 1``.

    Parameters
    ----------
    P : array_like, shape (3, 4)
        A finite camera matrix (any scale and sign) whose left 3 x 3 block is
        invertible.

    Returns
    -------
    K : ndarray, shape (3, 3)
        Upper triangular, positive diagonal, ``K[2, 2] = 1``; ``K[0, 1]`` is
        the skew.
    R : ndarray, shape (3, 3)
        Rotation, world to camera, ``det(R) = +1``.
    t : ndarray, shape (3,)
        Translation, mm: camera coordinates are ``R X + t``.

    References
    ----------
    .. [1] Hartley, R. and Zisserman, A. (2004). Multiple View Geometry in
       Computer Vision, 2nd ed., section 6.2.4. Cambridge University Press.
       doi:10.1017/CBO9780511811685
    """
    P = as_real_array("P", P)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise TomoreconError(f"P must be a finite 3 x 4 matrix, got shape {P.shape}")
    M = P[:, :3]
    if abs(np.linalg.det(M)) <= 1e-12 * np.linalg.norm(M) ** 3:
        raise TomoreconError("P: its left 3 x 3 block is singular (not a finite camera)")
    if np.linalg.det(M) < 0:  # the overall sign of a homogeneous P is free
        P, M = -P, -M
    # RQ from QR of the row-reversed transpose: M = K R
    flip = np.eye(3)[::-1]
    q, r = np.linalg.qr((flip @ M).T)
    K = flip @ r.T @ flip
    R = flip @ q.T
    signs = np.diag(np.sign(np.diag(K)))
    K, R = K @ signs, signs @ R  # signs @ signs = I
    if np.linalg.det(R) < 0:  # cannot happen with det(M) > 0 and a positive diagonal
        raise TomoreconError("P: no proper rotation fits (left-handed camera)")
    t = np.linalg.solve(K, P[:, 3])  # P = K [R | t] before K is normalised
    return K / K[2, 2], R, t


# --- checks ------------------------------------------------------------------------------


def _check_pair(world: object, image: object) -> tuple[np.ndarray, np.ndarray]:
    X = as_real_array("world", world)
    uv = as_real_array("image", image)
    if X.ndim != 2 or X.shape[1] != 3:
        raise TomoreconError(f"world must have shape (N, 3) (mm), got {X.shape}")
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise TomoreconError(f"image must have shape (N, 2) (px), got {uv.shape}")
    if uv.shape[0] != X.shape[0]:
        raise TomoreconError(f"image: {uv.shape[0]} points for {X.shape[0]} world points")
    if not np.all(np.isfinite(X)):
        raise TomoreconError("world must be finite (no NaN or inf)")
    if not np.all(np.isfinite(uv)):
        raise TomoreconError("image must be finite (no NaN or inf)")
    return X, uv


def _coplanar(X: np.ndarray) -> bool:
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    return bool(s[0] == 0 or s[-1] <= _COPLANAR * s[0])


def _distinct_levels(z: np.ndarray) -> int:
    scale = max(float(np.ptp(z)), float(np.max(np.abs(z))), 1.0)
    return int(np.unique(np.round(z / (1e-9 * scale))).size)


def _check_planes(plane: object, n: int) -> np.ndarray:
    if plane is None:
        return np.zeros(n, dtype=np.int64)
    if isinstance(plane, str | bytes):
        raise TomoreconError("plane must be one label per point, got a string")
    labels = np.asarray(plane)
    if labels.shape != (n,):
        raise TomoreconError(f"plane must hold one label per point, shape ({n},), "
                             f"got {labels.shape}")
    if labels.dtype.kind == "f" and not np.all(np.isfinite(labels)):
        raise TomoreconError("plane labels must be finite")
    return labels


def parse_distortion(distortion: str) -> tuple[str, ...]:
    """``"k1k2"``, ``"k1,k2,p1,p2"``, ``"none"`` as the tuple of terms to free."""
    if not isinstance(distortion, str):
        raise TomoreconError(f"distortion must be a string such as 'k1k2', got {distortion!r}")
    text = distortion.strip().lower()
    if text in ("", "none"):
        return ()
    tokens = re.findall(r"k[123]|p[12]", text)
    rest = re.sub(r"k[123]|p[12]|[,+\s]", "", text)
    if rest or len(set(tokens)) != len(tokens):
        raise TomoreconError(f"distortion must name distinct terms among "
                             f"{', '.join(DISTORTION_TERMS)} (for example 'k1k2') or 'none', "
                             f"got {distortion!r}")
    if ("p1" in tokens) != ("p2" in tokens):
        raise TomoreconError(f"distortion: OpenCV frees p1 and p2 together, got {distortion!r}")
    return tuple(t for t in DISTORTION_TERMS if t in tokens)


def _image_size(image_size: object) -> tuple[int, int]:
    if not isinstance(image_size, Sequence | np.ndarray) or isinstance(image_size, str) or len(
            image_size) != 2:
        raise TomoreconError(f"image_size must be (width, height) in px, got {image_size!r}")
    out = []
    for v in image_size:
        if isinstance(v, bool) or not float(v).is_integer() or v < 1:
            raise TomoreconError(f"image_size must be two integers >= 1, got {image_size!r}")
        out.append(int(v))
    return out[0], out[1]


# --- fits --------------------------------------------------------------------------------


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1)))) if len(r) else 0.0


def _fit_pinhole(X, uv, image_size, *, free, tilt, equal_focal, initial, pixel_pitch, name):
    cv2 = _cv2()
    if initial is not None:
        K0 = initial.K.copy()
        d0 = np.zeros(14)
        d0[:5] = initial.distortion
        d0[12:] = initial.tilt
        starts = [(K0, d0)]
    else:
        K0, _, _ = decompose_projection_matrix(direct_linear_transform(X, uv))
        K0[0, 1] = 0.0  # OpenCV's model has no skew
        d0 = np.zeros(14)
        centre = ((image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0)
        # A second start at the image centre: over a narrow field of view the
        # principal point trades against the rotation, and from the DLT's (moved by
        # noise) the refinement can settle in a worse minimum (measured: 0.13 px
        # RMS instead of 0.07 on one distorted camera); the better fit is kept.
        Kc = K0.copy()
        Kc[0, 2], Kc[1, 2] = centre
        starts = [(Kc, d0.copy())]
        if tilt:
            # A tilted sensor acts, to first order, as a principal point shifted by
            # (f tau_y, -f tau_x) (the Scheimpflug condition), and the DLT sees that
            # shift: start from the image centre and put the shift into the tilt.
            # (a Scheimpflug tilt is a few degrees: a wilder guess is noise, clipped)
            d0[13] = np.clip((K0[0, 2] - centre[0]) / K0[0, 0], -_MAX_TILT_GUESS, _MAX_TILT_GUESS)
            d0[12] = np.clip(-(K0[1, 2] - centre[1]) / K0[1, 1], -_MAX_TILT_GUESS,
                             _MAX_TILT_GUESS)
            K0[0, 2], K0[1, 2] = centre
            starts = [(K0, d0)]
        elif 0 <= K0[0, 2] <= image_size[0] - 1 and 0 <= K0[1, 2] <= image_size[1] - 1:
            # (noise can move the DLT's principal point outside the image, where
            # OpenCV refuses to start: then the centre is the only start)
            starts.insert(0, (K0, d0))
    for K_start, _ in starts:
        if equal_focal:
            K_start[0, 0] = K_start[1, 1] = 0.5 * (K_start[0, 0] + K_start[1, 1])
    flags = cv2.CALIB_USE_INTRINSIC_GUESS
    for term, flag in (("k1", cv2.CALIB_FIX_K1), ("k2", cv2.CALIB_FIX_K2),
                       ("k3", cv2.CALIB_FIX_K3)):
        if term not in free:
            flags |= flag
    if "p1" not in free:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    if tilt:
        flags |= cv2.CALIB_TILTED_MODEL
    if equal_focal:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, _LM_ITERATIONS,
                np.finfo(np.float64).eps)
    # float64 points: OpenCV 5 keeps them (float32 would cost ~1e-5 px at 1000 px)
    obj = [np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 1, 3)]
    img = [np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 1, 2)]
    best, error = None, None
    for K_start, d_start in starts:
        # the fixed terms stay at the guess: zero, or the initial camera's
        dist0 = d_start if tilt else d_start[:5].copy()
        try:
            fit = cv2.calibrateCamera(obj, img, image_size, K_start, dist0, flags=flags,
                                      criteria=criteria)
        except cv2.error as exc:
            error = exc
            continue
        if np.isfinite(fit[0]) and (best is None or fit[0] < best[0]):
            best = fit
    if best is None:
        detail = "" if error is None else f" ({str(error).strip().splitlines()[-1]})"
        raise TomoreconError(f"world: OpenCV could not fit a pinhole camera to these "
                             f"points{detail}")
    _, K, dist, rvecs, tvecs = best
    dist = np.asarray(dist, dtype=np.float64).ravel()
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(dist))):
        raise TomoreconError("world: the pinhole fit diverged (check the correspondences)")
    tau = (float(dist[12]), float(dist[13])) if tilt else (0.0, 0.0)
    if tilt and np.any(dist[5:12] != 0):  # k4..k6, s1..s4 are fixed at zero
        raise RuntimeError(f"OpenCV freed coefficients it was told to fix: {dist[5:12]}")
    cam = PinholeCamera(image_size=image_size, focal_px=(float(K[0, 0]), float(K[1, 1])),
                        principal_point=(float(K[0, 2]), float(K[1, 2])),
                        rvec=np.asarray(rvecs[0], dtype=np.float64).ravel(),
                        tvec=np.asarray(tvecs[0], dtype=np.float64).ravel(),
                        distortion=dist[:5], pixel_pitch=pixel_pitch, name=name, tilt=tau)
    _check_same_model(cam, X, K, dist, rvecs[0], tvecs[0])
    return cam


def _check_same_model(cam, X, K, dist, rvec, tvec) -> None:
    """The converted camera must project as OpenCV's fitted parameters do (to 1e-6 px)."""
    cv2 = _cv2()
    ref = cv2.projectPoints(X.reshape(-1, 1, 3), np.asarray(rvec, dtype=np.float64),
                            np.asarray(tvec, dtype=np.float64), K, dist)[0].reshape(-1, 2)
    ours = cam.project(X)
    if not np.allclose(ours, ref, rtol=0.0, atol=1e-6, equal_nan=True):
        raise RuntimeError(f"camera conversion from OpenCV's fit is inexact: "
                           f"{np.nanmax(np.abs(ours - ref)):.3g} px")


def _fit_polynomial(X, uv, image_size, *, pixel_pitch, name):
    from tomorecon.camera.polynomial import PolynomialCamera

    return PolynomialCamera.fit(X, uv, image_size, name=name, pixel_pitch=pixel_pitch)


def calibrate_camera(world: object, image: object, image_size: tuple[int, int], *,
                     model: Model = "pinhole", plane: object = None, tilt: bool = False,
                     distortion: str = "k1k2", equal_focal: bool = False,
                     initial: PinholeCamera | None = None,
                     outlier_sigma: float | None = 5.0, pixel_pitch: float = 0.01,
                     name: str = "camera") -> CameraCalibration:
    """Fit a camera model to target correspondences and report the fit.

    Parameters
    ----------
    world : array_like, shape (N, 3)
        Target points, mm.
    image : array_like, shape (N, 2)
        Where the camera saw them, px.
    image_size : (int, int)
        ``(width, height)``, px.
    model : {"pinhole", "polynomial"}
        ``"pinhole"``: OpenCV's pinhole model with lens distortion (and, with
        ``tilt``, a tilted sensor), fitted by ``cv2.calibrateCamera``
        (Levenberg-Marquardt) from a DLT initial guess.
        ``"polynomial"``: Soloff et al.'s polynomial, cubic in X and Y and
        quadratic in Z, 19 coefficients per image axis, fitted by linear least
        squares (:meth:`PolynomialCamera.fit`).
    plane : array_like, shape (N,), optional
        A label per point (the view or target level it belongs to), for the
        RMS per plane. By default all points form one plane, labelled 0.
    tilt : bool
        Pinhole only: fit a Scheimpflug (tilted-sensor) lens, OpenCV's
        ``CALIB_TILTED_MODEL`` with angles ``tau_x, tau_y``.
    distortion : str
        Pinhole only: which of ``k1, k2, p1, p2, k3`` to fit (the others stay
        zero, or at ``initial``'s values), as ``"k1k2"``, ``"k1k2p1p2k3"``,
        ``"none"``... The default ``"k1k2"``: the lenses of PIV cameras
        distort little and mostly radially, and a target that covers part of
        the frame cannot tell ``k3`` and the tangential terms from the
        principal point and the sensor tilt: freed, they fit the detection
        noise and extrapolate badly outside the dots' hull.
    equal_focal : bool
        Pinhole only: tie ``fx = fy`` (square pixels). Default: both free.
    initial : PinholeCamera, optional
        Pinhole only: the initial guess of intrinsics and distortion instead
        of the DLT's (the terms not freed by ``distortion`` stay at its
        values); needed when all points lie in one plane. One plane fixes the
        mapping of that plane only: off it, a narrow-angle camera's focal
        length and distance trade against each other, so fit such a target
        with ``equal_focal=True`` and ``distortion="none"`` at most.
    outlier_sigma : float or None
        Robust refit: drop points whose residual exceeds ``outlier_sigma``
        times the residuals' robust standard deviation per axis (1.4826 times
        the median absolute residual component), and never closer than
        :data:`OUTLIER_FLOOR_PX`; refit and repeat until nothing changes.
        None fits once with every point.
    pixel_pitch : float
        Pixel size, mm (not determined by a calibration; kept on the camera).
    name : str
        The camera's name.

    Returns
    -------
    CameraCalibration

    Raises
    ------
    TomoreconError
        For shapes that disagree, values that are not finite, fewer points
        than the model has parameters, coplanar points for the pinhole without
        ``initial``, fewer than 3 distinct Z levels for the polynomial (its
        quadratic Z terms), or options that do not apply to the model.

    Notes
    -----
    The pinhole fit starts from the DLT (:func:`direct_linear_transform`)
    decomposed into K, R and t (:func:`decompose_projection_matrix`), with the
    skew set to zero, and refines intrinsics, distortion, tilt and pose with
    ``cv2.calibrateCamera`` (flag ``CALIB_USE_INTRINSIC_GUESS``: a non-planar
    target gives one view, which OpenCV cannot initialise itself). The skew
    stays zero, OpenCV's model having none. The fitted camera is checked to
    project as OpenCV's fitted parameters do.

    References
    ----------
    .. [1] Zhang, Z. (2000). A flexible new technique for camera calibration.
       IEEE Trans. Pattern Anal. Mach. Intell. 22(11), 1330-1334.
       doi:10.1109/34.888718
    .. [2] Soloff, S. M., Adrian, R. J. and Liu, Z.-C. (1997). Distortion
       compensation for generalized stereoscopic particle image velocimetry.
       Meas. Sci. Technol. 8(12), 1441-1454. doi:10.1088/0957-0233/8/12/008
    .. [3] Louhichi, H., Fournel, T., Lavest, J. M. and Ben Aissia, H. (2007).
       Self-calibration of Scheimpflug cameras: an easy protocol. Meas. Sci.
       Technol. 18(8), 2616-2622. doi:10.1088/0957-0233/18/8/037
    """
    if model not in MODELS:
        raise TomoreconError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    X, uv = _check_pair(world, image)
    size = _image_size(image_size)
    labels = _check_planes(plane, X.shape[0])
    tilt = check_bool("tilt", tilt)
    equal_focal = check_bool("equal_focal", equal_focal)
    free = parse_distortion(distortion)
    pixel_pitch = check_float("pixel_pitch", pixel_pitch, minimum=0.0, strict=True)
    if not isinstance(name, str):
        raise TomoreconError(f"name must be a string, got {name!r}")
    if outlier_sigma is not None:
        outlier_sigma = check_float("outlier_sigma", outlier_sigma, minimum=1.0)
    if initial is not None and not isinstance(initial, PinholeCamera):
        raise TomoreconError(f"initial must be a PinholeCamera, got {type(initial).__name__}")
    n = X.shape[0]
    if model == "pinhole":
        n_params = 6 + (3 if equal_focal else 4) + len(free) + (2 if tilt else 0)
        n_min = max(6, math.ceil(n_params / 2) + 1)
        if n < n_min:
            raise TomoreconError(f"world: a pinhole camera with these options has {n_params} "
                                 f"parameters; give at least {n_min} points, got {n}")
        if initial is None and _coplanar(X):
            raise TomoreconError("world: the points all lie in one plane; a pinhole fit "
                                 "without an initial camera needs several Z planes or a "
                                 "two-level target")

        def fit(mask):
            return _fit_pinhole(X[mask], uv[mask], size, free=free, tilt=tilt,
                                equal_focal=equal_focal, initial=initial,
                                pixel_pitch=pixel_pitch, name=name)
        options = {"distortion": "".join(free) or "none", "tilt": tilt,
                   "equal_focal": equal_focal}
    else:
        if tilt or distortion != "k1k2" or equal_focal or initial is not None:
            which = ("tilt" if tilt else "distortion" if distortion != "k1k2" else
                     "equal_focal" if equal_focal else "initial")
            raise TomoreconError(f"{which}: applies to the pinhole model only")
        n_min = N_POLYNOMIAL_TERMS
        if n < n_min:
            raise TomoreconError(f"world: the polynomial has {N_POLYNOMIAL_TERMS} coefficients "
                                 f"per image axis; give at least {n_min} points, got {n}")
        if _distinct_levels(X[:, 2]) < 3:
            raise TomoreconError("world: the polynomial is quadratic in Z and needs points on "
                                 "at least 3 distinct Z levels")

        def fit(mask):
            return _fit_polynomial(X[mask], uv[mask], size, pixel_pitch=pixel_pitch, name=name)
        options = {}
    options["outlier_sigma"] = outlier_sigma

    inliers = np.ones(n, dtype=bool)
    cam = fit(inliers)
    residuals = uv - cam.project(X)
    if outlier_sigma is not None:
        for _ in range(MAX_ROBUST_ROUNDS):
            sigma = 1.4826 * float(np.median(np.abs(residuals[inliers])))
            threshold = max(outlier_sigma * sigma, OUTLIER_FLOOR_PX)
            keep = np.linalg.norm(residuals, axis=1) <= threshold  # NaN is dropped too
            if np.array_equal(keep, inliers):
                break
            if np.count_nonzero(keep) < max(n_min, n // 2):
                raise TomoreconError(f"image: the robust fit would drop "
                                     f"{n - np.count_nonzero(keep)} of {n} points as outliers; "
                                     f"check the correspondences (or pass outlier_sigma=None)")
            inliers = keep
            cam = fit(inliers)
            residuals = uv - cam.project(X)
    if not np.all(np.isfinite(residuals[inliers])):
        raise TomoreconError("world: the fitted camera cannot project some target points "
                             "(they lie behind it); check the correspondences")
    per_plane = {}
    for label in dict.fromkeys(labels.tolist()):
        mask = (labels == label) & inliers
        if np.any(mask):  # a plane whose every point was dropped has no RMS
            per_plane[label] = _rms(residuals[mask])
    return CameraCalibration(camera=cam, model=model, rms_px=_rms(residuals[inliers]),
                             rms_per_plane=per_plane, residuals=residuals, world=X, image=uv,
                             planes=labels, inliers=inliers, options=options)


# --- rigs --------------------------------------------------------------------------------


def _correspondence(name: str, value: object) -> tuple[object, object, object]:
    """``(world, image, plane)`` from a tuple, a mapping or an object with attributes."""
    if isinstance(value, Mapping):
        unknown = sorted(set(value) - {"world", "image", "plane"})
        if unknown:
            raise TomoreconError(f"matches[{name!r}]: unknown key(s) {', '.join(unknown)}; "
                                 f"allowed: image, plane, world")
        if "world" not in value or "image" not in value:
            raise TomoreconError(f"matches[{name!r}]: needs keys world and image")
        return value["world"], value["image"], value.get("plane")
    if isinstance(value, tuple | list) and len(value) in (2, 3):
        return value[0], value[1], value[2] if len(value) == 3 else None
    if hasattr(value, "world") and hasattr(value, "image"):
        return value.world, value.image, getattr(value, "plane", None)
    raise TomoreconError(f"matches[{name!r}] must be (world, image[, plane]), a mapping with "
                         f"those keys, or an object with .world and .image")


def _per_camera(what: str, value: object, names: list[str], is_single) -> list:
    if isinstance(value, Mapping):
        missing = [n for n in names if n not in value]
        if missing:
            raise TomoreconError(f"{what}: no entry for camera(s) {', '.join(missing)}")
        return [value[n] for n in names]
    if is_single(value):
        return [value] * len(names)
    if isinstance(value, Sequence) and len(value) == len(names):
        return list(value)
    raise TomoreconError(f"{what} must be one value, one per camera or a mapping by camera "
                         f"name, got {value!r}")


def _label_text(label: Hashable) -> str:
    return str(label)


def calibrate_rig(matches: Mapping[str, object] | Sequence[object],
                  image_sizes: object, *, model: Model = "pinhole",
                  pixel_pitch: object = 0.01, target: str | None = None,
                  date: str | None = None, **options) -> RigCalibration:
    """Calibrate every camera of a rig from its correspondences.

    Parameters
    ----------
    matches : mapping or sequence
        Per camera (a mapping by camera name, or a sequence named ``cam1``,
        ``cam2``...): ``(world, image)`` or ``(world, image, plane)``, a
        mapping with those keys, or an object with ``.world``, ``.image`` and
        optionally ``.plane`` attributes; as :func:`calibrate_camera`.
    image_sizes : (width, height), sequence or mapping
        One size for all cameras, one per camera, or a mapping by name.
    model : {"pinhole", "polynomial"}
    pixel_pitch : float, sequence or mapping
        mm; one for all cameras, one per camera, or a mapping by name.
    target : str, optional
        The target file the correspondences came from, for the provenance.
    date : str, optional
        When the calibration was made (ISO 8601), for the provenance; by
        default now, in UTC, to the second.
    **options
        Passed to :func:`calibrate_camera` (``tilt``, ``distortion``,
        ``equal_focal``, ``outlier_sigma``).

    Returns
    -------
    RigCalibration
        ``rig.provenance`` records the fit in keys TOML can hold:
        ``calibration_model``, ``calibration_date``, ``calibration_target``
        (when given), the options (``calibration_distortion``,
        ``calibration_tilt``, ``calibration_equal_focal``,
        ``calibration_outlier_sigma``, pinhole only where they apply), and per
        camera, in the rig's order, ``calibration_cameras``,
        ``calibration_n_points``, ``calibration_n_outliers``,
        ``calibration_n_planes``, ``calibration_rms_px``; and per camera
        ``calibration_planes_<name>`` (the plane labels as text) with
        ``calibration_rms_per_plane_px_<name>`` (the RMS of each, px).
    """
    from tomorecon.camera.rig import CameraRig

    unknown = sorted(set(options) - {"tilt", "distortion", "equal_focal", "outlier_sigma"})
    if unknown:
        raise TomoreconError(f"unknown option(s) {', '.join(unknown)}; allowed: distortion, "
                             f"equal_focal, outlier_sigma, tilt")
    if isinstance(matches, Mapping):
        names = [str(k) for k in matches]
        values = list(matches.values())
    elif isinstance(matches, Sequence) and not isinstance(matches, str):
        names = [f"cam{k + 1}" for k in range(len(matches))]
        values = list(matches)
    else:
        raise TomoreconError(f"matches must be a mapping by camera name or a sequence, got "
                             f"{type(matches).__name__}")
    if not names:
        raise TomoreconError("matches: no cameras")
    if len(set(names)) != len(names):
        raise TomoreconError(f"matches: camera names must be distinct, got {names}")
    sizes = _per_camera("image_sizes", image_sizes, names,
                        lambda v: isinstance(v, Sequence | np.ndarray) and len(v) == 2 and all(
                            isinstance(x, int | np.integer) for x in v))
    pitches = _per_camera("pixel_pitch", pixel_pitch, names,
                          lambda v: isinstance(v, int | float | np.floating))
    if target is not None and not isinstance(target, str):
        target = str(target)
    if date is None:
        date = datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat()
    cals = []
    for name, value, size, pitch in zip(names, values, sizes, pitches, strict=True):
        world, image, plane = _correspondence(name, value)
        try:
            cals.append(calibrate_camera(world, image, size, model=model, plane=plane,
                                         pixel_pitch=pitch, name=name, **options))
        except TomoreconError as exc:
            raise TomoreconError(f"camera {name!r}: {exc}") from None
    prov: dict = {"calibration_model": model, "calibration_date": str(date)}
    if target is not None:
        prov["calibration_target"] = target
    for key, value in cals[0].options.items():
        if value is not None:
            prov[f"calibration_{key}"] = value
    prov["calibration_cameras"] = names
    prov["calibration_n_points"] = [c.n_points for c in cals]
    prov["calibration_n_outliers"] = [c.n_outliers for c in cals]
    prov["calibration_n_planes"] = [c.n_planes for c in cals]
    prov["calibration_rms_px"] = [c.rms_px for c in cals]
    for name, c in zip(names, cals, strict=True):
        prov[f"calibration_planes_{name}"] = [_label_text(k) for k in c.rms_per_plane]
        prov[f"calibration_rms_per_plane_px_{name}"] = list(c.rms_per_plane.values())
    rig = CameraRig(tuple(c.camera for c in cals), provenance=prov)
    return RigCalibration(rig, tuple(cals))
