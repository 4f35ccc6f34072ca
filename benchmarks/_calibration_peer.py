"""The peers of bench_calibration.py, run in their own interpreter (and venv).

Not a benchmark by itself: ``bench_calibration.py`` writes the target points to
an .npz, runs ``python _calibration_peer.py IN.npz OUT.npz REPEAT`` with the
peer's Python (FluidImage lives in its own venv, see bench_calibration.py), and
reads back the fitted projections and the fit times. Nothing from tomorecon is
imported here, so that the peers are used the way a user of them would.

Peers (each fit is one camera, from its target points alone):

* ``fluidimage``: ``fluidimage.calibration.calib_cv.CalibCV.calibrate`` with its
  defaults, i.e. one OpenCV "view" per Z plane (object points with that
  plane's Z, as ``construct_object_points`` makes them), the initial camera
  matrix it builds itself (the identity with the principal point at
  ``origin``, here the image centre) and its default flags
  (``CALIB_USE_INTRINSIC_GUESS | CALIB_FIX_K4 | CALIB_FIX_K5``, so k1, k2, p1,
  p2, k3 free). Every plane gets its own pose; a point between planes is
  projected as FluidImage does it: the rotation and translation interpolated
  linearly in Z (``CalibCV.get_rotation`` / ``get_translate``, scipy's
  ``griddata`` over the planes' Z), then ``cv2.projectPoints`` with the fitted
  intrinsics and distortion.
* ``fluidimage_planar``: the same with each view's points at Z = 0 and
  ``flags=0``, so that OpenCV initialises the intrinsics itself (it refuses
  views off Z = 0 without an intrinsic guess, and CalibCV lets no other
  guess through); a point is projected with its X, Y at Z = 0 and the pose
  interpolated at its Z. ``fluidimage_planar_unwrapped``: that fit, with the
  rotation vectors made continuous from plane to plane before FluidImage
  interpolates them (see ``unwrap_rotations``).
* ``opencv``: plain ``cv2.calibrateCamera`` the way a user without tomorecon
  calibrates from a non-planar target: ``cv2.initCameraMatrix2D`` accepts
  planar views only, so all points form ONE view and the initial camera
  matrix comes from the nominal lens data (focal length / pixel pitch, the
  principal point at the image centre) with ``CALIB_USE_INTRINSIC_GUESS``;
  OpenCV's default distortion (k1, k2, p1, p2, k3) and its default stopping
  rule (30 iterations).

Timing: one warm-up fit, then the median of ``REPEAT`` fits (the fit call
alone: no file I/O, no projection; bench_calibration.py runs this with
``REPEAT = 1`` once per round). A fit that raises is recorded with its
message, and its projections are NaN.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _cv2():
    import cv2

    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:
        pass
    threads = int(os.environ.get("BENCH_CALIBRATION_THREADS", "0"))
    if threads > 0:  # bench_calibration.py --threads (BLAS's come in the environment)
        cv2.setNumThreads(threads)
    return cv2


def _timed(fit, repeat: int):
    result = fit()  # warm-up (and the result used below)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fit()
        times.append(time.perf_counter() - t0)
    return result, statistics.median(times), times


# --------------------------------------------------------------------------- FluidImage


def fluidimage_fit(world, image, plane, size, repeat, workdir, *, planar_views: bool):
    """CalibCV on one camera, one OpenCV view per Z plane.

    ``planar_views=False``: as documented, each view's object points carry
    their plane's Z (``construct_object_points(nx, ny, z, ds)``), with
    CalibCV's default flags and its own initial camera matrix. True: each
    view's points at Z = 0 (the plane's Z left to its pose) and ``flags=0``,
    so that OpenCV initialises the intrinsics itself (Zhang's method; it
    refuses Z != 0 without an intrinsic guess), the only way to get another
    initial camera matrix through ``CalibCV.calibrate``.
    """
    os.environ.setdefault("MPLBACKEND", "Agg")
    from fluidimage.calibration.calib_cv import CalibCV

    cv2 = _cv2()
    labels = list(dict.fromkeys(plane.tolist()))
    zs = [float(np.mean(world[plane == k, 2])) for k in labels]
    objpoints = []
    for k in labels:
        obj = world[plane == k].astype(np.float32)
        if planar_views:
            obj[:, 2] = 0.0
        objpoints.append(obj)
    imgpoints = [image[plane == k].astype(np.float32).reshape(1, -1, 2) for k in labels]
    origin = ((size[0] - 1) / 2.0, (size[1] - 1) / 2.0)
    path = Path(tempfile.mkdtemp(dir=workdir)) / "cam.h5"
    flags = 0 if planar_views else None  # None: CalibCV's default flags
    calib = CalibCV(str(path))

    def fit():
        return calib.calibrate(imgpoints, objpoints, zs, tuple(size), origin, debug=True,
                               flags=flags)

    result, median, times = _timed(fit, repeat)
    ret, mtx, dist = result[:3]
    # Saved and loaded again, as CalibCV is meant to be used: its interpolation
    # (get_translate) fails on the tuple of translations of a fresh fit.
    calib.save(zs, *result)
    loaded = CalibCV(str(path))

    def project(points, calib=loaded):
        z = points[:, 2]
        rot = np.asarray(calib.get_rotation(z), dtype=np.float64).reshape(len(z), 3)
        tra = np.asarray(calib.get_translate(z), dtype=np.float64).reshape(len(z), 3)
        local = points.astype(np.float64).copy()
        if planar_views:
            local[:, 2] = 0.0
        out = np.full((len(points), 2), np.nan)
        for i in range(len(points)):  # one pose per point: projectPoints takes one
            if np.all(np.isfinite(rot[i])) and np.all(np.isfinite(tra[i])):
                out[i] = cv2.projectPoints(local[i:i + 1].reshape(1, 1, 3), rot[i], tra[i],
                                           mtx, dist)[0].reshape(2)
        return out

    # The same fit with its rotation vectors made continuous from plane to plane
    # before FluidImage interpolates them (not something CalibCV does): a rotation
    # by about pi has two Rodrigues vectors, r and r (1 - 2 pi / |r|), and noise
    # picks either, so that interpolating between a plane that got one and a
    # plane that got the other passes through an unrelated rotation.
    projections = {"": project}
    if planar_views:
        unwrapped = CalibCV(str(path))
        unwrapped.params.rotation = unwrap_rotations(unwrapped.params.rotation)
        projections["_unwrapped"] = lambda p: project(p, unwrapped)
    info = {"opencv_rms": float(ret), "fx": float(mtx[0, 0]), "fy": float(mtx[1, 1]),
            "cx": float(mtx[0, 2]), "cy": float(mtx[1, 2]),
            "dist": np.asarray(dist, dtype=float).ravel().tolist()}
    return projections, median, times, info


def unwrap_rotations(rotation) -> np.ndarray:
    """Rodrigues vectors (n, 3, 1), each replaced by its twin where that is nearer the last."""
    r = np.asarray(rotation, dtype=np.float64).copy()
    flat = r.reshape(len(r), 3)
    for i in range(1, len(flat)):
        angle = np.linalg.norm(flat[i])
        if angle > 0:
            twin = flat[i] * (1.0 - 2.0 * np.pi / angle)
            if np.linalg.norm(twin - flat[i - 1]) < np.linalg.norm(flat[i] - flat[i - 1]):
                flat[i] = twin
    return r


# --------------------------------------------------------------------------- plain OpenCV


def opencv_fit(world, image, plane, size, repeat, workdir, nominal):
    """One view of all points, K guessed from the nominal lens, OpenCV's defaults."""
    cv2 = _cv2()
    f = nominal["focal_length_mm"] / nominal["pixel_pitch_mm"]
    K0 = np.array([[f, 0.0, (size[0] - 1) / 2.0], [0.0, f, (size[1] - 1) / 2.0],
                   [0.0, 0.0, 1.0]])
    obj = [world.astype(np.float32).reshape(-1, 1, 3)]
    img = [image.astype(np.float32).reshape(-1, 1, 2)]

    def fit():
        return cv2.calibrateCamera(obj, img, tuple(size), K0.copy(), np.zeros(5),
                                   flags=cv2.CALIB_USE_INTRINSIC_GUESS)

    result, median, times = _timed(fit, repeat)
    ret, mtx, dist, rvecs, tvecs = result

    def project(points):
        return cv2.projectPoints(points.reshape(-1, 1, 3).astype(np.float64), rvecs[0],
                                 tvecs[0], mtx, dist)[0].reshape(-1, 2)

    info = {"opencv_rms": float(ret), "fx": float(mtx[0, 0]), "fy": float(mtx[1, 1]),
            "cx": float(mtx[0, 2]), "cy": float(mtx[1, 2]),
            "dist": np.asarray(dist, dtype=float).ravel().tolist()}
    return {"": project}, median, times, info


# --------------------------------------------------------------------------- driver


def versions() -> dict:
    out = {"python": sys.version.split()[0], "numpy": np.__version__}
    try:
        out["opencv"] = _cv2().__version__
    except ImportError as exc:
        out["opencv"] = f"missing ({exc})"
    try:
        import fluidimage

        out["fluidimage"] = fluidimage.__version__
    except Exception as exc:  # ImportError, or a broken install
        out["fluidimage"] = f"missing ({type(exc).__name__}: {exc})"
    return out


def main() -> None:
    src, dst, repeat = sys.argv[1], sys.argv[2], int(sys.argv[3])
    data = np.load(src)
    meta = json.loads(str(data["meta"]))
    ver = versions()
    arrays: dict = {}
    report: dict = {"versions": ver, "fits": {}}
    peers = ["opencv"]
    if not ver["fluidimage"].startswith("missing"):
        peers = ["fluidimage", "fluidimage_planar", "opencv"]
    with tempfile.TemporaryDirectory() as workdir:
        for key, item in meta["datasets"].items():
            world, image = data[f"{key}__world"], data[f"{key}__image"]
            plane, test = data[f"{key}__plane"], data[f"{key}__test"]
            size = tuple(item["image_size"])
            for peer in peers:
                try:
                    if peer.startswith("fluidimage"):
                        projections, median, times, info = fluidimage_fit(
                            world, image, plane, size, repeat, workdir,
                            planar_views=peer == "fluidimage_planar")
                    else:
                        projections, median, times, info = opencv_fit(
                            world, image, plane, size, repeat, workdir, item["nominal"])
                    for suffix, project in projections.items():
                        tag = f"{key}__{peer}{suffix}"
                        arrays[f"{tag}__fit"] = project(world)
                        arrays[f"{tag}__test"] = project(test)
                        report["fits"][tag] = {"seconds": median, "times": times, **info}
                except Exception as exc:  # a peer that fails is reported, not fatal
                    tag = f"{key}__{peer}"
                    arrays[f"{tag}__fit"] = np.full((len(world), 2), np.nan)
                    arrays[f"{tag}__test"] = np.full((len(test), 2), np.nan)
                    report["fits"][tag] = {"error": f"{type(exc).__name__}: {exc}"}
    report["peers"] = sorted({t.split("__")[-1] for t in report["fits"]},
                             key=lambda t: (t.split("_")[0] != "fluidimage", t))
    np.savez(dst, report=json.dumps(report), **arrays)


if __name__ == "__main__":
    main()
