"""The TOML form of ``tomorecon reconstruct --images``: a recorded series' run file.

Example (every path relative to the file's folder)::

    rig = "rig.toml"
    images = "RUN/{camera}/B{frame:05d}.tif"
    frames = "0:100"                      # optional: A:B (B excluded), A, or A,B,C
    volume = "-4 4 -4 4 -1.75 1.75 mm"    # X0 X1 Y0 Y1 Z0 Z1
    voxel = "0.1 mm"
    out = "volumes.zarr"
    dt = "1 ms"                           # optional: time between frames, for piv --volumes
    vti = "vti"                           # optional: a .vti file per frame in this folder

    [preprocess]                          # tomorecon.preprocess.PreprocessConfig's keys
    subtract_minimum = "sliding"
    minimum_window = 5
    smooth = 0.7
    threshold = 12

    [reconstruction]
    method = "smart"                      # smart, mart, l1, lp
    n_sweeps = 50
    relaxation = 1.0
    projector = "auto"                    # auto, stored, onthefly
    footprint = "box"                     # box, gaussian

    [run]
    workers = 2                           # local Dask workers; 0 runs here without Dask
    scheduler = "tcp://host:8786"         # or a running cluster
    threads = 1

Every value the command line also takes may be given there instead; the
command line wins.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import read_toml_file
from tomorecon.io.units import parse_number, parse_quantity_text, parse_vector
from tomorecon.preprocess import PreprocessConfig

__all__ = ["SeriesFile", "load_series_file", "parse_box", "parse_length"]

_TOP = {"rig", "images", "frames", "volume", "voxel", "out", "dt", "vti", "preprocess",
        "reconstruction", "run"}
_RECONSTRUCTION = {"method", "n_sweeps", "relaxation", "projector", "footprint"}
_RUN = {"workers", "scheduler", "threads"}


@dataclass(frozen=True)
class SeriesFile:
    """A run file's values, validated, paths resolved against its folder (None: not given)."""

    path: Path
    rig: Path | None = None
    images: str | None = None
    frames: str | None = None
    box: tuple[float, ...] | None = None
    voxel: float | None = None
    out: Path | None = None
    dt: float | None = None
    vti: Path | None = None
    preprocess: PreprocessConfig | None = None
    reconstruction: dict = field(default_factory=dict)
    run: dict = field(default_factory=dict)


def parse_length(key: str, text: object) -> float:
    """A length such as ``0.1mm``, ``0.1 mm`` or ``100 um``, in mm."""
    return parse_quantity_text(key, text, "length")


def parse_box(key: str, text: object) -> tuple[float, ...]:
    """``"X0 X1 Y0 Y1 Z0 Z1 mm"`` (or six lengths): the box in mm, each end above its start."""
    box = parse_vector(key, text, "length", n=6)
    for axis, (lo, hi) in zip("XYZ", (box[0:2], box[2:4], box[4:6]), strict=True):
        if not hi > lo:
            raise TomoreconError(f"{key}: {axis}1 must exceed {axis}0, got {axis}0 = {lo:g} and "
                                 f"{axis}1 = {hi:g} mm")
    return box


def load_series_file(path: str | Path) -> SeriesFile:
    """Read and validate a run file (see the module docstring).

    Raises
    ------
    TomoreconError
        Naming the key: an unknown key, a wrong unit, a bad value.
    """
    path = Path(path)
    data = read_toml_file(path, "config")
    base = path.parent
    extra = sorted(set(data) - _TOP)
    if extra:
        raise TomoreconError(f"{extra[0]}: unknown key in {path.name}; allowed: "
                             f"{', '.join(sorted(_TOP))}")

    def text(key: str) -> str | None:
        value = data.get(key)
        if value is not None and not isinstance(value, str):
            raise TomoreconError(f"{key}: expected a string, got {value!r}")
        return value

    def resolved(key: str) -> Path | None:
        value = text(key)
        return None if value is None else (base / value)

    images = text("images")
    if images is not None and not Path(images).is_absolute():
        images = str(base / images)
    frames = data.get("frames")
    if frames is not None and not isinstance(frames, str | int):
        raise TomoreconError(f"frames: expected \"A:B\", a frame number or \"A,B,C\", got "
                             f"{frames!r}")
    recon = _table(data, "reconstruction", _RECONSTRUCTION)
    for key in ("method", "projector", "footprint"):
        if key in recon and not isinstance(recon[key], str):
            raise TomoreconError(f"reconstruction.{key}: expected a string, got {recon[key]!r}")
    if "n_sweeps" in recon:
        recon["n_sweeps"] = parse_number("reconstruction.n_sweeps", recon["n_sweeps"],
                                         minimum=1, integer=True)
    if "relaxation" in recon:
        recon["relaxation"] = parse_number("reconstruction.relaxation", recon["relaxation"],
                                           minimum=0.0, strict=True)
    run = _table(data, "run", _RUN)
    for key in ("workers", "threads"):
        if key in run:
            run[key] = parse_number(f"run.{key}", run[key], minimum=0 if key == "workers" else 1,
                                    integer=True)
    if "scheduler" in run and not isinstance(run["scheduler"], str):
        raise TomoreconError(f"run.scheduler: expected an address string, got "
                             f"{run['scheduler']!r}")
    pre = data.get("preprocess")
    return SeriesFile(
        path=path, rig=resolved("rig"), images=images,
        frames=None if frames is None else str(frames),
        box=None if "volume" not in data else parse_box("volume", data["volume"]),
        voxel=None if "voxel" not in data else parse_length("voxel", data["voxel"]),
        out=resolved("out"),
        dt=None if "dt" not in data else parse_quantity_text("dt", data["dt"], "time"),
        vti=resolved("vti"),
        preprocess=None if pre is None else PreprocessConfig.from_dict(pre, "preprocess"),
        reconstruction=recon, run=run)


def _table(data: dict, name: str, allowed: set) -> dict:
    table = data.get(name, {})
    if not isinstance(table, dict):
        raise TomoreconError(f"{name}: expected a table [{name}]")
    extra = sorted(set(table) - allowed)
    if extra:
        raise TomoreconError(f"{name}.{extra[0]}: unknown key; allowed in [{name}]: "
                             f"{', '.join(sorted(allowed))}")
    return dict(table)
