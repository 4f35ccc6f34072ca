"""Projectors of a reduced camera system: stored weights, or footprints on the fly.

Both start from an :class:`~tomorecon.projection.active.ActiveSet` and the
footprint of every active voxel in every camera (its projected centre and
per-axis spreads, float32: :func:`footprint_table`). Their weights are the
standard ones of :mod:`tomorecon.projection.weights`, computed from those
float32 footprints in float64 and rounded to float32.

* :class:`StoredReducedProjector` (``"stored"``) holds the reduced matrix,
  one column-major (CSC) block per camera: float32 weights with int32
  indices, memory proportional to the reduced system's nonzeros
  (8 bytes each, plus 4 per voxel and camera).
* :class:`FootprintProjector` (``"onthefly"``) holds only the footprints, 16
  bytes per voxel and camera, and computes every weight when it is needed:
  for systems whose reduced matrix does not fit in memory.

The two give the same weights bit for bit (the same kernel code computes
them), so the same reconstruction. :func:`reduced_projector` picks one:
``"auto"`` keeps the stored matrix when it and the reconstruction's working
memory fit in the memory budget, and says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tomorecon.core import progress
from tomorecon.core.checks import check_int
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import available_memory, check_memory, format_bytes, format_count
from tomorecon.core.projector import check_indices, check_vector
from tomorecon.projection.active import ActiveSet

__all__ = ["FootprintProjector", "ProjectorChoice", "StoredReducedProjector",
           "footprint_table", "reduced_memory", "reduced_projector"]

PROJECTORS = ("stored", "onthefly", "auto")
_FOOTPRINT_BYTES = 16  # per voxel and camera: centre and spreads, float32
_CHUNK = 1 << 20  # voxels per chunk of the footprint and count passes


def footprint_table(active: ActiveSet) -> tuple[np.ndarray, np.ndarray]:
    """``(uv, spread)``, float32 (n_red, C, 2): every active voxel's footprint in every camera."""
    from tomorecon.projection import kernels as K

    params, sizes = K.camera_table(active.rig)
    n, n_cam = active.n_red, len(active.rig)
    uv = np.empty((n, n_cam, 2), np.float32)
    spread = np.empty((n, n_cam, 2), np.float32)
    origin = np.asarray(active.grid.origin, np.float64)
    shape = np.array(active.grid.shape, np.int64)
    with progress.task("footprints", total=n, unit="voxel") as bar:
        for s in range(0, n, _CHUNK):
            sl = slice(s, s + _CHUNK)
            K.footprint_table(params, sizes, origin, float(active.grid.voxel_size), shape,
                              active.cols[sl], uv[sl], spread[sl])
            bar.advance(min(_CHUNK, n - s))
    return uv, spread


def _kind(active: ActiveSet) -> int:
    from tomorecon.projection import kernels as K

    return K.BOX if active.footprint == "box" else K.GAUSSIAN


def _count_entries(active: ActiveSet, uv, spread) -> list[np.ndarray]:
    """Per camera, the nonzeros of every active voxel's column."""
    from tomorecon.projection import kernels as K

    kind = _kind(active)
    out = []
    for c, cam in enumerate(active.rig):
        counts = np.empty(active.n_red, np.int32)
        K.count_block(uv, spread, c, cam.width, cam.height, active.rowid[c], kind, counts)
        out.append(counts)
    return out


@dataclass(frozen=True)
class ProjectorChoice:
    """Which projector a reduced system got, and the memory arithmetic behind it."""

    kind: str  # "stored" or "onthefly"
    requested: str
    nnz: int
    stored_bytes: float
    onthefly_bytes: float
    budget: float
    reason: str

    def to_dict(self) -> dict:
        return {"projector": self.kind, "requested": self.requested, "nnz_reduced": self.nnz,
                "stored_bytes": self.stored_bytes, "onthefly_bytes": self.onthefly_bytes,
                "budget_bytes": self.budget, "reason": self.reason}

    def message(self) -> str:
        return (f"projector {self.kind} ({self.requested}): reduced matrix "
                f"{format_count(self.nnz)} nonzeros, {format_bytes(self.stored_bytes)} stored "
                f"or {format_bytes(self.onthefly_bytes)} of footprints; {self.reason}")


def reduced_memory(active: ActiveSet, nnz: int) -> tuple[float, float]:
    """Peak bytes of the reduced system held as a stored matrix, and as footprints alone.

    Stored: the matrix (8 bytes a nonzero, 4 per voxel and camera of column
    pointers) built while the footprints and the per-camera entry counts
    still exist (measured with tracemalloc: within 2 % on benchmark4). On the
    fly: the footprints. Both: one int32 per pixel, the pixels' row numbers.
    """
    n, n_cam = active.n_red, len(active.rig)
    footprints = float(_FOOTPRINT_BYTES) * n * n_cam
    maps = 4.0 * sum(cam.n_pixels for cam in active.rig)
    matrix = 8.0 * nnz + 4.0 * (n + 1) * n_cam
    # beside the matrix while it is built: the footprints, the entry counts (4 bytes a
    # voxel and camera) and one camera's column pointers being summed (8 more)
    return matrix + footprints + 12.0 * n * n_cam + maps + 65536.0, footprints + maps


def reduced_projector(active: ActiveSet, kind: str = "auto", *, working_bytes: float = 0.0,
                      max_memory: int | None = None):
    """The projector of an active set's reduced system, and the choice made.

    Parameters
    ----------
    active : ActiveSet
    kind : {"stored", "onthefly", "auto"}
        ``"auto"``: stored when the stored matrix plus ``working_bytes`` (what the
        solver needs beside it) fits in ``max_memory``, else on the fly.
    working_bytes : float
        Memory the caller needs beside the projector (volumes, solver vectors).
    max_memory : int, optional
        Bytes allowed; default the machine's memory.

    Returns
    -------
    (StoredReducedProjector or FootprintProjector, ProjectorChoice)
    """
    if kind not in PROJECTORS:
        raise TomoreconError(f"projector must be one of {', '.join(PROJECTORS)}, got {kind!r}")
    n_cam = len(active.rig)
    check_memory(float(_FOOTPRINT_BYTES) * active.n_red * n_cam + working_bytes,
                 "the footprints of the active voxels", max_memory,
                 detail=f"{format_count(active.n_red)} voxels x {n_cam} cameras")
    uv, spread = footprint_table(active)
    counts = _count_entries(active, uv, spread)
    nnz = int(sum(int(c.sum(dtype=np.int64)) for c in counts))
    stored_bytes, otf_bytes = reduced_memory(active, nnz)
    budget = float(max_memory) if max_memory is not None else float(available_memory())
    if kind == "auto":
        fits = stored_bytes + working_bytes <= 0.8 * budget
        chosen = "stored" if fits else "onthefly"
        reason = (f"the stored matrix and {format_bytes(working_bytes)} of working memory "
                  f"{'fit' if fits else 'do not fit'} in 80 % of {format_bytes(budget)}")
    else:
        chosen, reason = kind, "as asked"
    choice = ProjectorChoice(chosen, kind, nnz, stored_bytes, otf_bytes, budget, reason)
    if chosen == "onthefly":
        check_memory(otf_bytes + working_bytes, "the matrix-free reduced system", max_memory)
        return FootprintProjector(active, uv, spread), choice
    check_memory(stored_bytes + working_bytes, "the stored reduced matrix", max_memory,
                 detail=f"{format_count(nnz)} nonzeros")
    return StoredReducedProjector.build(active, uv, spread, counts), choice


# --------------------------------------------------------------------------- projectors


class _ReducedBase:
    """What both reduced camera projectors share: rays by camera, the protocol's bookkeeping.

    A projector covers some cameras of the active set (all, or one for
    :meth:`camera_block`); its rays are theirs, in camera order.
    """

    active: ActiveSet
    cameras: tuple[int, ...]
    has_cameras = True

    def _init_rays(self) -> None:
        off = self.active.row_offsets
        self._sizes = [int(off[c + 1] - off[c]) for c in self.cameras]
        self._offsets = np.concatenate([[0], np.cumsum(self._sizes)]).astype(np.int64)
        self._ray_camera = np.concatenate(
            [np.full(s, c, np.int64) for c, s in zip(self.cameras, self._sizes, strict=True)]
        ) if self.cameras else np.zeros(0, np.int64)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self._offsets[-1]), self.active.n_red)

    @property
    def n_rays(self) -> int:
        return self.shape[0]

    @property
    def n_cells(self) -> int:
        return self.shape[1]

    @property
    def n_cameras(self) -> int:
        return len(self.active.rig)

    @property
    def image_shapes(self) -> tuple[tuple[int, int], ...]:
        return self.active.image_shapes

    @property
    def ray_camera(self) -> np.ndarray:
        return self._ray_camera

    def _camera_slices(self):
        for k, c in enumerate(self.cameras):
            yield k, c, slice(int(self._offsets[k]), int(self._offsets[k + 1]))

    # products, float64 in and out (the protocol); the kernels take float32 too
    def forward(self, x: np.ndarray) -> np.ndarray:
        x = check_vector("x", x, self.n_cells, "one value per cell")
        out = np.empty(self.n_rays, dtype=np.float64)
        self._forward(x.astype(np.float64, copy=False), out)
        return out

    def back(self, y: np.ndarray) -> np.ndarray:
        y = check_vector("y", y, self.n_rays, "one value per ray")
        out = np.zeros(self.n_cells, dtype=np.float64)
        self._back_add(y.astype(np.float64, copy=False), out)
        return out

    def _forward(self, x, out) -> None:
        buffers = {}
        for k, c, sl in self._camera_slices():
            m = sl.stop - sl.start
            key = (m, x.dtype)
            if key not in buffers:
                buffers = {key: np.empty((8, m), dtype=x.dtype)}
            self._forward_camera(k, c, x, buffers[key], out[sl])

    def _back_add(self, y, out) -> None:
        for k, c, sl in self._camera_slices():
            self._back_camera(k, c, np.ascontiguousarray(y[sl]), out)

    def camera_block(self, camera: int):
        camera = check_int("camera", camera)
        if not 0 <= camera < self.n_cameras:
            raise TomoreconError(f"camera must be from 0 to {self.n_cameras - 1}, got {camera}")
        return self._with_cameras((camera,))

    def restrict(self, rows=None, cols=None):
        """``A[rows][:, cols]``: a camera block when ``rows`` are whole cameras, else stored."""
        if cols is None and rows is not None:
            r = check_indices("rows", rows, self.n_rays)
            for _k, c, sl in self._camera_slices():
                if r.size == sl.stop - sl.start and r.size and r[0] == sl.start \
                        and np.array_equal(r, np.arange(sl.start, sl.stop)):
                    return self._with_cameras((c,))
        if rows is None and cols is None:
            return self
        from tomorecon.projection.matrix import MatrixProjector

        full = MatrixProjector(self.as_matrix(), ray_camera=self.ray_camera,
                               image_shapes=self.image_shapes)
        return full.restrict(rows, cols)

    def sweep_ops(self, dtype, rows=None):
        """Compiled products for MART and SMART in ``dtype``: all rays, or one camera's."""
        P = self if rows is None else self.restrict(rows=rows)
        if not isinstance(P, _ReducedBase):
            return None
        return _SweepOps(P, np.dtype(dtype))

    def volume(self, x: np.ndarray, dtype=np.float32) -> np.ndarray:
        """The grid array (``grid.shape``) of a reduced solution: ``x`` on ``C_b``, 0 elsewhere."""
        x = check_vector("x", x, self.n_cells, "one value per cell")
        vol = np.zeros(self.active.grid.n_voxels, dtype=dtype)
        vol[self.active.cols] = x
        return vol.reshape(self.active.grid.shape)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.n_rays:,} rays x {self.n_cells:,} voxels, "
                f"cameras {list(self.cameras)})")


class _SweepOps:
    """MART/SMART products of a reduced camera projector, in one dtype."""

    def __init__(self, P: _ReducedBase, dtype: np.dtype):
        self.P = P
        self.dtype = dtype
        self.n_rays, self.n_cells = P.shape

    def forward(self, x, out) -> None:
        self.P._forward(x, out)

    def update(self, x, logr, scale) -> None:
        from tomorecon.projection import kernels as K

        t = np.zeros(self.n_cells, dtype=self.dtype)
        self.P._back_add(logr, t)
        K.exp_update(x, t, np.asarray(scale, dtype=self.dtype))

    def colsum(self) -> np.ndarray:
        return self.P.back(np.ones(self.n_rays))


class StoredReducedProjector(_ReducedBase):
    """The reduced matrix, stored: one CSC block per camera, float32 weights, int32 indices."""

    has_matrix = True

    def __init__(self, active: ActiveSet, blocks: list, cameras: tuple[int, ...] | None = None):
        self.active = active
        self.blocks = blocks  # per camera of the active set: (indptr, indices, data)
        self.cameras = tuple(range(len(active.rig))) if cameras is None else cameras
        self._init_rays()

    @classmethod
    def build(cls, active: ActiveSet, uv, spread, counts) -> StoredReducedProjector:
        from tomorecon.projection import kernels as K

        kind = _kind(active)
        blocks = []
        with progress.task("reduced weights", total=len(active.rig), unit="camera") as bar:
            for c, cam in enumerate(active.rig):
                nnz = int(counts[c].sum(dtype=np.int64))
                idx_t = np.int32 if nnz < 2**31 else np.int64
                indptr = np.zeros(active.n_red + 1, idx_t)
                np.cumsum(counts[c], out=indptr[1:])
                indices = np.empty(nnz, np.int32)
                data = np.empty(nnz, np.float32)
                K.fill_block(uv, spread, c, cam.width, cam.height, active.rowid[c], kind,
                             indptr, indices, data)
                blocks.append((indptr, indices, data))
                bar.advance()
        return cls(active, blocks)

    def _with_cameras(self, cameras):
        return StoredReducedProjector(self.active, self.blocks, cameras)

    @property
    def nnz(self) -> int:
        return int(sum(self.blocks[c][1].shape[0] for c in self.cameras))

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for c in self.cameras for a in self.blocks[c]))

    def _forward_camera(self, k, c, x, buffers, out) -> None:
        from tomorecon.projection import kernels as K

        indptr, indices, data = self.blocks[c]
        K.csc_forward(indptr, indices, data, x, buffers, out)

    def _back_camera(self, k, c, y, out) -> None:
        from tomorecon.projection import kernels as K

        indptr, indices, data = self.blocks[c]
        K.csc_back_add(indptr, indices, data, y, out)

    def as_matrix(self) -> sp.csr_array:
        """The reduced matrix as CSR (float64 copy; for LP, the certificate and tests)."""
        parts = []
        for c in self.cameras:
            indptr, indices, data = self.blocks[c]
            m = int(self.active.row_offsets[c + 1] - self.active.row_offsets[c])
            parts.append(sp.csc_array((data.astype(np.float64), indices, indptr),
                                      shape=(m, self.n_cells)))
        if not parts:
            return sp.csr_array((0, self.n_cells))
        return sp.csr_array(sp.vstack(parts, format="csr"))


class FootprintProjector(_ReducedBase):
    """The reduced system without its matrix: weights computed from the footprints."""

    has_matrix = False

    def __init__(self, active: ActiveSet, uv: np.ndarray, spread: np.ndarray,
                 cameras: tuple[int, ...] | None = None):
        self.active = active
        self.uv = uv
        self.spread = spread
        self.cameras = tuple(range(len(active.rig))) if cameras is None else cameras
        self._kind = _kind(active)
        self._init_rays()

    def _with_cameras(self, cameras):
        return FootprintProjector(self.active, self.uv, self.spread, cameras)

    @property
    def nbytes(self) -> int:
        return int(self.uv.nbytes + self.spread.nbytes)

    def _forward_camera(self, k, c, x, buffers, out) -> None:
        from tomorecon.projection import kernels as K

        cam = self.active.rig[c]
        K.otf_forward(self.uv, self.spread, c, cam.width, cam.height, self.active.rowid[c],
                      self._kind, x, buffers, out)

    def _back_camera(self, k, c, y, out) -> None:
        from tomorecon.projection import kernels as K

        cam = self.active.rig[c]
        K.otf_back_add(self.uv, self.spread, c, cam.width, cam.height, self.active.rowid[c],
                       self._kind, y, out)

    def as_matrix(self) -> sp.csr_array:
        raise TomoreconError("the matrix-free (onthefly) projector stores no matrix; use "
                             "projector='stored' for lp, l1 and the certificate")

    def materialize(self) -> StoredReducedProjector:
        """The same system as a stored matrix (for tests and small systems)."""
        counts = _count_entries(self.active, self.uv, self.spread)
        full = StoredReducedProjector.build(self.active, self.uv, self.spread, counts)
        return full._with_cameras(self.cameras)
