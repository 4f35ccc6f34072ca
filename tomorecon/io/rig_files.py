"""Saving and loading camera rigs as TOML or JSON.

File format
-----------
The file holds :meth:`CameraRig.to_dict <tomorecon.camera.CameraRig.to_dict>`:
a ``units`` table (``length = "mm"``, ``angle = "rad"``, ``image = "px"``),
one ``cameras`` entry per camera, and an optional ``provenance`` table (how
the rig was calibrated). A camera's ``model`` key names its model (default
``"pinhole"``):

* ``model = "pinhole"``: the keys of :meth:`PinholeCamera.to_dict
  <tomorecon.camera.PinholeCamera.to_dict>` (``name``, ``image_size_px``,
  ``focal_length_px``, ``principal_point_px``, ``pixel_pitch_mm``,
  ``rvec_rad``, ``tvec_mm``, ``distortion`` = ``k1, k2, p1, p2, k3``, and
  ``tilt_rad`` = ``tau_x, tau_y`` for a Scheimpflug lens);
* ``model = "polynomial"``: the keys of :meth:`PolynomialCamera.to_dict
  <tomorecon.camera.PolynomialCamera.to_dict>` (``name``, ``image_size_px``,
  ``pixel_pitch_mm``, ``origin_mm`` and ``scale_mm``, the normalisation
  ``(X - origin) / scale``, ``terms``, the 19 monomials' names, and ``u_px``,
  ``v_px``, their coefficients).

A camera may carry its particle image model, the Gaussian PSF of
:class:`~tomorecon.camera.psf.GaussianPSF` (:attr:`CameraRig.psfs
<tomorecon.camera.CameraRig.psfs>`), as an optional ``psf`` table (the keys of
:meth:`GaussianPSF.to_dict <tomorecon.camera.psf.GaussianPSF.to_dict>`):
``model = "gaussian"``, ``sigma_px``, the standard deviation of the particle
images in pixels (``d_tau = 4 sigma``), one number or rows of numbers, one
per region, ``regions = [ny, nx]``, and, when set, ``image_size_px = [width,
height]``, ``n_particles`` (particle images measured per region) and
``notes``. A rig without PSFs writes no ``psf`` table, so older files load
unchanged.

In TOML::

    # tomorecon camera rig. Units: lengths in mm, angles in rad, image sizes and ...
    [units]
    length = "mm"
    ...

    [[cameras]]
    name = "cam1"
    image_size_px = [640, 480]
    ...

    [cameras.psf]           # optional
    model = "gaussian"
    sigma_px = [[0.71, 0.74], [0.78, 0.83]]
    regions = [2, 2]
    image_size_px = [640, 480]

The format follows the suffix: ``.toml`` or ``.json``. Floats are written in
their shortest round-trip form, so a saved rig loads back bit for bit, and the output is
deterministic: saving the same rig twice gives identical bytes. TOML is read
with the standard library's :mod:`tomllib` and written by tomli-w.
"""

from __future__ import annotations

import json
import math
import numbers
import tomllib
from pathlib import Path

from tomorecon.camera.rig import CameraRig
from tomorecon.core.errors import TomoreconError

SUFFIXES = (".toml", ".json")
UNITS_COMMENT = ("# tomorecon camera rig. Units: lengths in mm, angles in rad, "
                 "image sizes and focal lengths in pixels.")



def _suffix(path: Path) -> str:
    if path.suffix not in SUFFIXES:
        raise TomoreconError(f"path: {str(path)!r} must end in one of {', '.join(SUFFIXES)} "
                             f"(the file format follows the suffix)")
    return path.suffix


# --- TOML --------------------------------------------------------------------------------


def _check_toml_value(value: object, key: str, depth: int) -> None:
    """Refuse what the rig schema does not hold or TOML cannot hold exactly."""
    if isinstance(value, dict):
        if depth >= 1:
            raise TomoreconError(f"{key}: nested tables are not part of the rig schema")
        for k, v in value.items():
            _check_toml_value(v, f"{key}.{k}", depth + 1)
    elif isinstance(value, list | tuple):
        for n, v in enumerate(value):
            if isinstance(v, dict):
                if depth >= 1:
                    raise TomoreconError(f"{key}: nested tables are not part of the rig schema")
                for k, w in v.items():
                    if key == "cameras" and k == "psf" and isinstance(w, dict):
                        # the one sub-table of the schema: a camera's particle image model
                        for kk, ww in w.items():
                            _check_toml_value(ww, f"{key}[{n}].{k}.{kk}", depth + 2)
                    else:
                        _check_toml_value(w, f"{key}[{n}].{k}", depth + 1)
            else:
                _check_toml_value(v, key, depth + 1)
    elif isinstance(value, str):
        if any(0xD800 <= ord(ch) <= 0xDFFF for ch in value):
            raise TomoreconError(f"{key}: strings must not contain surrogate code points, "
                                 f"got {value!r}")
    elif isinstance(value, numbers.Real) and not isinstance(value, bool | numbers.Integral):
        if not math.isfinite(float(value)):
            raise TomoreconError(f"{key}: values must be finite, got {float(value)}")
    elif not isinstance(value, bool | numbers.Integral):
        raise TomoreconError(f"{key}: cannot write a value of type {type(value).__name__} "
                             f"to TOML")


def _plain(value: object) -> object:
    """numpy scalars and tuples as the Python types tomli-w writes."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, bool):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    return value


def to_toml(data: dict, header: str = UNITS_COMMENT) -> str:
    """Serialise a rig dictionary as TOML (through tomli-w), deterministically.

    Parameters
    ----------
    data : dict
        Top-level scalars and lists of numbers or strings, tables (dicts of
        such values) and arrays of tables (lists of such dicts), as produced by
        :meth:`CameraRig.to_dict`. Order follows the dictionaries' order.
    header : str
        Comment written as the first line(s); every line must start with ``#``.

    Returns
    -------
    str
        TOML text ending in a newline. Floats are written as their shortest
        round-trip form, so :mod:`tomllib` reads back exactly the same values.

    Raises
    ------
    TomoreconError
        For non-finite numbers, nested tables, surrogate code points, values of
        other types, or a header line that is not a comment.
    """
    import tomli_w

    if any(not line.startswith("#") for line in header.splitlines()):
        raise TomoreconError("header: every line must be a TOML comment starting with '#'")
    for key, value in data.items():
        if not isinstance(key, str):
            raise TomoreconError(f"TOML keys must be strings, got {key!r}")
        _check_toml_value(value, key, 0)
    body = tomli_w.dumps(_plain(data))
    return (header + "\n" if header else "") + body


# --- public API --------------------------------------------------------------------------


def save_rig(rig: CameraRig, path: str | Path) -> Path:
    """Write a camera rig to ``path``, as TOML or JSON according to its suffix.

    Parameters
    ----------
    rig : CameraRig
    path : str or Path
        Target file, ending in ``.toml`` or ``.json``. A TOML file begins with a
        comment stating the units (lengths in mm, angles in rad, image sizes and
        focal lengths in pixels); a JSON file carries them in its ``units`` object.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    TomoreconError
        If the suffix is neither ``.toml`` nor ``.json``.
    """
    path = Path(path)
    suffix = _suffix(path)
    if not isinstance(rig, CameraRig):
        raise TomoreconError(f"rig must be a CameraRig, got {type(rig).__name__}")
    data = rig.to_dict()
    if suffix == ".toml":
        text = to_toml(data)
    else:
        text = json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    path.write_text(text, encoding="utf-8", newline="\n")
    return path


def load_rig(path: str | Path) -> CameraRig:
    """Read a camera rig written by :func:`save_rig` (or by hand in the same schema).

    Parameters
    ----------
    path : str or Path
        A ``.toml`` or ``.json`` file.

    Returns
    -------
    CameraRig
        Validated by :meth:`CameraRig.from_dict`.

    Raises
    ------
    TomoreconError
        For a wrong suffix, a missing or unparsable file, and for contents that
        do not fit the schema: unknown or missing keys and units other than
        mm / rad / px are reported by name.
    """
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise TomoreconError(f"path: no such rig file {str(path)!r}")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text) if suffix == ".toml" else json.loads(text)
    except ValueError as exc:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise TomoreconError(f"{path}: not valid {suffix[1:].upper()}: {exc}") from exc
    if not isinstance(data, dict):
        raise TomoreconError(f"{path}: the top level must be a table/object with keys "
                             f"units and cameras")
    if "units" in data and not isinstance(data["units"], dict):
        raise TomoreconError(f"{path}: units must be a table, got {data['units']!r}")
    cameras = data.get("cameras", [])
    if not isinstance(cameras, list) or not all(isinstance(c, dict) for c in cameras):
        raise TomoreconError(f"{path}: cameras must be an array of tables, one per camera")
    try:
        return CameraRig.from_dict(data)
    except ValueError as exc:
        raise TomoreconError(f"{path}: {exc}") from exc
