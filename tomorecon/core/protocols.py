"""The protocols the stages meet at: projectors, frame sources and result stores.

A stage that needs a projector or a store asks for one of these protocols, not
for a class, so a stored matrix, a lattice geometry, a camera weight matrix or a
matrix-free projector computed on the fly plug in alike (in the spirit of
PyLops' ``LinearOperator`` and ASTRA's ``OpTomo``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

__all__ = ["FrameSource", "FrameStore", "Projector", "ResultStore"]


@runtime_checkable
class Projector(Protocol):
    """A linear, nonnegative projection ``b = A x`` from cells to rays.

    Rays are ordered camera by camera; ``ray_camera[i]`` is the camera of ray
    ``i`` and ``image_shapes[c]`` the image of camera ``c`` (its rays are some or
    all of that image's pixels). Every implementation passes the adjoint test
    ``<A x, y> = <x, A^T y>`` (``tests/projection/test_projectors.py``).

    Attributes
    ----------
    shape : (int, int)
        ``(n_rays, n_cells)``, the paper's ``(m, n)``.
    n_rays, n_cells, n_cameras : int
    image_shapes : tuple of tuple of int
    ray_camera : ndarray of int, shape (n_rays,)
    has_matrix : bool
        Whether :meth:`as_matrix` returns a stored matrix (LP and the
        uniqueness certificate need one; the iterative methods do not).
    """

    @property
    def shape(self) -> tuple[int, int]: ...

    @property
    def n_rays(self) -> int: ...

    @property
    def n_cells(self) -> int: ...

    @property
    def n_cameras(self) -> int: ...

    @property
    def image_shapes(self) -> tuple[tuple[int, ...], ...]: ...

    @property
    def ray_camera(self) -> np.ndarray: ...

    @property
    def has_matrix(self) -> bool: ...

    def forward(self, x: np.ndarray) -> np.ndarray:
        """``A x``: shape (n_cells,) to (n_rays,)."""
        ...

    def back(self, y: np.ndarray) -> np.ndarray:
        """``A^T y``: shape (n_rays,) to (n_cells,)."""
        ...

    def restrict(self, rows: np.ndarray | None = None,
                 cols: np.ndarray | None = None) -> Projector:
        """The projector of ``A[rows][:, cols]`` (None keeps all)."""
        ...

    def camera_block(self, camera: int) -> Projector:
        """The rows of one camera, ``A[ray_camera == camera]``."""
        ...

    def as_matrix(self) -> sp.csr_array:
        """The stored matrix; raises :class:`TomoreconError` when there is none."""
        ...


@runtime_checkable
class ResultStore(Protocol):
    """Where a sweep puts its rows as they arrive, and learns which are done.

    :class:`tomorecon.io.phase_store.PhaseStore` (SQLite) is one.
    """

    def bind(self, spec_json: str) -> None:
        """Record the sweep's spec, or refuse a store that holds another sweep."""
        ...

    def done(self) -> set[tuple]:
        """Keys of the rows already stored."""
        ...

    def add(self, row: dict) -> None:
        """Store one row, durably, before returning."""
        ...


@runtime_checkable
class FrameSource(Protocol):
    """Where the camera images of a series of frames come from.

    Recorded images on disk (:class:`tomorecon.io.frame_files.ImageSeries`) and a
    synthetic case rendered frame by frame
    (:class:`tomorecon.synthesis.frames.CaseFrames`) are both frame sources, so
    preprocessing, reconstruction and the time series work on either. A source
    is cheap to pickle (it holds paths or a case, never open files or images),
    so a Dask worker can take it and read its own frames.

    Attributes
    ----------
    camera_names : tuple of str
        One per camera, in the order of the images :meth:`read` returns (the
        rig's order once the source is matched to a rig).
    image_shapes : tuple of (int, int)
        Each camera's image array shape ``(height, width)``.
    frames : tuple of int
        The frame numbers the source holds, ascending.
    bit_depth : int
        Bits per sample of the recorded images (8, 12 or 16; 16 for float data).
    """

    @property
    def camera_names(self) -> tuple[str, ...]: ...

    @property
    def image_shapes(self) -> tuple[tuple[int, int], ...]: ...

    @property
    def frames(self) -> tuple[int, ...]: ...

    @property
    def bit_depth(self) -> int: ...

    def read(self, frame: int) -> list[np.ndarray]:
        """Every camera's image of one frame, float32 counts, read only now."""
        ...

    def describe(self) -> dict:
        """What the source is, for provenance (JSON-ready: kind, pattern or case, sizes)."""
        ...


@runtime_checkable
class FrameStore(Protocol):
    """Where a time series puts one reconstructed volume per frame.

    :class:`tomorecon.io.volume_store.VolumeStore` (Zarr) is one. Workers write
    volumes (:meth:`write_frame`, each frame its own chunks, so no two workers
    touch the same file); the process that runs the series marks a frame done
    (:meth:`mark_done`) only after its volume is written, so a killed run
    resumes from the frames marked done and rewrites the rest. A store is
    picklable (it holds a path), so workers open it themselves.
    """

    @property
    def frames(self) -> tuple[int, ...]: ...

    @property
    def shape(self) -> tuple[int, int, int]: ...

    def done_frames(self) -> set[int]: ...

    def write_frame(self, frame: int, volume: np.ndarray) -> None: ...

    def mark_done(self, frame: int, info: dict) -> None: ...

    def read_frame(self, frame: int) -> np.ndarray: ...
