"""OpenPTV (``optv``, liboptv's Python binding) as the peer of the triangulation benchmark.

Converts :class:`tomorecon.camera.pinhole.PinholeCamera` objects (OpenCV
convention: x right, y down, z forward; pixels at integer centres) into
``optv.calibration.Calibration`` objects, and runs OpenPTV's
correspondence search (``optv.correspondences.correspondences``) and point
reconstruction (``optv.orientation.point_positions``) on detected 2D
particles.

The conversion (no distortion, no multimedia: every refractive index 1):

* OpenPTV's camera frame is x right, y up, z backward (``x = -c X/Z``), so its
  rotation ``dm`` (camera to world, ``X_cam = dm^T (X - X0)``) is
  ``R^T diag(1, -1, -1)`` with ``R`` the OpenCV world-to-camera rotation; the
  angles omega, phi, kappa are read from ``dm`` (liboptv ``rotation_matrix``:
  ``dm[0][2] = sin phi``, ``dm[1][2] = -sin omega cos phi``,
  ``dm[2][2] = cos omega cos phi``, ``dm[0][1] = -cos phi sin kappa``,
  ``dm[0][0] = cos phi cos kappa``).
* Interior: ``c = f_x * pitch`` (mm); the principal point from OpenPTV's
  pixel-to-metric map ``x = (u - W/2) pitch``, ``y = (H/2 - v) pitch``:
  ``xh = (c_x - W/2) pitch``, ``yh = (H/2 - c_y) pitch``.

References
----------
Maas, H.-G. (1992). Digitale Photogrammetrie in der dreidimensionalen
Strömungsmesstechnik. PhD thesis, ETH Zürich (the epipolar correspondence
search of OpenPTV). OpenPTV: https://github.com/OpenPTV/openptv (liboptv,
``optv`` on PyPI).
"""

from __future__ import annotations

import numpy as np


def control_params(cams) -> object:
    """ControlParams of the rig: image size, pixel size, every refractive index 1."""
    from optv.parameters import ControlParams

    w, h = cams[0].image_size
    pitch = cams[0].pixel_pitch
    for c in cams:
        if tuple(c.image_size) != (w, h) or c.pixel_pitch != pitch:
            raise ValueError("optv needs one image size and pixel pitch for every camera")
    cp = ControlParams(len(cams), image_size=(w, h), pixel_size=(pitch, pitch),
                       cam_side_n=1.0, wall_ns=[1.0], wall_thicks=[0.0], object_side_n=1.0)
    return cp


def calibration(cam) -> object:
    """An ``optv`` Calibration equal to a distortion-free PinholeCamera."""
    from optv.calibration import Calibration

    if np.any(np.asarray(cam.distortion) != 0) or cam.tilted:
        raise ValueError("only distortion-free, untilted pinhole cameras convert")
    fx, fy = cam.focal_px
    if abs(fx - fy) > 1e-9 * fx:
        raise ValueError("optv has one focal length: fx must equal fy")
    R = np.asarray(cam.R, dtype=np.float64)
    dm = R.T @ np.diag([1.0, -1.0, -1.0])
    phi = np.arcsin(np.clip(dm[0, 2], -1.0, 1.0))
    omega = np.arctan2(-dm[1, 2], dm[2, 2])
    kappa = np.arctan2(-dm[0, 1], dm[0, 0])
    w, h = cam.image_size
    p = cam.pixel_pitch
    cx, cy = cam.principal_point
    cal = Calibration()
    cal.set_pos(np.asarray(cam.center, dtype=np.float64))
    cal.set_angles(np.array([omega, phi, kappa], dtype=np.float64))
    cal.set_primary_point(np.array([(cx - w / 2.0) * p, (h / 2.0 - cy) * p, fx * p]))
    cal.set_radial_distortion(np.zeros(3))
    cal.set_decentering(np.zeros(2))
    cal.set_affine_trans(np.array([1.0, 0.0]))
    # no refraction (every index 1), but liboptv still traces the lines of sight to the
    # glass plane: it must lie between the camera and the volume (a plane through the
    # origin, or beyond it, loses most correspondences), so halfway to the camera
    cal.set_glass_vec(0.5 * np.asarray(cam.center, dtype=np.float64))
    return cal


def project(cal, cpar, points: np.ndarray) -> np.ndarray:
    """Pixel coordinates of world points through optv (image_coordinates + metric_to_pixel)."""
    from optv.imgcoord import image_coordinates
    from optv.transforms import convert_arr_metric_to_pixel

    metric = image_coordinates(np.ascontiguousarray(points, dtype=np.float64), cal,
                               cpar.get_multimedia_params())
    return convert_arr_metric_to_pixel(metric, cpar)


def target_array(uv: np.ndarray, cpar=None) -> object:
    """A TargetArray of pixel positions (every target 3 x 3 pixels, equal grey sums)."""
    from optv.tracking_framebuf import TargetArray

    ta = TargetArray(len(uv))
    for i, (u, v) in enumerate(np.asarray(uv, dtype=np.float64)):
        t = ta[i]
        t.set_pos((float(u), float(v)))
        t.set_pnr(i)
        t.set_pixel_counts(9, 3, 3)
        t.set_sum_grey_value(100)
        t.set_tnr(-1)
    return ta


def volume_params(lo, hi, eps_mm: float) -> object:
    """VolumeParams of a box: its x extent and depth, the epipolar band, no similarity test."""
    from optv.parameters import VolumeParams

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    vp = VolumeParams()
    vp.set_X_lay(np.array([lo[0], hi[0]]))
    vp.set_Zmin_lay(np.array([lo[2], lo[2]]))
    vp.set_Zmax_lay(np.array([hi[2], hi[2]]))
    vp.set_eps0(float(eps_mm))
    vp.set_cn(0.0)
    vp.set_cnx(0.0)
    vp.set_cny(0.0)
    vp.set_csumg(0.0)
    vp.set_corrmin(0.0)
    return vp


def triangulate(cams, detections, lo, hi, eps_mm: float, *, cameras_min: int | None = None):
    """OpenPTV correspondences and point positions of detected pixel positions.

    ``eps_mm``: the epipolar band (liboptv ``eps0``), mm on the sensor.

    Returns ``(points (M, 3) mm, clique sizes (M,), rcm (M,))``. ``cameras_min``
    (default: all cameras) keeps only cliques of at least that many cameras.
    """
    from optv.correspondences import MatchedCoords, correspondences
    from optv.orientation import point_positions

    n = len(cams)
    cpar = control_params(cams)
    cals = [calibration(c) for c in cams]
    vpar = volume_params(lo, hi, eps_mm)
    targs = [target_array(d) for d in detections]
    for t in targs:
        t.sort_y()
    # sort_y reorders: renumber the targets in their new order
    for t in targs:
        for i in range(len(t)):
            t[i].set_pnr(i)
    flat = [MatchedCoords(t, cpar, cal) for t, cal in zip(targs, cals, strict=True)]
    _pos, sorted_corresp, num_targs = correspondences(targs, flat, cals, vpar, cpar)
    need = n if cameras_min is None else cameras_min
    pts, sizes, rcms = [], [], []
    for k, corresp in enumerate(sorted_corresp):  # quadruplets, triplets, pairs (4 cameras)
        size = n - k
        if size < need or size < n or corresp.shape[1] == 0:
            continue  # point_positions needs every camera's coordinate: full cliques only
        # the flat (metric, principal point removed) coordinates of the clique's targets,
        # as pyptv does: MatchedCoords.get_by_pnrs
        flat_pos = np.array([flat[c].get_by_pnrs(np.ascontiguousarray(corresp[c]))
                             for c in range(n)])
        X, rcm = point_positions(np.ascontiguousarray(flat_pos.transpose(1, 0, 2)), cpar,
                                 cals, vpar)
        pts.append(X)
        sizes.append(np.full(len(X), size))
        rcms.append(rcm)
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, int), np.zeros(0), num_targs
    return np.vstack(pts), np.concatenate(sizes), np.concatenate(rcms), num_targs
