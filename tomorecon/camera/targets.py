"""Calibration targets: plates with a regular grid of dots, and the world frame they define.

A calibration target is a flat plate carrying a square grid of circular dots
(white on a dark plate), of ``n_dots = (nx, ny)`` dots at ``pitch_mm``. A
fiducial fixes the origin: either a *large* dot (``fiducial_scale`` times the
diameter) or a *missing* one, at grid index ``fiducial_index``. The plate is
imaged either

* at several positions of a traverse along Z (``z_positions_mm``, one image
  per camera at each: a *view*), or
* as a two-level plate (``level_step_mm``): a second grid of dots on a lower
  level, offset by half a pitch in X and Y (one dot at the centre of every
  cell of the first grid, ``(nx - 1) x (ny - 1)`` dots), as LaVision's
  two-level plates are made,

or both (a two-level plate traversed).

World frame
-----------
The target defines the world frame, as labs do: the plate plane is the world
XY plane (its rows along X, its columns along Y), Z is normal to it, and the
origin is the centre of the fiducial dot at ``Z = 0``. Dot ``(ix, iy)`` of the
first level (level 0) in view ``k`` lies at::

    X = (ix - fx) * pitch,   Y = (iy - fy) * pitch,   Z = z_positions_mm[k]

with ``(fx, fy) = fiducial_index``, and dot ``(ix, iy)`` of the second level
(level 1, ``0 <= ix < nx - 1``, ``0 <= iy < ny - 1``) at::

    X = (ix - fx + 1/2) * pitch,   Y = (iy - fy + 1/2) * pitch,
    Z = z_positions_mm[k] + level_step_mm

``z_positions_mm`` are the traverse's readings in the world frame: the origin
is the fiducial at the position read as 0, by default the first
(``z_positions_mm = [0.0]``). A positive ``level_step_mm`` puts the second
level at larger Z, which is *deeper* (further from the cameras) for cameras
that look along +Z from the side Z < 0, the side the plate's dots face (as
tomorecon's rigs do): the second level is the recessed one.

References
----------
.. [1] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
   "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
   doi:10.1007/s00348-006-0212-z (calibration with a dot target traversed in depth)
.. [2] S. M. Soloff, R. J. Adrian, Z.-C. Liu, "Distortion compensation for
   generalized stereoscopic particle image velocimetry", Meas. Sci. Technol.
   8, 1441-1454 (1997), doi:10.1088/0957-0233/8/12/008
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError

__all__ = ["FIDUCIALS", "TARGET_KEYS", "CalibrationTarget", "TargetMatch"]

FIDUCIALS = ("large", "missing")

#: The keys of a target table (TOML or dict), units in the names.
TARGET_KEYS = ("pitch_mm", "dot_diameter_mm", "n_dots", "fiducial", "fiducial_scale",
               "fiducial_index", "level_step_mm", "z_positions_mm")


def _pair(name: str, value: object) -> tuple[int, int]:
    if (not isinstance(value, Sequence | np.ndarray) or isinstance(value, str)
            or len(value) != 2):
        raise TomoreconError(f"{name} must be 2 integers [nx, ny], got {value!r}")
    return (check_int(f"{name}[0]", value[0]), check_int(f"{name}[1]", value[1]))


@dataclass(frozen=True, repr=False)
class CalibrationTarget(CompactRepr):
    """A dot-grid calibration plate, one level or two, at one or several Z positions.

    The world frame is the plate's (see :mod:`tomorecon.camera.targets`).

    Attributes
    ----------
    pitch_mm : float
        Distance between neighbouring dot centres, mm; more than 2 dot diameters.
    dot_diameter_mm : float
        Dot diameter, mm, > 0.
    n_dots : (int, int)
        ``(nx, ny)`` dots of the first level along X and Y, each at least 3.
    fiducial : {"large", "missing"}
        The mark at ``fiducial_index``: a dot ``fiducial_scale`` times larger,
        or no dot.
    fiducial_scale : float
        Diameter of the large fiducial over ``dot_diameter_mm``, from 1.2 (the
        smallest a detector tells apart from perspective and blur) up to what
        leaves a gap of at least a fifth of the pitch to the neighbours.
    fiducial_index : (int, int) or None
        ``(ix, iy)`` of the fiducial, not on the grid's edge (a hole must be
        surrounded to be found); default the dot nearest the plate's centre,
        ``((nx - 1) // 2, (ny - 1) // 2)``.
    level_step_mm : float or None
        Two-level plate: Z of the second level minus Z of the first, mm
        (nonzero; positive is deeper for cameras on the Z < 0 side). None for a
        one-level plate.
    z_positions_mm : tuple of float
        World Z of the first level in each view (the traverse positions), mm,
        distinct; default ``(0.0,)``.

    Raises
    ------
    TomoreconError
        Naming the attribute for a value out of range.
    """

    pitch_mm: float
    dot_diameter_mm: float
    n_dots: tuple[int, int]
    fiducial: Literal["large", "missing"] = "large"
    fiducial_scale: float = 1.6
    fiducial_index: tuple[int, int] | None = None
    level_step_mm: float | None = None
    z_positions_mm: tuple[float, ...] = field(default=(0.0,))

    def __post_init__(self) -> None:
        pitch = check_float("pitch_mm", self.pitch_mm, minimum=0.0, strict=True)
        d = check_float("dot_diameter_mm", self.dot_diameter_mm, minimum=0.0, strict=True)
        if pitch <= 2.0 * d:
            raise TomoreconError(f"pitch_mm must be more than 2 dot diameters "
                                 f"(2 x {d:g} = {2 * d:g} mm), got {pitch:g}")
        nx, ny = _pair("n_dots", self.n_dots)
        if nx < 3 or ny < 3:
            raise TomoreconError(f"n_dots must be at least 3 x 3 (a fiducial needs neighbours "
                                 f"on every side), got {nx} x {ny}")
        if self.fiducial not in FIDUCIALS:
            raise TomoreconError(f"fiducial must be 'large' or 'missing', got "
                                 f"{self.fiducial!r}")
        scale = check_float("fiducial_scale", self.fiducial_scale)
        step = self.level_step_mm
        if step is not None:
            step = check_float("level_step_mm", step)
            if step == 0.0:
                raise TomoreconError("level_step_mm must be nonzero (the second level's Z "
                                     "minus the first's, mm), or absent for a one-level plate")
        if self.fiducial == "large":
            # the nearest neighbour: a pitch away, or pitch / sqrt(2) on a two-level plate
            near = pitch / math.sqrt(2.0) if step is not None else pitch
            top = 2.0 * (near - 0.2 * pitch) / d - 1.0
            if not 1.2 <= scale <= top:
                raise TomoreconError(
                    f"fiducial_scale must lie from 1.2 to {top:.3g} (a gap of a fifth of the "
                    f"pitch to the nearest dot) for a {pitch:g} mm pitch and "
                    f"{d:g} mm dots, got {scale:g}")
        idx = self.fiducial_index
        if idx is None:
            idx = ((nx - 1) // 2, (ny - 1) // 2)
        fx, fy = _pair("fiducial_index", idx)
        if not (1 <= fx <= nx - 2 and 1 <= fy <= ny - 2):
            raise TomoreconError(f"fiducial_index must lie inside the grid, not on its edge: "
                                 f"ix from 1 to {nx - 2}, iy from 1 to {ny - 2}; got "
                                 f"[{fx}, {fy}]")
        zs = self.z_positions_mm
        if isinstance(zs, numbers.Real):
            zs = (zs,)
        if not isinstance(zs, Sequence | np.ndarray) or isinstance(zs, str) or len(zs) == 0:
            raise TomoreconError(f"z_positions_mm must be a non-empty list of numbers (mm), "
                                 f"got {self.z_positions_mm!r}")
        zs = tuple(check_float(f"z_positions_mm[{k}]", z) for k, z in enumerate(zs))
        if len(set(zs)) != len(zs):
            raise TomoreconError(f"z_positions_mm must be distinct, got {list(zs)}")
        for name, value in (("pitch_mm", pitch), ("dot_diameter_mm", d), ("n_dots", (nx, ny)),
                            ("fiducial_scale", scale), ("fiducial_index", (fx, fy)),
                            ("level_step_mm", step), ("z_positions_mm", zs)):
            object.__setattr__(self, name, value)

    # --- geometry --------------------------------------------------------------------------

    @property
    def n_levels(self) -> int:
        """1, or 2 for a two-level plate."""
        return 1 if self.level_step_mm is None else 2

    @property
    def views(self) -> tuple[float, ...]:
        """The Z positions of the first level, one per view (one image per camera each), mm."""
        return self.z_positions_mm

    @property
    def n_views(self) -> int:
        return len(self.z_positions_mm)

    @property
    def fiducial_radius_mm(self) -> float:
        """Radius of the fiducial dot (0 for a missing one), mm."""
        if self.fiducial == "missing":
            return 0.0
        return 0.5 * self.fiducial_scale * self.dot_diameter_mm

    def level_z(self, view: int, level: int = 0) -> float:
        """World Z of a level (0 or 1) in a view, mm."""
        view = self._view(view)
        level = check_int("level", level, minimum=0, maximum=self.n_levels - 1)
        return self.z_positions_mm[view] + (self.level_step_mm if level == 1 else 0.0)

    def _view(self, view: int) -> int:
        return check_int("view", view, minimum=0, maximum=self.n_views - 1)

    def grid_ids(self, level: int = 0) -> np.ndarray:
        """``(ix, iy)`` of every grid node of a level (the fiducial's too), shape (M, 2).

        In order of ``iy``, then ``ix`` (row by row).
        """
        level = check_int("level", level, minimum=0, maximum=self.n_levels - 1)
        nx, ny = self.n_dots
        if level == 1:
            nx, ny = nx - 1, ny - 1
        iy, ix = np.mgrid[0:ny, 0:nx]
        return np.column_stack([ix.ravel(), iy.ravel()]).astype(np.int64)

    def plate_xy(self, ids: np.ndarray) -> np.ndarray:
        """Plate coordinates ``(X, Y)`` in mm of dot ids ``(ix, iy, level)``, shape (M, 2)."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1, 3)
        fx, fy = self.fiducial_index
        half = np.where(ids[:, 2] == 1, 0.5, 0.0)
        return np.column_stack([(ids[:, 0] - fx + half) * self.pitch_mm,
                                (ids[:, 1] - fy + half) * self.pitch_mm])

    def is_fiducial(self, ids: np.ndarray) -> np.ndarray:
        """Which of the ids ``(ix, iy, level)`` (M, 3) is the fiducial, shape (M,) bool."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1, 3)
        fx, fy = self.fiducial_index
        return (ids[:, 0] == fx) & (ids[:, 1] == fy) & (ids[:, 2] == 0)

    def world_points(self, view: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates and ids of every dot that exists in a view.

        Parameters
        ----------
        view : int
            Index into :attr:`views`.

        Returns
        -------
        points : ndarray, shape (M, 3), mm
            Dot centres (a missing fiducial excluded).
        ids : ndarray, shape (M, 3), int
            ``(ix, iy, level)``, level 0 first, each level row by row.
        """
        view = self._view(view)
        parts = []
        for level in range(self.n_levels):
            g = self.grid_ids(level)
            parts.append(np.column_stack([g, np.full(g.shape[0], level, dtype=np.int64)]))
        ids = np.concatenate(parts)
        if self.fiducial == "missing":
            ids = ids[~self.is_fiducial(ids)]
        xy = self.plate_xy(ids)
        z = np.where(ids[:, 2] == 1, self.level_z(view, 1) if self.n_levels == 2 else 0.0,
                     self.level_z(view, 0))
        return np.column_stack([xy, z]), ids

    def dot_radii(self, ids: np.ndarray) -> np.ndarray:
        """Radius in mm of each dot ``(ix, iy, level)`` (the fiducial's own), shape (M,)."""
        r = np.full(np.asarray(ids).reshape(-1, 3).shape[0], 0.5 * self.dot_diameter_mm)
        r[self.is_fiducial(ids)] = self.fiducial_radius_mm
        return r

    @property
    def extent_mm(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((x_min, x_max), (y_min, y_max))`` of the first level's dot centres, mm."""
        (nx, ny), (fx, fy), p = self.n_dots, self.fiducial_index, self.pitch_mm
        return ((-fx * p, (nx - 1 - fx) * p), (-fy * p, (ny - 1 - fy) * p))

    # --- serialisation ---------------------------------------------------------------------

    def to_dict(self) -> dict:
        """Plain values, units in the key names; :meth:`from_dict` reads them back."""
        out = {"pitch_mm": self.pitch_mm, "dot_diameter_mm": self.dot_diameter_mm,
               "n_dots": list(self.n_dots), "fiducial": self.fiducial}
        if self.fiducial == "large":
            out["fiducial_scale"] = self.fiducial_scale
        out["fiducial_index"] = list(self.fiducial_index)
        if self.level_step_mm is not None:
            out["level_step_mm"] = self.level_step_mm
        out["z_positions_mm"] = list(self.z_positions_mm)
        return out

    @classmethod
    def from_dict(cls, data: dict, *, where: str = "target") -> CalibrationTarget:
        """A target from a table with the keys of :data:`TARGET_KEYS`.

        ``pitch_mm``, ``dot_diameter_mm`` and ``n_dots`` are required; unknown
        keys are rejected by name. ``where`` prefixes the messages (a file name,
        a TOML table).
        """
        if not isinstance(data, dict):
            raise TomoreconError(f"{where}: expected a table of target keys, got "
                                 f"{type(data).__name__}")
        unknown = sorted(set(data) - set(TARGET_KEYS))
        if unknown:
            raise TomoreconError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                                 f"{', '.join(TARGET_KEYS)}")
        missing = [k for k in ("pitch_mm", "dot_diameter_mm", "n_dots") if k not in data]
        if missing:
            raise TomoreconError(f"{where}: missing key(s) {', '.join(missing)}")
        kw = dict(data)
        if "z_positions_mm" in kw:
            zs = kw["z_positions_mm"]
            kw["z_positions_mm"] = tuple(zs) if isinstance(zs, list | tuple) else zs
        for key in ("n_dots", "fiducial_index"):
            if isinstance(kw.get(key), list):
                kw[key] = tuple(kw[key])
        try:
            return cls(**kw)
        except TomoreconError as exc:
            raise TomoreconError(f"{where}: {exc}") from None

    def _repr_items(self) -> list[tuple[str, str]]:
        items = [("pitch_mm", short_value(self.pitch_mm)),
                 ("dot_diameter_mm", short_value(self.dot_diameter_mm)),
                 ("n_dots", f"{self.n_dots[0]}x{self.n_dots[1]}"),
                 ("fiducial", f"{self.fiducial} at {list(self.fiducial_index)}")]
        if self.level_step_mm is not None:
            items.append(("level_step_mm", short_value(self.level_step_mm)))
        items.append(("z_positions_mm", short_value(list(self.z_positions_mm))))
        return items


@dataclass(frozen=True, eq=False, repr=False)
class TargetMatch(CompactRepr):
    """Correspondences of one camera's image of a target in one view.

    Attributes
    ----------
    world : ndarray, shape (M, 3), mm
        Dot centres in the target's world frame.
    image : ndarray, shape (M, 2), px
        Detected dot centroids ``(u, v)``.
    ids : ndarray, shape (M, 3), int
        ``(ix, iy, level)`` of each dot.
    level : ndarray, shape (M,), int
        ``ids[:, 2]``: 0 for the first level, 1 for the second.
    view : int
    camera_name : str
    plane : ndarray, shape (M,), int
        One label per distinct Z plane of the target: ``view * n_levels + level``
        as :func:`~tomorecon.camera.target_detection.match_target` sets it
        (``view * 2 + level`` if not given).
    """

    world: np.ndarray
    image: np.ndarray
    ids: np.ndarray
    level: np.ndarray
    view: int = 0
    camera_name: str = "camera"
    plane: np.ndarray | None = None

    _repr_fields = ("camera_name", "view", "n_points", "world", "image")

    def __post_init__(self) -> None:
        world = np.asarray(self.world, dtype=np.float64).reshape(-1, 3)
        image = np.asarray(self.image, dtype=np.float64).reshape(-1, 2)
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1, 3)
        level = np.asarray(self.level, dtype=np.int64).reshape(-1)
        if not world.shape[0] == image.shape[0] == ids.shape[0] == level.shape[0]:
            raise TomoreconError(f"world, image, ids and level must have one row per dot, got "
                                 f"{world.shape[0]}, {image.shape[0]}, {ids.shape[0]} and "
                                 f"{level.shape[0]}")
        plane = self.plane
        plane = (np.asarray(plane, dtype=np.int64).reshape(-1) if plane is not None
                 else level + 2 * int(self.view))
        for name, arr in (("world", world), ("image", image), ("ids", ids), ("level", level),
                          ("plane", plane)):
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @property
    def n_points(self) -> int:
        return int(self.world.shape[0])
