"""Compiled kernels of the lab-scale camera path (numba, parallel, cached).

Everything a 10^8-voxel reconstruction does per voxel runs here: projecting
voxel centres and footprints into the cameras, the active set from the zero
measurements, the reduced weights, and the matrix-free forward and back
projections. Each kernel has a plain numpy counterpart it is tested against
(:mod:`tomorecon.projection.weights` builds the same footprints with numpy and
OpenCV's camera model; ``tests/projection/test_kernels.py`` holds both to it).

Camera parameters travel as one float64 row per camera (:func:`camera_table`),
for either model: the pinhole (rotation, translation, intrinsics, distortion,
Scheimpflug tilt) or the polynomial (normalisation and 2 x 19 coefficients).
Footprint kinds are ``BOX`` and ``GAUSSIAN``.

Every parallel loop that accumulates splits its work into :data:`N_PARTS`
fixed parts, whatever the thread count, so results never depend on it.
Kernels compile on first use (``cache=True`` keeps the machine code beside
this file: the compile time, about a minute for all of them, is paid once per
install).
"""

from __future__ import annotations

import math

from tomorecon.core.threads import prefer_passive_waiting

prefer_passive_waiting()  # before numba starts its thread pool

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

#: Fixed number of parts of every parallel accumulation (thread-count independent).
N_PARTS = 8
BOX, GAUSSIAN = 0, 1
_SQRT3 = math.sqrt(3.0)

_jit = nb.njit(cache=True, fastmath=False, nogil=True)
_pjit = nb.njit(cache=True, fastmath=False, nogil=True, parallel=True)


#: Length of a camera's parameter row (:func:`camera_table`).
CAMERA_ROW = 64
PINHOLE, POLYNOMIAL = 0, 1
#: The monomials ``_project_polynomial`` evaluates, in its order (a test holds it
#: to :data:`tomorecon.camera.polynomial.TERMS`).
POLYNOMIAL_TERMS = ((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (2, 0, 0), (1, 1, 0), (0, 2, 0),
                    (1, 0, 1), (0, 1, 1), (0, 0, 2), (3, 0, 0), (2, 1, 0), (1, 2, 0), (0, 3, 0),
                    (2, 0, 1), (1, 1, 1), (0, 2, 1), (1, 0, 2), (0, 1, 2))


def camera_table(rig) -> tuple[np.ndarray, np.ndarray]:
    """``(params, sizes)`` of a rig: params (C, 64) float64, sizes (C, 2) int64 (width, height).

    Row layout. ``[0]`` the model (0 pinhole, 1 polynomial). Pinhole: ``[1:10]``
    the rotation (row-major), ``[10:13]`` the translation, ``[13:17]`` ``fx, fy,
    cx, cy``, ``[17:22]`` ``k1, k2, p1, p2, k3``, ``[22:31]`` OpenCV's tilt
    matrix (row-major), ``[31]`` 1 if tilted. Polynomial: ``[1:4]`` the origin,
    ``[4:7]`` the inverse scale, ``[7:26]`` and ``[26:45]`` the coefficients of
    u and v in :data:`POLYNOMIAL_TERMS` order.
    """
    rows, sizes = [], []
    for cam in rig:
        row = np.zeros(CAMERA_ROW)
        if cam.model == "pinhole":
            (fx, fy), (cx, cy) = cam.focal_px, cam.principal_point
            row[0] = PINHOLE
            row[1:10] = np.asarray(cam.R, float).ravel()
            row[10:13] = cam.tvec
            row[13:17] = (fx, fy, cx, cy)
            row[17:22] = cam.distortion
            row[22:31] = cam.tilt_matrix.ravel()
            row[31] = 1.0 if cam.tilted else 0.0
        elif cam.model == "polynomial":
            row[0] = POLYNOMIAL
            row[1:4] = cam.origin
            row[4:7] = 1.0 / cam.scale
            row[7:26] = cam.coefficients[0]
            row[26:45] = cam.coefficients[1]
        else:
            raise TypeError(f"unknown camera model {cam.model!r}")
        rows.append(row)
        sizes.append((cam.width, cam.height))
    return np.array(rows, dtype=np.float64), np.array(sizes, dtype=np.int64)


@_jit
def _project_polynomial(cam, X, Y, Z):
    x = (X - cam[1]) * cam[4]
    y = (Y - cam[2]) * cam[5]
    z = (Z - cam[3]) * cam[6]
    x2, y2, z2 = x * x, y * y, z * z
    m = (1.0, x, y, z, x2, x * y, y2, x * z, y * z, z2,
         x2 * x, x2 * y, x * y2, y2 * y, x2 * z, x * y * z, y2 * z, x * z2, y * z2)
    u = 0.0
    v = 0.0
    for j in range(19):
        u += cam[7 + j] * m[j]
        v += cam[26 + j] * m[j]
    return u, v


@_jit
def _project(cam, X, Y, Z):
    """Pixel coordinates ``(u, v)`` of one world point; NaN at or behind the camera."""
    if cam[0] == POLYNOMIAL:
        return _project_polynomial(cam, X, Y, Z)
    xc = cam[1] * X + cam[2] * Y + cam[3] * Z + cam[10]
    yc = cam[4] * X + cam[5] * Y + cam[6] * Z + cam[11]
    zc = cam[7] * X + cam[8] * Y + cam[9] * Z + cam[12]
    if not zc > 0.0:
        return np.nan, np.nan
    x = xc / zc
    y = yc / zc
    k1, k2, p1, p2, k3 = cam[17], cam[18], cam[19], cam[20], cam[21]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    if cam[31] != 0.0:
        w = cam[28] * xd + cam[29] * yd + cam[30]
        xt = (cam[22] * xd + cam[23] * yd + cam[24]) / w
        yd = (cam[25] * xd + cam[26] * yd + cam[27]) / w
        xd = xt
    return cam[13] * xd + cam[15], cam[14] * yd + cam[16]


@_pjit
def project_points(cam, points):
    """Pixel coordinates of world points (N, 3), shape (N, 2): the camera model compiled."""
    n = points.shape[0]
    out = np.empty((n, 2))
    for i in nb.prange(n):
        u, v = _project(cam, points[i, 0], points[i, 1], points[i, 2])
        out[i, 0] = u
        out[i, 1] = v
    return out


@_jit
def _footprint(cam, X, Y, Z, s):
    """Centre ``(u, v)`` and per-axis spreads ``(su, sv)`` of a voxel of edge ``s`` at X, Y, Z.

    The projection linearised at the centre, its Jacobian by central
    differences over half a voxel (the numpy builder's model).
    """
    u, v = _project(cam, X, Y, Z)
    h = s / 2
    ju2 = 0.0
    jv2 = 0.0
    for a in range(3):
        dx = h if a == 0 else 0.0
        dy = h if a == 1 else 0.0
        dz = h if a == 2 else 0.0
        up, vp = _project(cam, X + dx, Y + dy, Z + dz)
        um, vm = _project(cam, X - dx, Y - dy, Z - dz)
        ju = (up - um) / s
        jv = (vp - vm) / s
        ju2 += ju * ju
        jv2 += jv * jv
    return u, v, s * math.sqrt(ju2 / 12.0), s * math.sqrt(jv2 / 12.0)


@_jit
def _half_width(sd, kind):
    k = _SQRT3 if kind == BOX else 3.0
    return max(k * sd, 1e-9)


@_jit
def _pixel_range(center, sd, kind, size):
    """First and last pixel in ``[0, size)`` of a footprint, and whether it meets the image."""
    half = _half_width(sd, kind)
    lo = center - half
    hi = center + half
    first = math.floor(lo + 0.5)
    last = math.ceil(hi - 0.5)
    seen = (last >= 0) and (first <= size - 1) and (last >= first)
    first = min(max(first, 0.0), size - 1.0)
    last = min(max(last, 0.0), size - 1.0)
    return int(first), int(last), seen


@_jit
def _axis_weight(p, center, sd, kind):
    """Weight of pixel ``p`` along one axis: the footprint's share of ``[p - 1/2, p + 1/2]``."""
    half = _half_width(sd, kind)
    lo = center - half
    hi = center + half
    a = p - 0.5
    b = p + 0.5
    if kind == BOX:
        w = min(b, hi) - max(a, lo)
        return max(w, 0.0) / (hi - lo)
    sg = max(sd, 1e-9) * math.sqrt(2.0)
    w = 0.5 * (math.erf((min(b, hi) - center) / sg) - math.erf((max(a, lo) - center) / sg))
    total = 0.5 * (math.erf((hi - center) / sg) - math.erf((lo - center) / sg))
    return max(w, 0.0) / total


@_jit
def _footprint_rect(cam, X, Y, Z, s, kind, width, height):
    """A voxel's footprint in one camera as a pixel rectangle.

    Returns ``(finite, seen, u0, u1, v0, v1, su, sv)``: whether the footprint
    is defined (the voxel in front of the camera), whether it meets the image,
    its clipped pixel ranges and its spreads.
    """
    u, v, su, sv = _footprint(cam, X, Y, Z, s)
    if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(su)
            and math.isfinite(sv)):
        return False, False, 0, -1, 0, -1, su, sv
    u0, u1, seen_u = _pixel_range(u, su, kind, width)
    v0, v1, seen_v = _pixel_range(v, sv, kind, height)
    return True, seen_u and seen_v, u0, u1, v0, v1, su, sv


@_jit
def _count_rect(used, part, c, v0, v1, u0, u1):
    """One footprint rectangle into the difference image ``used[part, c]``."""
    used[part, c, v0, u0] += 1
    used[part, c, v0, u1 + 1] -= 1
    used[part, c, v1 + 1, u0] -= 1
    used[part, c, v1 + 1, u1 + 1] += 1


@_jit
def _rect_sum(integral, c, v0, v1, u0, u1):
    return (integral[c, v1 + 1, u1 + 1] - integral[c, v0, u1 + 1]
            - integral[c, v1 + 1, u0] + integral[c, v0, u0])


@_pjit
def active_pass(cams, sizes, origin, s, shape, ix0, ix1, zero_int, lit_int, kind,
                region, use_region, active, used):
    """Active voxels of the slab ``ix0 <= ix < ix1``, and the pixels their footprints reach.

    ``zero_int`` and ``lit_int`` (C, H + 1, W + 1) are integral images of the
    pixels that measured zero and that measured something (both only where
    the pixel's line of sight meets the region, as the weight matrix's rows).
    A voxel inside the region (``region[k]`` when ``use_region``) is active
    when no footprint of it meets a zero pixel and some footprint meets a lit
    one: the columns ``C_b`` that :func:`tomorecon.projection.reduce_system`
    keeps. ``active`` (uint8, one per slab voxel, flat C order) receives the
    answer; ``used[p, c]`` (int32 difference images, one per part) counts the
    footprint rectangles of every voxel inside the region, so their prefix
    sums mark the pixels some voxel reaches (the weight matrix's rows).
    """
    ny, nz = shape[1], shape[2]
    n_lines = (ix1 - ix0) * ny
    n_cam = cams.shape[0]
    for part in nb.prange(N_PARTS):
        start = part * n_lines // N_PARTS
        stop = (part + 1) * n_lines // N_PARTS
        for line in range(start, stop):
            ix = ix0 + line // ny
            iy = line % ny
            X = origin[0] + (ix + 0.5) * s
            Y = origin[1] + (iy + 0.5) * s
            for iz in range(nz):
                k = line * nz + iz
                if use_region and region[k] == 0:
                    active[k] = 0
                    continue
                Z = origin[2] + (iz + 0.5) * s
                zero = False
                lit = False
                for c in range(n_cam):
                    _, seen, u0, u1, v0, v1, _, _ = _footprint_rect(
                        cams[c], X, Y, Z, s, kind, sizes[c, 0], sizes[c, 1])
                    if not seen:
                        continue
                    _count_rect(used, part, c, v0, v1, u0, u1)
                    if not zero and _rect_sum(zero_int, c, v0, v1, u0, u1) > 0:
                        zero = True
                    if not lit and _rect_sum(lit_int, c, v0, v1, u0, u1) > 0:
                        lit = True
                active[k] = 1 if (lit and not zero) else 0


@_pjit
def mark_rects(cams, sizes, origin, s, shape, flat, kind, used, half_max):
    """Count the footprint rectangles of the voxels ``flat`` into ``used[p]`` (difference
    images, one per part) and the widest half-footprint per camera and axis into
    ``half_max[p, c, axis]``: the grid's outer shell, whose footprints cover the
    image of the whole box."""
    ny, nz = shape[1], shape[2]
    n = flat.shape[0]
    n_cam = cams.shape[0]
    for part in nb.prange(N_PARTS):
        for j in range(part * n // N_PARTS, (part + 1) * n // N_PARTS):
            f = flat[j]
            ix = f // (ny * nz)
            rest = f - ix * ny * nz
            iy = rest // nz
            iz = rest - iy * nz
            X = origin[0] + (ix + 0.5) * s
            Y = origin[1] + (iy + 0.5) * s
            Z = origin[2] + (iz + 0.5) * s
            for c in range(n_cam):
                finite, seen, u0, u1, v0, v1, su, sv = _footprint_rect(
                    cams[c], X, Y, Z, s, kind, sizes[c, 0], sizes[c, 1])
                if not finite:
                    continue
                half_max[part, c, 0] = max(half_max[part, c, 0], _half_width(su, kind))
                half_max[part, c, 1] = max(half_max[part, c, 1], _half_width(sv, kind))
                if not seen:
                    continue
                _count_rect(used, part, c, v0, v1, u0, u1)


@_pjit
def active_pass_culled(cams, sizes, origin, s, shape, ix0, ix1, zero_mask, zero_int, lit_int,
                       uncovered_int, reach, kind, active, used):
    """:func:`active_pass` for a box region, culled: the same answer, most voxels cheaper.

    Every voxel's centre is projected into every camera first (one
    projection each, not seven). A voxel whose centre pixel measured zero is
    empty (that pixel lies in its footprint); only the others get their full
    footprints and the integral-image tests. Footprint rectangles are counted
    into ``used`` only where they can reach a pixel that the outer shell's
    footprints (:func:`mark_rects`, counted before) do not: where the box
    ``centre +- reach[c]`` (``reach`` bounds every half-footprint plus half a
    pixel) meets a pixel of ``uncovered_int`` (the integral image of the
    pixels no shell footprint reaches).
    """
    ny, nz = shape[1], shape[2]
    n_lines = (ix1 - ix0) * ny
    n_cam = cams.shape[0]
    for part in nb.prange(N_PARTS):
        start = part * n_lines // N_PARTS
        stop = (part + 1) * n_lines // N_PARTS
        for line in range(start, stop):
            ix = ix0 + line // ny
            iy = line % ny
            X = origin[0] + (ix + 0.5) * s
            Y = origin[1] + (iy + 0.5) * s
            for iz in range(nz):
                k = line * nz + iz
                Z = origin[2] + (iz + 0.5) * s
                candidate = True
                edge = 0
                for c in range(n_cam):
                    u, v = _project(cams[c], X, Y, Z)
                    if not (math.isfinite(u) and math.isfinite(v)):
                        edge |= 1 << c  # no cheap answer: the full footprint decides
                        continue
                    w, h = sizes[c, 0], sizes[c, 1]
                    ru = math.floor(u + 0.5)
                    rv = math.floor(v + 0.5)
                    if candidate and 0 <= ru < w and 0 <= rv < h and zero_mask[c, rv, ru]:
                        candidate = False
                    bu0 = math.floor(u - reach[c, 0] + 0.5)
                    bu1 = math.ceil(u + reach[c, 0] - 0.5)
                    bv0 = math.floor(v - reach[c, 1] + 0.5)
                    bv1 = math.ceil(v + reach[c, 1] - 0.5)
                    if bu1 < 0 or bv1 < 0 or bu0 > w - 1 or bv0 > h - 1:
                        continue
                    bu0 = int(max(bu0, 0.0))
                    bv0 = int(max(bv0, 0.0))
                    bu1 = int(min(bu1, w - 1.0))
                    bv1 = int(min(bv1, h - 1.0))
                    if _rect_sum(uncovered_int, c, bv0, bv1, bu0, bu1) > 0:
                        edge |= 1 << c
                if not candidate and edge == 0:
                    active[k] = 0
                    continue
                zero = not candidate
                lit = False
                for c in range(n_cam):
                    if zero and not (edge >> c) & 1:
                        continue
                    _, seen, u0, u1, v0, v1, _, _ = _footprint_rect(
                        cams[c], X, Y, Z, s, kind, sizes[c, 0], sizes[c, 1])
                    if not seen:
                        continue
                    if (edge >> c) & 1:
                        _count_rect(used, part, c, v0, v1, u0, u1)
                    if not zero and _rect_sum(zero_int, c, v0, v1, u0, u1) > 0:
                        zero = True
                    if not lit and _rect_sum(lit_int, c, v0, v1, u0, u1) > 0:
                        lit = True
                active[k] = 1 if (lit and not zero) else 0


@_pjit
def footprint_table(cams, sizes, origin, s, shape, flat, uv, spread):
    """Centres ``uv`` and spreads ``spread`` (n, C, 2) float32 of the voxels ``flat``.

    A camera that the voxel is at or behind gets NaN.
    """
    ny, nz = shape[1], shape[2]
    n_cam = cams.shape[0]
    for j in nb.prange(flat.shape[0]):
        f = flat[j]
        ix = f // (ny * nz)
        rest = f - ix * ny * nz
        iy = rest // nz
        iz = rest - iy * nz
        X = origin[0] + (ix + 0.5) * s
        Y = origin[1] + (iy + 0.5) * s
        Z = origin[2] + (iz + 0.5) * s
        for c in range(n_cam):
            u, v, su, sv = _footprint(cams[c], X, Y, Z, s)
            uv[j, c, 0] = u
            uv[j, c, 1] = v
            spread[j, c, 0] = su
            spread[j, c, 1] = sv


@_jit
def _ranges(uv, spread, j, c, width, height, kind):
    u = np.float64(uv[j, c, 0])
    v = np.float64(uv[j, c, 1])
    su = np.float64(spread[j, c, 0])
    sv = np.float64(spread[j, c, 1])
    if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(su) and math.isfinite(sv)):
        return u, v, su, sv, 0, -1, 0, -1
    u0, u1, seen_u = _pixel_range(u, su, kind, width)
    v0, v1, seen_v = _pixel_range(v, sv, kind, height)
    if not (seen_u and seen_v):
        return u, v, su, sv, 0, -1, 0, -1
    return u, v, su, sv, u0, u1, v0, v1


@_pjit
def count_block(uv, spread, c, width, height, rowid, kind, counts):
    """Entries of camera ``c`` in every voxel's column: its footprint's pixels that are rows."""
    for j in nb.prange(uv.shape[0]):
        _, _, _, _, u0, u1, v0, v1 = _ranges(uv, spread, j, c, width, height, kind)
        k = 0
        for pv in range(v0, v1 + 1):
            for pu in range(u0, u1 + 1):
                if rowid[pv * width + pu] >= 0:
                    k += 1
        counts[j] = k


@_pjit
def fill_block(uv, spread, c, width, height, rowid, kind, indptr, indices, data):
    """The column-major (CSC) weights of camera ``c``: rows local to the camera, ascending."""
    for j in nb.prange(uv.shape[0]):
        u, v, su, sv, u0, u1, v0, v1 = _ranges(uv, spread, j, c, width, height, kind)
        k = indptr[j]
        for pv in range(v0, v1 + 1):
            wv = _axis_weight(pv, v, sv, kind)
            for pu in range(u0, u1 + 1):
                r = rowid[pv * width + pu]
                if r >= 0:
                    indices[k] = r
                    data[k] = _axis_weight(pu, u, su, kind) * wv
                    k += 1


# --- products over a camera's column-major block, stored ------------------------------------


@_pjit
def csc_forward(indptr, indices, data, x, buffers, out):
    """``out = A x`` for column-major ``A``: a fixed split of the columns, one buffer each."""
    n = indptr.shape[0] - 1
    buffers[:] = 0
    for part in nb.prange(N_PARTS):
        buf = buffers[part]
        for j in range(part * n // N_PARTS, (part + 1) * n // N_PARTS):
            xj = x[j]
            if xj == 0:
                continue
            for k in range(indptr[j], indptr[j + 1]):
                buf[indices[k]] += data[k] * xj
    m = out.shape[0]
    for i in nb.prange(m):
        acc = buffers[0, i]
        for part in range(1, N_PARTS):
            acc += buffers[part, i]
        out[i] = acc


@_pjit
def csc_back_add(indptr, indices, data, y, out):
    """``out += A^T y`` for column-major ``A`` (a gather per column)."""
    n = indptr.shape[0] - 1
    for j in nb.prange(n):
        acc = out[j] * 0
        for k in range(indptr[j], indptr[j + 1]):
            w = data[k]
            if w != 0:
                acc += w * y[indices[k]]
        out[j] += acc


# --- products computed from the footprints, matrix-free -------------------------------------


#: Footprint widths (pixels per axis) whose axis weights are tabulated once per voxel.
_MAXW = 64


@_jit
def _tabulate(first, last, center, sd, kind, table):
    """Axis weights of pixels ``first .. last`` into ``table``; False when it is too short."""
    n = last - first + 1
    if n > table.shape[0]:
        return False
    for k in range(n):
        table[k] = _axis_weight(first + k, center, sd, kind)
    return True


@_pjit
def otf_forward(uv, spread, c, width, height, rowid, kind, x, buffers, out):
    """``out = A_c x`` for camera ``c``'s rows, its weights computed from the footprints."""
    n = uv.shape[0]
    buffers[:] = 0
    for part in nb.prange(N_PARTS):
        buf = buffers[part]
        wu = np.empty(_MAXW)
        for j in range(part * n // N_PARTS, (part + 1) * n // N_PARTS):
            xj = x[j]
            if xj == 0:
                continue
            u, v, su, sv, u0, u1, v0, v1 = _ranges(uv, spread, j, c, width, height, kind)
            tab = _tabulate(u0, u1, u, su, kind, wu)
            for pv in range(v0, v1 + 1):
                wv = _axis_weight(pv, v, sv, kind)
                row = pv * width
                for pu in range(u0, u1 + 1):
                    r = rowid[row + pu]
                    if r >= 0:
                        a = wu[pu - u0] if tab else _axis_weight(pu, u, su, kind)
                        w = np.float32(a * wv)
                        buf[r] += w * xj
    m = out.shape[0]
    for i in nb.prange(m):
        acc = buffers[0, i]
        for part in range(1, N_PARTS):
            acc += buffers[part, i]
        out[i] = acc


@_pjit
def otf_back_add(uv, spread, c, width, height, rowid, kind, y, out):
    """``out += A_c^T y`` for camera ``c``'s rows, from the footprints."""
    n = uv.shape[0]
    for part in nb.prange(N_PARTS):
        wu = np.empty(_MAXW)
        for j in range(part * n // N_PARTS, (part + 1) * n // N_PARTS):
            u, v, su, sv, u0, u1, v0, v1 = _ranges(uv, spread, j, c, width, height, kind)
            tab = _tabulate(u0, u1, u, su, kind, wu)
            acc = out[j] * 0
            for pv in range(v0, v1 + 1):
                wv = _axis_weight(pv, v, sv, kind)
                row = pv * width
                for pu in range(u0, u1 + 1):
                    r = rowid[row + pu]
                    if r >= 0:
                        a = wu[pu - u0] if tab else _axis_weight(pu, u, su, kind)
                        w = np.float32(a * wv)
                        if w != 0:
                            acc += w * y[r]
            out[j] += acc


@_pjit
def exp_update(x, t, scale):
    """``x *= exp(scale * t)``; a cell with ``t = -inf`` (a ray that measured zero) goes to 0."""
    for j in nb.prange(x.shape[0]):
        e = scale[j] * t[j]
        if e == -np.inf or t[j] == -np.inf:
            x[j] = 0
        else:
            x[j] *= math.exp(e)


@_pjit
def log_ratio(b, p, out):
    """``out = log(b / p)`` where both are positive; 0 where ``p <= 0``; -inf where
    ``b <= 0 < p``."""
    for i in nb.prange(b.shape[0]):
        if p[i] > 0:
            out[i] = math.log(b[i] / p[i]) if b[i] > 0 else -np.inf
        else:
            out[i] = 0
