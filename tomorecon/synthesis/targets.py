"""Synthetic camera images of a calibration target, with the true dot positions.

Image model
-----------
For every view of the target and every camera of the rig:

1. **Geometry.** The plate is placed in the rig's world by an in-plane
   rotation ``rotation_deg`` about Z followed by a translation ``offset_mm``
   (identity by default: the target's frame is the rig's world frame). Every
   pixel is cut into ``supersample x supersample`` sub-pixels. The plate
   coordinates of every pixel corner are exact: its line of sight
   (``camera.back_project``) meets each level's plane there, or, for a model
   with ``points_at_depth`` (the polynomial, whose lines of sight may curve),
   the model's own inverse on the plane gives the point. Inside a pixel they
   are interpolated bilinearly: the perspective's curvature over half a pixel
   makes that off by about ``tan(theta) / (4 f_px)`` px for a plate seen at
   ``theta`` through a focal length of ``f_px`` pixels (3e-5 px on
   benchmark4's rig, 4e-4 px for an 8 mm lens on 10 um pixels at 30
   degrees, measured), and lens distortion adds less. A sub-pixel's
   coverage by a dot is ``clip(1/2 + s / w, 0, 1)``, with ``s`` the signed
   distance (mm) from the dot's edge (positive inside) and ``w`` the width of
   the sub-pixel's footprint across the edge (``|ds/du| + |ds/dv|`` per
   sub-pixel, from the footprint's finite differences): the exact coverage of
   a square sub-pixel by a straight edge parallel to a pixel axis, and a
   second-order approximation otherwise. A pixel's coverage is the mean over
   its sub-pixels, so the image is the true perspective (and distorted) image
   of each disc, through any camera model with ``project`` and
   ``back_project``. The steps of a two-level plate are not drawn (no
   occlusion by the plate's ridges).
2. **Signal.** ``dot_intensity`` counts times the coverage (white dots on a
   dark plate, the common kind: the dots are what the detector thresholds, on
   a dark background that carries the sensor's noise floor). The sub-pixel
   coverage is blurred by a Gaussian of standard deviation ``blur_px``
   (:func:`scipy.ndimage.gaussian_filter` on the sub-pixel grid, the frame's
   edge extended) before the pixels integrate it, as optics blur before the
   sensor samples: blurring after integration would keep the pixel-locking
   bias of a sharp disc's centroid (about 0.006 px for a 4 px dot), blurring
   first shrinks it by ``exp(-2 pi^2 blur_px^2)`` (1.5e-5 at 0.75 px). The
   blur moves no centroid.
3. **Background, shot noise, read noise, quantisation and saturation** as for
   particle images (:mod:`tomorecon.synthesis.render`): ``background`` counts
   added, ``Poisson((S + background) * gain) / gain`` with ``shot_noise``,
   Gaussian read noise of ``read_noise`` counts, rounding half to even,
   clipping to ``[0, full_scale]``; uint8 for 8 bits, uint16 for 12 and 16.

Random draws come only from ``rng``: first the dots left out
(``missing_fraction``, the same dots in every view), then view by view and
camera by camera the Poisson and Gaussian noise.

The true image position of every dot is ``camera.project`` of its centre,
kept aside with its ids. The centroid of the perspective image of a disc is
not exactly the projection of its centre: for a disc of radius ``r`` whose
plane is seen at an angle ``theta`` from a distance ``D``, the two differ by
about ``r^2 tan(theta) / D`` on the plate (the near half of the disc is
imaged larger than the far half), times the magnification. For 0.5 mm dots
on benchmark4's rig (``D`` = 550 mm, ``theta`` = 30 degrees, 0.11 mm per
pixel) that is 6.6e-5 mm, about 6e-4 px; the tests measure it on the
rendered images' exact outlines.

References
----------
.. [1] J. Heikkila, "Moment and curvature preserving technique for accurate
   ellipse boundary detection", Proc. 14th ICPR, 734-737 (1998),
   doi:10.1109/ICPR.1998.711250 (the perspective bias of circle centres)
.. [2] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
   "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
   doi:10.1007/s00348-006-0212-z
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter

from tomorecon.camera.targets import CalibrationTarget
from tomorecon.core.checks import RNGLike, as_generator, check_float, check_int
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError
from tomorecon.synthesis.render import sensor_counts, sensor_range

__all__ = ["TargetImage", "check_target_depth", "default_target", "plate_pose",
           "render_case_target", "render_target_images"]

# Sub-pixels per chunk of lines of sight: bounds the temporaries (about 40
# float64 arrays of this length) whatever the image size.
_CHUNK_SAMPLES = 1 << 19


@dataclass(frozen=True, eq=False, repr=False)
class TargetImage(CompactRepr):
    """One camera's synthetic image of a target in one view, and its truth.

    Attributes
    ----------
    image : ndarray, shape (height, width), uint8 or uint16
        Recorded image, counts.
    signal : ndarray, shape (height, width), float64
        Noise-free blurred dot signal without background, counts.
    camera_name : str
    view : int
    points_px : ndarray, shape (M, 2)
        ``camera.project`` of the centre of every dot on the plate (NaN
        behind the camera).
    world : ndarray, shape (M, 3), mm
        The dot centres in the target's frame (:meth:`CalibrationTarget.world_points`).
    ids : ndarray, shape (M, 3), int
        ``(ix, iy, level)``.
    in_frame : ndarray, shape (M,), bool
        Centres that project inside the frame.
    bit_depth, full_scale : int
    saturated_fraction : float
    """

    image: np.ndarray
    signal: np.ndarray
    camera_name: str
    view: int
    points_px: np.ndarray
    world: np.ndarray
    ids: np.ndarray
    in_frame: np.ndarray
    bit_depth: int
    full_scale: int
    saturated_fraction: float

    _repr_fields = ("camera_name", "view", "image", "n_in_frame", "saturated_fraction")

    @property
    def n_in_frame(self) -> int:
        return int(np.count_nonzero(self.in_frame))


def plate_pose(rotation_deg: float = 0.0,
               offset_mm: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3) and translation (3,) from the plate's frame to the rig's world.

    ``X_world = R X_plate + t``: an in-plane rotation about Z by ``rotation_deg``
    (counter-clockwise seen from +Z), then ``offset_mm``.
    """
    a = math.radians(check_float("rotation_deg", rotation_deg))
    t = np.asarray(offset_mm, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise TomoreconError(f"offset_mm must be 3 finite numbers (mm), got {offset_mm!r}")
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), t


def _cameras(rig: object) -> tuple:
    """The cameras of a rig, a camera or a sequence of cameras (any model)."""
    if hasattr(rig, "project") and hasattr(rig, "back_project"):
        return (rig,)
    cams = getattr(rig, "cameras", rig)
    cams = tuple(cams) if isinstance(cams, Iterable) and not isinstance(cams, str | dict) else ()
    if not cams or not all(hasattr(c, "project") and hasattr(c, "back_project") for c in cams):
        raise TypeError(f"rig must be a CameraRig, a camera or a non-empty sequence of cameras "
                        f"(objects with project and back_project), got {type(rig).__name__}")
    return cams


def _plane_points(cam, uv: np.ndarray, z: float) -> np.ndarray:
    """World points on the plane ``Z = z`` that project onto ``uv`` (N, 2); NaN where none.

    A model with ``points_at_depth`` (the polynomial, whose lines of sight may
    curve) inverts its own projection on the plane; any other model
    intersects the plane with its ``back_project`` lines of sight.
    """
    if hasattr(cam, "points_at_depth"):
        return np.asarray(cam.points_at_depth(uv, z), dtype=np.float64)
    origins, dirs = cam.back_project(uv)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z - origins[:, 2]) / dirs[:, 2]
    ok = np.isfinite(s) & (s > 0)
    pts = origins + np.where(ok, s, 0.0)[:, None] * dirs
    pts[~ok] = np.nan
    return pts


def _corner_maps(cam, z: float, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plate coordinates X, Y (mm) of the pixel corners, each (height + 1, width + 1)."""
    height, width = int(cam.shape[0]), int(cam.shape[1])
    v, u = np.mgrid[0:height + 1, 0:width + 1]
    uv = np.column_stack([u.ravel() - 0.5, v.ravel() - 0.5]).astype(np.float64)
    q = (_plane_points(cam, uv, z) - t) @ R  # R^T (p - t)
    return q[:, 0].reshape(height + 1, width + 1), q[:, 1].reshape(height + 1, width + 1)


def _coverage(cam, target: CalibrationTarget, view: int, R: np.ndarray, t: np.ndarray,
              present: dict, ss: int) -> np.ndarray:
    """Fraction of each sub-pixel covered by dots, shape ``(height * ss, width * ss)``.

    The plate coordinates of the pixel corners are exact (the camera's own
    inverse); inside a pixel they are interpolated bilinearly (off by about
    ``tan(theta) / (4 f_px)`` px, see the module's description).
    """
    height, width = int(cam.shape[0]), int(cam.shape[1])
    W = width * ss
    f = (np.arange(ss) + 0.5) / ss  # sub-pixel centres within the pixel, 0..1
    p = target.pitch_mm
    fx, fy = target.fiducial_index
    r_dot = 0.5 * target.dot_diameter_mm
    r_fid = target.fiducial_radius_mm
    cover = np.zeros((height * ss, W), dtype=np.float32 if height * W * ss > 1 << 24 else
                     np.float64)
    rows_per_chunk = max(1, _CHUNK_SAMPLES // (W * ss))  # pixel rows
    maps = [(lev, _corner_maps(cam, float(t[2]) + target.level_z(view, lev), R, t))
            for lev in range(target.n_levels)]
    for r0 in range(0, height, rows_per_chunk):
        r1 = min(height, r0 + rows_per_chunk)
        n_rows = (r1 - r0) * ss
        acc = np.zeros((n_rows, W))
        for lev, (Xc, Yc) in maps:
            sub = []
            for C in (Xc, Yc):
                a, b = C[r0:r1, :-1], C[r0:r1, 1:]
                c, d = C[r0 + 1:r1 + 1, :-1], C[r0 + 1:r1 + 1, 1:]
                fu, fv = f[None, None, None, :], f[None, :, None, None]
                A, B = a[:, None, :, None], b[:, None, :, None]
                Cc, D = c[:, None, :, None], d[:, None, :, None]
                val = (A * (1 - fu) + B * fu) * (1 - fv) + (Cc * (1 - fu) + D * fu) * fv
                du = ((B - A) * (1 - fv) + (D - Cc) * fv) / ss  # mm per sub-pixel step
                dv = ((Cc - A) * (1 - fu) + (D - B) * fu) / ss
                shape = (n_rows, W)
                sub.append([np.broadcast_to(x, (r1 - r0, ss, width, ss)).reshape(shape)
                            for x in (val, du, dv)])
            (X, dXu, dXv), (Y, dYu, dYv) = sub
            ok = np.isfinite(X) & np.isfinite(Y)
            X, Y = np.where(ok, X, 0.0), np.where(ok, Y, 0.0)
            half = 0.5 if lev == 1 else 0.0
            ix = np.rint(X / p + fx - half)
            iy = np.rint(Y / p + fy - half)
            nx, ny = target.n_dots
            if lev == 1:
                nx, ny = nx - 1, ny - 1
            inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & ok
            ixc, iyc = np.clip(ix, 0, nx - 1).astype(np.int64), np.clip(iy, 0, ny - 1).astype(
                np.int64)
            exists = present[lev][iyc, ixc] & inside
            radius = np.full(X.shape, r_dot)
            if lev == 0:
                radius = np.where((ixc == fx) & (iyc == fy), r_fid, radius)
            cx = (ixc - fx + half) * p
            cy = (iyc - fy + half) * p
            cov = _disc_coverage(X - cx, Y - cy, radius, dXu, dYu, dXv, dYv)
            cov = np.where(exists, cov, 0.0)
            if lev == 0 and target.fiducial == "large":
                # the fiducial may reach beyond its grid cell: add it explicitly
                fid = _disc_coverage(X, Y, np.full(X.shape, r_fid), dXu, dYu, dXv, dYv)
                cov = np.maximum(cov, np.where(ok, fid, 0.0))
            acc += cov
        cover[r0 * ss:r1 * ss] = np.minimum(acc, 1.0)
    return cover


def _blur_grid(ss: int, blur_px: float) -> int:
    """Sub-pixels per pixel (a divisor of ``ss``) on which to blur.

    Sampling a Gaussian of standard deviation ``sigma`` (in steps of the grid)
    pulls centroids towards the grid by about ``exp(-2 pi^2 sigma^2)``; a grid
    of ``b`` steps per pixel with ``blur_px * b >= 0.85`` keeps that below
    1e-6 px, and blurring on it rather than on the finer coverage grid costs
    ``(ss / b)^2`` times less.
    """
    for b in range(1, ss + 1):
        if ss % b == 0 and blur_px * b >= 0.85:
            return b
    return ss


def _disc_coverage(dx, dy, radius, dXu, dYu, dXv, dYv) -> np.ndarray:
    """Coverage of each sub-pixel by a disc, from its signed edge distance and footprint."""
    rho = np.hypot(dx, dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        nx_, ny_ = np.where(rho > 0, dx / rho, 1.0), np.where(rho > 0, dy / rho, 0.0)
    # distance changes by -(n . dq) per sub-pixel step: the ramp's width, mm
    w = np.abs(nx_ * dXu + ny_ * dYu) + np.abs(nx_ * dXv + ny_ * dYv)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(w > 0, 0.5 + (radius - rho) / w, (radius >= rho).astype(float))
    return np.clip(c, 0.0, 1.0)


def render_target_images(rig: object, target: CalibrationTarget, *,
                         dot_intensity: float | None = None, blur_px: float = 0.75,
                         background: float = 0.0, read_noise: float = 0.0,
                         shot_noise: bool = False, gain: float = 1.0, bit_depth: int = 16,
                         full_scale: float | None = None, supersample: int = 4,
                         rotation_deg: float = 0.0,
                         offset_mm: Sequence[float] = (0.0, 0.0, 0.0),
                         missing_fraction: float = 0.0,
                         rng: RNGLike = None) -> list[list[TargetImage]]:
    """Render the image every camera records of a calibration target, in every view.

    The image model is described in :mod:`tomorecon.synthesis.targets`.

    Parameters
    ----------
    rig : CameraRig, camera or sequence of cameras
        Any camera model with ``project``, ``back_project``, ``shape`` and ``name``.
    target : CalibrationTarget
    dot_intensity : float, optional
        Counts above background of a pixel wholly covered by a dot, > 0;
        default half the full scale.
    blur_px : float, default 0.75
        Standard deviation of the Gaussian blur, pixels, >= 0 (0.75 px is the
        blur of a 3 px particle image, ``d_tau = 4 sigma``).
    background, read_noise, shot_noise, gain, bit_depth, full_scale
        The sensor, as in :func:`tomorecon.synthesis.render.render_images`.
    supersample : int, default 4
        Sub-pixels per pixel along each axis, 1 to 16.
    rotation_deg : float, default 0
        In-plane rotation of the plate about Z in the rig's world, degrees.
    offset_mm : 3 floats, default (0, 0, 0)
        Translation of the plate in the rig's world, mm (after the rotation).
    missing_fraction : float, default 0
        Fraction of the dots (the fiducial never) left off the plate, drawn
        with ``rng``, in [0, 0.5].
    rng : numpy.random.Generator, int or None
        The only source of randomness.

    Returns
    -------
    list of list of TargetImage
        ``images[view][camera]``, views in the target's order, cameras in rig
        order. Each carries the true projected centres of the dots on the
        plate (the missing ones excluded), with their ids.

    Raises
    ------
    TomoreconError
        For a parameter out of range (named).
    TypeError
        If ``target`` is not a :class:`CalibrationTarget` or ``rig`` holds no cameras.
    """
    cams = _cameras(rig)
    if not isinstance(target, CalibrationTarget):
        raise TypeError(f"target must be a CalibrationTarget, got {type(target).__name__}")
    bit_depth, clip_max, dtype = sensor_range(bit_depth, full_scale)
    if dot_intensity is None:
        dot_intensity = 0.5 * clip_max
    dot_intensity = check_float("dot_intensity", dot_intensity, minimum=0.0, strict=True)
    blur_px = check_float("blur_px", blur_px, minimum=0.0)
    background = check_float("background", background, minimum=0.0)
    read_noise = check_float("read_noise", read_noise, minimum=0.0)
    gain = check_float("gain", gain, minimum=0.0, strict=True)
    if not isinstance(shot_noise, bool | np.bool_):
        raise TomoreconError(f"shot_noise must be True or False, got {shot_noise!r}")
    ss = check_int("supersample", supersample, minimum=1, maximum=16)
    missing_fraction = check_float("missing_fraction", missing_fraction, minimum=0.0,
                                   maximum=0.5)
    R, t = plate_pose(rotation_deg, offset_mm)
    gen = as_generator(rng)

    # which dots exist: per level a (ny, nx) mask
    _, ids0 = target.world_points(0)
    present = {}
    for lev in range(target.n_levels):
        nx, ny = target.n_dots
        if lev == 1:
            nx, ny = nx - 1, ny - 1
        present[lev] = np.ones((ny, nx), dtype=bool)
    if target.fiducial == "missing":
        fx, fy = target.fiducial_index
        present[0][fy, fx] = False
    candidates = ids0[~target.is_fiducial(ids0)]
    n_drop = round(missing_fraction * candidates.shape[0])
    if n_drop:
        drop = candidates[gen.choice(candidates.shape[0], size=n_drop, replace=False)]
        for ix, iy, lev in drop:
            present[int(lev)][iy, ix] = False

    out = []
    for view in range(target.n_views):
        world, ids = target.world_points(view)
        keep = np.array([present[int(lev)][iy, ix] for ix, iy, lev in ids], dtype=bool)
        world, ids = world[keep], ids[keep]
        world.flags.writeable = False
        ids.flags.writeable = False
        world_rig = world @ R.T + t
        row = []
        for cam in cams:
            height, width = int(cam.shape[0]), int(cam.shape[1])
            cover = _coverage(cam, target, view, R, t, present, ss)
            if blur_px > 0:  # the optics blur, then the pixels integrate
                b = _blur_grid(ss, blur_px)
                if b < ss:  # a coarser grid suffices for the blur (see _blur_grid)
                    k = ss // b
                    cover = cover.reshape(height * b, k, width * b, k).mean(axis=(1, 3))
                cover = gaussian_filter(cover, blur_px * b, mode="nearest", truncate=4.0)
            else:
                b = ss
            signal = dot_intensity * cover.reshape(height, b, width, b).mean(axis=(1, 3),
                                                                             dtype=np.float64)
            del cover
            image = sensor_counts(signal, background=background, shot_noise=shot_noise,
                                  gain=gain, read_noise=read_noise, clip_max=clip_max,
                                  dtype=dtype, rng=gen)
            uv = np.asarray(cam.project(world_rig), dtype=np.float64)
            with np.errstate(invalid="ignore"):
                in_frame = (np.isfinite(uv).all(axis=1) & (uv[:, 0] >= -0.5)
                            & (uv[:, 0] < width - 0.5) & (uv[:, 1] >= -0.5)
                            & (uv[:, 1] < height - 0.5))
            for arr in (uv, in_frame):
                arr.flags.writeable = False
            row.append(TargetImage(
                image=image, signal=signal, camera_name=str(cam.name), view=view,
                points_px=uv, world=world, ids=ids, in_frame=in_frame, bit_depth=bit_depth,
                full_scale=clip_max,
                saturated_fraction=float(np.count_nonzero(image == clip_max) / image.size)))
        out.append(row)
    return out


_NICE = (1.0, 1.2, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)


def _nice_up(x: float) -> float:
    """The smallest of 1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8 times a power of ten that is >= x."""
    e = 10.0 ** math.floor(math.log10(x))
    return next(n * e for n in _NICE if n * e >= x * (1 - 1e-12))


def default_target(rig: object, lo: Sequence[float], hi: Sequence[float], *,
                   dots_across: int = 15, min_pitch_px: float = 6.0) -> CalibrationTarget:
    """A target sized to a measurement volume ``[lo, hi]`` (mm) and the rig that sees it.

    The pitch is a round number (1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8 times a power
    of ten) close to the volume's larger lateral size over ``dots_across``, but
    at least ``min_pitch_px`` pixels (at the volume's centre, mean over the
    cameras); dots of 0.4 pitch; a large fiducial at the world origin; enough
    dots that the plate fills every camera's view at the front and the back
    of the volume (the dots cut by the frame are left out by the detector);
    three Z positions, at the volume's front, centre and back (three distinct
    depths are what the polynomial model's quadratic Z terms need).
    """
    cams = _cameras(rig)
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    if not np.all(hi > lo):
        raise TomoreconError(f"the volume must have positive size, got {lo} to {hi}")
    centre = 0.5 * (lo + hi)
    size = hi - lo
    # world size of a pixel at the centre: from the projection's Jacobian
    sizes = []
    for cam in cams:
        step = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0]])
        uv = np.asarray(cam.project(centre + step))
        jac = np.column_stack([uv[1] - uv[0], uv[2] - uv[0]]) / 1e-3  # px per mm
        sizes.append(1.0 / math.sqrt(abs(np.linalg.det(jac))))
    px_mm = float(np.mean(sizes))
    pitch = _nice_up(max(max(size[0], size[1]) / dots_across, min_pitch_px * px_mm))
    # the plate must fill every camera's view at the front and back planes
    half = 0.5 * max(size[0], size[1])
    for cam in cams:
        h, w = int(cam.shape[0]), int(cam.shape[1])
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
        o, d = cam.back_project(corners)
        for z in (lo[2], hi[2]):
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (z - o[:, 2]) / d[:, 2]
            pts = o + s[:, None] * d
            ok = np.isfinite(s) & (s > 0)
            if np.any(ok):
                half = max(half, float(np.abs(pts[ok, :2]).max()))
    n = 2 * math.ceil(half / pitch + 1) + 1
    return CalibrationTarget(pitch_mm=pitch, dot_diameter_mm=round(0.4 * pitch, 12),
                             n_dots=(n, n), fiducial="large",
                             z_positions_mm=(float(lo[2]), float(centre[2]), float(hi[2])))


def check_target_depth(target: CalibrationTarget, lo: float, hi: float) -> None:
    """Refuse a target whose dot planes leave the volume's depth ``[lo, hi]`` (mm).

    A calibration fitted on planes outside the volume extrapolates into it.
    """
    zs = sorted({target.level_z(v, lev) for v in range(target.n_views)
                 for lev in range(target.n_levels)})
    tol = 1e-9 * max(1.0, abs(lo), abs(hi))
    outside = [z for z in zs if z < lo - tol or z > hi + tol]
    if outside:
        raise TomoreconError(
            f"target: the dot planes at Z = {', '.join(f'{z:g}' for z in outside)} mm lie "
            f"outside the volume's depth, Z from {lo:g} to {hi:g} mm; place the target's "
            f"z_positions_mm (and level_step_mm) within it, so that a calibration fitted on "
            f"them covers the volume")


def render_case_target(case, target: CalibrationTarget | None = None):
    """The target images every camera of a synthetic case's rig would record.

    Parameters
    ----------
    case : CaseConfig
        Its rig (built about the volume's centre, as :func:`run_case` does),
        its volume (the default target's size, the depth the dot planes must
        lie within) and its imaging section (blur ``particle_diameter / 4``,
        background, read and shot noise, gain, bit depth); ``seed`` seeds the noise.
    target : CalibrationTarget, optional
        Default :func:`default_target` of the case's volume.

    Returns
    -------
    target : CalibrationTarget
    rig : CameraRig
    images : list of list of TargetImage
        ``images[view][camera]``.

    Raises
    ------
    TomoreconError
        If a dot plane of the target lies outside the volume's depth.
    """
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    c = np.asarray(case.volume.center, dtype=np.float64)
    s = np.asarray(case.volume.size, dtype=np.float64)
    lo, hi = c - s / 2, c + s / 2
    if target is None:
        target = default_target(rig, lo, hi)
    elif not isinstance(target, CalibrationTarget):
        raise TypeError(f"target must be a CalibrationTarget, got {type(target).__name__}")
    check_target_depth(target, float(lo[2]), float(hi[2]))
    im = case.imaging
    images = render_target_images(
        rig, target, blur_px=im.diameter_px / 4.0, background=im.background,
        read_noise=im.read_noise, shot_noise=im.shot_noise, gain=im.gain,
        bit_depth=im.bit_depth, rng=np.random.default_rng([case.seed, 14]))
    return target, rig, images
