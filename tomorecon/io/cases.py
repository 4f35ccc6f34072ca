"""TOML case files: a whole synthetic experiment, with units, unknown keys rejected.

A case file (see ``data_synth/*.toml``)::

    name = "tiny"
    seed = 1

    [rig]
    arrangement = "cross"          # cross | circular | inline
    tilt = "30 deg"                # cross, circular
    n_cameras = 4                  # circular
    angles = ["-30 deg", "0 deg", "30 deg"]   # inline
    distance = "500 mm"
    focal_length = "50 mm"
    pixel_pitch = "10 um"
    image_size = [64, 64]          # width, height in pixels

    [volume]
    center = "0 0 0 mm"
    size = "5.76 5.76 1.44 mm"
    voxel_size = "0.09 mm"
    region = "box"                 # box | cylinder | a mesh file (relative to the case)
    # radius = "2 mm", height = "1 mm" for a cylinder along z

    [seeding]
    ppp = 0.05                     # particles per pixel, or count = 200
    intensity = "constant"         # constant | uniform | normal | lognormal
    intensity_mean = 1000          # counts in a particle image
    intensity_spread = 0

    [imaging]
    particle_diameter = "3 px"     # e^-2 diameter d_tau = 4 sigma
    background = 20                # counts
    read_noise = 2                 # counts
    shot_noise = true
    gain = 1.0                     # electrons per count
    bit_depth = 16                 # 8, 12 or 16

    [flow]
    kind = "lamb_oseen"            # uniform | rotation | lamb_oseen | taylor_green | shear
    dt = "1 ms"
    circulation = "2000 mm^2/s"
    core_radius = "1 mm"

    [reconstruction]
    method = "smart"
    n_sweeps = 50
    zero_threshold = 6             # counts above background

    # optional: the rig the reconstruction uses differs from the true rig above,
    # which renders the images; one entry per camera in each list (omitted: none)
    [calibration_error]
    rotation_deg = [[0, 0.01, 0], [0, 0, 0], [-0.01, 0, 0], [0, 0, 0.05]]  # about the
                                   # camera's own x, y, z axes (x along image rows' u)
    translation_mm = [[0, 0, 0], [0.05, 0, 0], [0, 0, 0], [0, 0, 0]]  # camera centre, world
    focal_pct = [0, 0.1, 0, 0]     # both focal lengths scaled by 1 + focal_pct / 100
    principal_point_px = [[0, 0], [0, 0], [0.5, 0], [0, 0]]
    # or instead of the lists: standard deviations of a normal draw per component
    # random = { rotation_deg = 0.01, translation_mm = 0.05, focal_pct = 0.1, seed = 1 }

    # optional: a light sheet thinner than the volume; particles outside it are dark
    [illumination]
    profile = "tophat"             # tophat | gaussian
    thickness = "1 mm"             # top-hat full width, or Gaussian FWHM
    center_z = "0 mm"              # default: the volume's centre z
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from tomorecon.core.errors import TomoreconError
from tomorecon.io.units import parse_number, parse_quantity, parse_vector
from tomorecon.solvers.config import ReconstructionConfig
from tomorecon.synthesis.case import (
    CalibrationErrorConfig,
    CaseConfig,
    FlowConfig,
    IlluminationConfig,
    ImagingConfig,
    RigConfig,
    SeedingConfig,
    VolumeConfig,
)

# flow parameters: name in the file -> (name in tomorecon.synthesis.flows, dimension)
FLOW_PARAMS = {
    "uniform": {"velocity": ("velocity", "velocity", 3)},
    "rotation": {"omega": ("omega", "angular_velocity", 3), "center": ("center", "length", 3)},
    "lamb_oseen": {"circulation": ("circulation", "circulation", 1),
                   "core_radius": ("core_radius", "length", 1),
                   "center": ("center", "length", 3), "axis": ("axis", None, 3)},
    "taylor_green": {"amplitude": ("amplitude", "velocity", 1),
                     "wavelength": ("wavelength", "length", 1)},
    "shear": {"rate": ("rate", "rate", 1), "flow_axis": ("flow_axis", "axis", 1),
              "gradient_axis": ("gradient_axis", "axis", 1)},
}
FLOW_KIND_NAMES = {kind: kind for kind in FLOW_PARAMS}  # the names of flows.make_flow


class _Section:
    """Reads one table, remembering which keys were used, to reject the rest by name."""

    def __init__(self, data: dict, path: str):
        if not isinstance(data, dict):
            raise TomoreconError(f"{path}: expected a table")
        self.data, self.path, self.used = data, path, set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def get(self, name: str, default=None, required: bool = False):
        self.used.add(name)
        if name not in self.data:
            if required:
                raise TomoreconError(f"{self.key(name)}: missing")
            return default
        return self.data[name]

    def has(self, name: str) -> bool:
        return name in self.data

    def done(self, allowed: set | None = None) -> None:
        extra = sorted(set(self.data) - self.used - (allowed or set()))
        if extra:
            allowed_all = sorted(self.used | (allowed or set()))
            raise TomoreconError(f"{self.key(extra[0])}: unknown key; allowed in "
                                 f"[{self.path or 'top level'}]: {', '.join(allowed_all)}")


def _rig(sec: _Section) -> RigConfig:
    arrangement = sec.get("arrangement", "cross")
    if arrangement not in ("cross", "circular", "inline"):
        raise TomoreconError(f"{sec.key('arrangement')}: must be cross, circular or inline, got "
                             f"{arrangement!r}")
    size = sec.get("image_size", required=True)
    if not (isinstance(size, list) and len(size) == 2):
        raise TomoreconError(f"{sec.key('image_size')}: expected [width, height] in pixels")
    w = parse_number(sec.key("image_size[0]"), size[0], minimum=1, integer=True)
    h = parse_number(sec.key("image_size[1]"), size[1], minimum=1, integer=True)
    kw = {
        "arrangement": arrangement,
        "distance": parse_quantity(sec.key("distance"), sec.get("distance", required=True),
                                   "length"),
        "focal_length": parse_quantity(sec.key("focal_length"),
                                       sec.get("focal_length", required=True), "length"),
        "pixel_pitch": parse_quantity(sec.key("pixel_pitch"),
                                      sec.get("pixel_pitch", required=True), "length"),
        "image_size": (w, h),
    }
    if arrangement in ("cross", "circular"):
        kw["tilt"] = parse_quantity(sec.key("tilt"), sec.get("tilt", "30 deg"), "angle")
    if arrangement == "circular":
        kw["n_cameras"] = parse_number(sec.key("n_cameras"), sec.get("n_cameras", 4),
                                       minimum=2, integer=True)
    if arrangement == "inline":
        angles = sec.get("angles", required=True)
        if not isinstance(angles, list):
            raise TomoreconError(f"{sec.key('angles')}: expected a list such as [\"-30 deg\", "
                                 f"\"30 deg\"]")
        kw["angles"] = tuple(parse_quantity(f"{sec.key('angles')}[{i}]", a, "angle")
                             for i, a in enumerate(angles))
    sec.done()
    return RigConfig(**kw)


def _volume(sec: _Section, base: Path) -> VolumeConfig:
    region = sec.get("region", "box")
    if not isinstance(region, str):
        raise TomoreconError(f"{sec.key('region')}: expected box, cylinder or a mesh file name")
    if region not in ("box", "cylinder"):
        path = (base / region).resolve()
        if not path.is_file():
            raise TomoreconError(f"{sec.key('region')}: no such mesh file {str(path)!r}")
        region = str(path)
    kw = {
        "center": parse_vector(sec.key("center"), sec.get("center", "0 0 0 mm"), "length"),
        "size": parse_vector(sec.key("size"), sec.get("size", required=True), "length"),
        "voxel_size": parse_quantity(sec.key("voxel_size"), sec.get("voxel_size", required=True),
                                     "length"),
        "region": region,
    }
    for name in ("radius", "height"):
        if sec.has(name):
            kw[name] = parse_quantity(sec.key(name), sec.get(name), "length")
    if any(s <= 0 for s in kw["size"]) or kw["voxel_size"] <= 0:
        raise TomoreconError(f"{sec.key('size')}: size and voxel_size must be positive")
    sec.done({"radius", "height"})
    return VolumeConfig(**kw)


def _seeding(sec: _Section) -> SeedingConfig:
    has_ppp, has_count = sec.has("ppp"), sec.has("count")
    if has_ppp == has_count:
        raise TomoreconError(f"{sec.path}: give exactly one of ppp and count")
    kw = {}
    if has_ppp:
        kw["ppp"] = parse_number(sec.key("ppp"), sec.get("ppp"), minimum=0.0, strict=True)
    else:
        kw["ppp"] = None
        kw["count"] = parse_number(sec.key("count"), sec.get("count"), minimum=0, strict=True,
                                   integer=True)
    intensity = sec.get("intensity", "constant")
    if intensity not in ("constant", "uniform", "normal", "lognormal"):
        raise TomoreconError(f"{sec.key('intensity')}: must be constant, uniform, normal or "
                             f"lognormal, got {intensity!r}")
    kw["intensity"] = intensity
    kw["intensity_mean"] = parse_number(sec.key("intensity_mean"),
                                        sec.get("intensity_mean", 1000), minimum=0, strict=True)
    kw["intensity_spread"] = parse_number(sec.key("intensity_spread"),
                                          sec.get("intensity_spread", 0), minimum=0)
    sec.done()
    return SeedingConfig(**kw)


def _imaging(sec: _Section) -> ImagingConfig:
    shot = sec.get("shot_noise", False)
    if not isinstance(shot, bool):
        raise TomoreconError(f"{sec.key('shot_noise')}: expected true or false")
    bits = parse_number(sec.key("bit_depth"), sec.get("bit_depth", 16), integer=True)
    if bits not in (8, 12, 16):
        raise TomoreconError(f"{sec.key('bit_depth')}: must be 8, 12 or 16, got {bits}")
    cfg = ImagingConfig(
        diameter_px=parse_quantity(sec.key("particle_diameter"),
                                   sec.get("particle_diameter", "3 px"), "pixels"),
        background=parse_number(sec.key("background"), sec.get("background", 0), minimum=0),
        read_noise=parse_number(sec.key("read_noise"), sec.get("read_noise", 0), minimum=0),
        shot_noise=shot,
        gain=parse_number(sec.key("gain"), sec.get("gain", 1.0), minimum=0, strict=True),
        bit_depth=bits,
    )
    if cfg.diameter_px <= 0:
        raise TomoreconError(f"{sec.key('particle_diameter')}: must be positive")
    sec.done()
    return cfg


def _flow(sec: _Section) -> FlowConfig:
    kind = sec.get("kind", "uniform")
    if kind not in FLOW_PARAMS:
        raise TomoreconError(f"{sec.key('kind')}: must be one of {', '.join(FLOW_PARAMS)}, got "
                             f"{kind!r}")
    dt = parse_quantity(sec.key("dt"), sec.get("dt", "1 ms"), "time")
    if dt <= 0:
        raise TomoreconError(f"{sec.key('dt')}: must be positive")
    n_steps = parse_number(sec.key("n_steps"), sec.get("n_steps", 4), minimum=1, integer=True)
    params = {}
    for name, (target, dim, n) in FLOW_PARAMS[kind].items():
        if not sec.has(name):
            continue
        value = sec.get(name)
        key = sec.key(name)
        if dim == "axis":
            if value not in ("x", "y", "z", 0, 1, 2):
                raise TomoreconError(f"{key}: must be x, y or z")
            params[target] = {"x": 0, "y": 1, "z": 2}.get(value, value)
        elif dim is None:  # a direction: plain numbers
            if not (isinstance(value, list) and len(value) == n):
                raise TomoreconError(f"{key}: expected {n} numbers")
            params[target] = tuple(parse_number(f"{key}[{i}]", v) for i, v in enumerate(value))
        elif n == 1:
            params[target] = parse_quantity(key, value, dim)
        else:
            params[target] = parse_vector(key, value, dim, n)
    sec.done()
    return FlowConfig(kind=FLOW_KIND_NAMES[kind], dt=dt, params=params, n_steps=n_steps)


def _reconstruction(sec: _Section) -> ReconstructionConfig:
    method = sec.get("method", "smart")
    if method not in ("lp", "l1", "mart", "smart"):
        raise TomoreconError(f"{sec.key('method')}: must be lp, l1, mart or smart, got {method!r}")
    footprint = sec.get("footprint", "box")
    if footprint not in ("box", "gaussian"):
        raise TomoreconError(f"{sec.key('footprint')}: must be box or gaussian")
    zt = sec.get("zero_threshold", None)
    cfg = ReconstructionConfig(
        method=method,
        n_sweeps=parse_number(sec.key("n_sweeps"), sec.get("n_sweeps", 50), minimum=1,
                              integer=True),
        relaxation=parse_number(sec.key("relaxation"), sec.get("relaxation", 1.0), minimum=0,
                                strict=True),
        zero_threshold=None if zt is None else parse_number(sec.key("zero_threshold"), zt,
                                                            minimum=0),
        footprint=footprint,
    )
    sec.done()
    return cfg


def _illumination(sec: _Section) -> IlluminationConfig:
    """``[illumination]``: the light sheet's profile, thickness and centre."""
    profile = sec.get("profile", "tophat")
    if profile not in IlluminationConfig.PROFILES:
        raise TomoreconError(f"{sec.key('profile')}: must be tophat or gaussian, got "
                             f"{profile!r}")
    thickness = parse_quantity(sec.key("thickness"), sec.get("thickness", required=True),
                               "length")
    if not thickness > 0:
        raise TomoreconError(f"{sec.key('thickness')}: must be positive, got {thickness:g} mm")
    center = (parse_quantity(sec.key("center_z"), sec.get("center_z"), "length")
              if sec.has("center_z") else None)
    sec.done({"center_z"})
    return IlluminationConfig(profile=profile, thickness=thickness, center_z=center)


_CALIBRATION_ERROR_KEYS = {"rotation_deg": 3, "translation_mm": 3, "focal_pct": 1,
                           "principal_point_px": 2}


def _calibration_error(sec: _Section, n_cameras: int) -> CalibrationErrorConfig:
    """``[calibration_error]``: per-camera lists of plain numbers, or ``random``."""
    kw: dict = {}
    for key, width in _CALIBRATION_ERROR_KEYS.items():
        if not sec.has(key):
            continue
        rows = sec.get(key)
        name = sec.key(key)
        if not isinstance(rows, list):
            raise TomoreconError(f"{name}: expected a list with one entry per camera")
        if len(rows) != n_cameras:
            raise TomoreconError(f"{name}: expected {n_cameras} entries (one per camera), got "
                                 f"{len(rows)}")
        out = []
        for c, row in enumerate(rows):
            if width == 1:
                out.append(parse_number(f"{name}[{c}]", row))
                continue
            if not (isinstance(row, list) and len(row) == width):
                raise TomoreconError(f"{name}[{c}]: expected {width} numbers")
            out.append(tuple(parse_number(f"{name}[{c}][{i}]", v) for i, v in enumerate(row)))
        kw[key] = tuple(out)
    if sec.has("random"):
        if kw:
            raise TomoreconError(f"{sec.key('random')}: give either random or the per-camera "
                                 f"lists ({', '.join(kw)}), not both")
        rnd = _Section(sec.get("random"), sec.key("random"))
        table = {}
        for key in _CALIBRATION_ERROR_KEYS:
            if rnd.has(key):
                table[key] = parse_number(rnd.key(key), rnd.get(key), minimum=0)
        table["seed"] = parse_number(rnd.key("seed"), rnd.get("seed", 0), minimum=0,
                                     integer=True)
        rnd.done()
        kw["random"] = table
    sec.done()
    return CalibrationErrorConfig(**kw)


def parse_case(data: dict, base: str | Path = ".") -> CaseConfig:
    """A :class:`CaseConfig` from the parsed TOML table; ``base`` resolves mesh files."""
    top = _Section(data, "")
    name = top.get("name", "case")
    if not isinstance(name, str) or not name:
        raise TomoreconError("name: expected a non-empty string")
    seed = parse_number("seed", top.get("seed", 0), minimum=0, integer=True)
    description = top.get("description", "")
    sections = {}
    for sec_name in ("rig", "volume", "seeding", "imaging", "flow", "reconstruction"):
        sections[sec_name] = _Section(top.get(sec_name, {}, required=sec_name in
                                              ("rig", "volume")), sec_name)
    error_sec = (_Section(top.get("calibration_error"), "calibration_error")
                 if top.has("calibration_error") else None)
    light_sec = (_Section(top.get("illumination"), "illumination")
                 if top.has("illumination") else None)
    top.done({"calibration_error", "illumination"})
    rig = _rig(sections["rig"])
    return CaseConfig(
        name=name, seed=seed, description=str(description),
        illumination=None if light_sec is None else _illumination(light_sec),
        calibration_error=(None if error_sec is None
                           else _calibration_error(error_sec, rig.camera_count)),
        rig=rig, volume=_volume(sections["volume"], Path(base)),
        seeding=_seeding(sections["seeding"]) if sections["seeding"].data else SeedingConfig(),
        imaging=_imaging(sections["imaging"]),
        flow=_flow(sections["flow"]),
        reconstruction=_reconstruction(sections["reconstruction"]),
    )


def load_case(path: str | Path) -> CaseConfig:
    """Read and validate a TOML case file.

    Raises
    ------
    TomoreconError
        Naming the key for an unknown key, a missing one, a wrong unit or a bad value.
    """
    path = Path(path)
    return parse_case(read_toml_file(path, "case"), path.parent)


def read_toml_file(path: str | Path, what: str) -> dict:
    """The table of a TOML file, with errors that start with ``what`` (``case``, ``target``).

    Raises
    ------
    TomoreconError
        A directory, a missing file, a file that is not text, or not TOML.
    """
    path = Path(path)
    if path.is_dir():
        raise TomoreconError(f"{what}: {str(path)!r} is a directory, not a {what} file")
    if not path.is_file():
        raise TomoreconError(f"{what}: no such file {str(path)!r}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise TomoreconError(f"{what}: {str(path)!r} is not a text (TOML) file") from None
    except tomllib.TOMLDecodeError as exc:
        raise TomoreconError(f"{what}: {path.name} is not valid TOML ({exc})") from None
