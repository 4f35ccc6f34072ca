"""Analytic velocity fields and RK4 particle advection.

Every flow is a frozen dataclass with ``velocity(points, t=0.0)``, which maps
world points (N, 3) in mm to velocities (N, 3) in mm/s, and ``to_dict()``,
whose output rebuilds the flow with ``make_flow(**flow.to_dict())``. The flows
here are steady (they ignore ``t``), but :func:`advect` passes the time on, so
unsteady fields with the same interface work too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tomorecon.camera.model import check_points
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError

Vector = tuple[float, float, float]


@runtime_checkable
class Flow(Protocol):
    """What :func:`advect` needs: a velocity field in mm/s."""

    def velocity(self, points: object, t: float = 0.0) -> np.ndarray: ...


def _vector(name: str, value: object, *, nonzero: bool = False) -> Vector:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise TomoreconError(f"{name} must be 3 finite numbers, got {value!r}")
    if nonzero and not np.any(arr):
        raise TomoreconError(f"{name} must be a nonzero vector, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _points(points: object) -> np.ndarray:
    P = np.asarray(points)
    if P.ndim != 2:  # a flow takes (N, 3) only, not one point as 3 numbers
        raise TomoreconError(f"points must have shape (N, 3) (world coordinates in mm), "
                             f"got {P.shape}")
    return check_points(P)


def _time(t: object) -> float:
    return check_float("t", t)


def _axis_index(name: str, value: object) -> int:
    if isinstance(value, str) and value.lower() in ("x", "y", "z"):
        return "xyz".index(value.lower())
    if isinstance(value, str):
        raise TomoreconError(f"{name} must be 0, 1, 2 or 'x', 'y', 'z', got {value!r}")
    return check_int(name, value, minimum=0, maximum=2)


@dataclass(frozen=True, repr=False)
class UniformFlow(CompactRepr):
    """Uniform translation ``u(x) = velocity``.

    Parameters
    ----------
    velocity : 3 floats, mm/s
    """

    # stored as ``velocity_`` because ``velocity`` is the method; the constructor
    # and to_dict() use the name ``velocity``
    velocity_: Vector

    def __init__(self, velocity: Sequence[float]) -> None:
        object.__setattr__(self, "velocity_", _vector("velocity", velocity))

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("velocity", short_value(self.velocity_))]

    def velocity(self, points: object, t: float = 0.0) -> np.ndarray:
        """Velocity at ``points`` (N, 3) mm, time ``t`` s; returns (N, 3) mm/s."""
        P, _ = _points(points), _time(t)
        return np.broadcast_to(np.asarray(self.velocity_), P.shape).copy()

    def to_dict(self) -> dict:
        return {"kind": "uniform", "velocity": list(self.velocity_)}


@dataclass(frozen=True, repr=False)
class SolidBodyRotation(CompactRepr):
    """Rigid rotation ``u(x) = omega x (x - center)``.

    Parameters
    ----------
    omega : 3 floats, rad/s
        Angular velocity vector (right-hand rule).
    center : 3 floats, mm
        A point on the rotation axis.
    """

    omega: Vector
    center: Vector = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "omega", _vector("omega", self.omega))
        object.__setattr__(self, "center", _vector("center", self.center))

    def velocity(self, points: object, t: float = 0.0) -> np.ndarray:
        """Velocity at ``points`` (N, 3) mm, time ``t`` s; returns (N, 3) mm/s."""
        P, _ = _points(points), _time(t)
        return np.cross(np.asarray(self.omega), P - np.asarray(self.center))

    def to_dict(self) -> dict:
        return {"kind": "rotation", "omega": list(self.omega), "center": list(self.center)}


@dataclass(frozen=True, repr=False)
class LambOseen(CompactRepr):
    """Lamb-Oseen vortex: a line vortex with a Gaussian core.

    Parameters
    ----------
    circulation : float, mm^2/s
        ``Gamma``; positive turns counter-clockwise about ``axis``.
    core_radius : float, mm
        ``r_c > 0``.
    center : 3 floats, mm
        A point on the vortex axis.
    axis : 3 floats
        Direction of the vortex axis (normalised on construction).

    Notes
    -----
    Azimuthal velocity at distance ``r`` from the axis:
    ``u_theta = Gamma / (2 pi r) (1 - exp(-r^2 / r_c^2))``, no radial or axial
    component. Far from the core (``r >> r_c``) this is the potential vortex
    ``Gamma / (2 pi r)``; near the axis it is a solid-body rotation with
    ``omega = Gamma / (2 pi r_c^2)``, and it is 0 on the axis.
    """

    circulation: float
    core_radius: float
    center: Vector = (0.0, 0.0, 0.0)
    axis: Vector = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "circulation", check_float("circulation", self.circulation))
        object.__setattr__(self, "core_radius",
                           check_float("core_radius", self.core_radius, minimum=0.0, strict=True))
        object.__setattr__(self, "center", _vector("center", self.center))
        a = np.asarray(_vector("axis", self.axis, nonzero=True))
        a = a / np.linalg.norm(a)
        object.__setattr__(self, "axis", (float(a[0]), float(a[1]), float(a[2])))

    def angular_velocity(self, radius: object) -> np.ndarray:
        """``u_theta / r`` at distances ``radius`` (mm) from the axis, rad/s.

        Finite at ``r = 0``, where it equals ``Gamma / (2 pi r_c^2)``.
        """
        r = np.asarray(radius, dtype=np.float64)
        q = (r / self.core_radius) ** 2
        # (1 - exp(-q)) / q without cancellation, and its limit 1 at q = 0
        small = q < 1e-8
        g = np.where(small, 1.0 - 0.5 * q, -np.expm1(-q) / np.where(small, 1.0, q))
        return self.circulation / (2.0 * math.pi * self.core_radius**2) * g

    def velocity(self, points: object, t: float = 0.0) -> np.ndarray:
        """Velocity at ``points`` (N, 3) mm, time ``t`` s; returns (N, 3) mm/s."""
        P, _ = _points(points), _time(t)
        a = np.asarray(self.axis)
        d = P - np.asarray(self.center)
        radial = d - np.outer(d @ a, a)
        r = np.linalg.norm(radial, axis=1)
        return self.angular_velocity(r)[:, None] * np.cross(a, radial)

    def to_dict(self) -> dict:
        return {"kind": "lamb_oseen", "circulation": self.circulation,
                "core_radius": self.core_radius, "center": list(self.center),
                "axis": list(self.axis)}


@dataclass(frozen=True, repr=False)
class TaylorGreen(CompactRepr):
    """Three-dimensional Taylor-Green cells (the initial field of the TG vortex).

    Parameters
    ----------
    amplitude : float, mm/s
        ``U``.
    wavelength : float, mm
        ``lambda > 0``, the period of the field along every axis; ``k = 2 pi / lambda``.

    Notes
    -----
    ``u = U sin(kx) cos(ky) cos(kz)``, ``v = -U cos(kx) sin(ky) cos(kz)``,
    ``w = 0``; divergence-free. The field is held steady (no decay).
    """

    amplitude: float
    wavelength: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", check_float("amplitude", self.amplitude))
        object.__setattr__(self, "wavelength",
                           check_float("wavelength", self.wavelength, minimum=0.0, strict=True))

    def velocity(self, points: object, t: float = 0.0) -> np.ndarray:
        """Velocity at ``points`` (N, 3) mm, time ``t`` s; returns (N, 3) mm/s."""
        P, _ = _points(points), _time(t)
        kx, ky, kz = (2.0 * math.pi / self.wavelength * P).T
        cz = np.cos(kz)
        out = np.zeros_like(P)
        out[:, 0] = self.amplitude * np.sin(kx) * np.cos(ky) * cz
        out[:, 1] = -self.amplitude * np.cos(kx) * np.sin(ky) * cz
        return out

    def to_dict(self) -> dict:
        return {"kind": "taylor_green", "amplitude": self.amplitude,
                "wavelength": self.wavelength}


@dataclass(frozen=True, repr=False)
class Shear(CompactRepr):
    """Simple shear: ``u_flow = rate * x_gradient``, the other components 0.

    Parameters
    ----------
    rate : float, 1/s
        Shear rate.
    flow_axis : {0, 1, 2, "x", "y", "z"}
        Velocity component that is nonzero (stored as 0, 1 or 2).
    gradient_axis : {0, 1, 2, "x", "y", "z"}
        Coordinate it grows along; differs from ``flow_axis``. The velocity is
        0 on the plane ``x_gradient = 0``.
    """

    rate: float
    flow_axis: int = 0
    gradient_axis: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", check_float("rate", self.rate))
        fa = _axis_index("flow_axis", self.flow_axis)
        ga = _axis_index("gradient_axis", self.gradient_axis)
        if fa == ga:
            raise TomoreconError(f"gradient_axis must differ from flow_axis, both are {fa}")
        object.__setattr__(self, "flow_axis", fa)
        object.__setattr__(self, "gradient_axis", ga)

    def velocity(self, points: object, t: float = 0.0) -> np.ndarray:
        """Velocity at ``points`` (N, 3) mm, time ``t`` s; returns (N, 3) mm/s."""
        P, _ = _points(points), _time(t)
        out = np.zeros_like(P)
        out[:, self.flow_axis] = self.rate * P[:, self.gradient_axis]
        return out

    def to_dict(self) -> dict:
        return {"kind": "shear", "rate": self.rate, "flow_axis": self.flow_axis,
                "gradient_axis": self.gradient_axis}


FLOW_KINDS: dict[str, type] = {
    "uniform": UniformFlow,
    "rotation": SolidBodyRotation,
    "lamb_oseen": LambOseen,
    "taylor_green": TaylorGreen,
    "shear": Shear,
}

_PARAMS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # kind: (required, optional)
    "uniform": (("velocity",), ()),
    "rotation": (("omega",), ("center",)),
    "lamb_oseen": (("circulation", "core_radius"), ("center", "axis")),
    "taylor_green": (("amplitude", "wavelength"), ()),
    "shear": (("rate",), ("flow_axis", "gradient_axis")),
}


def make_flow(kind: str, **params: object) -> Flow:
    """Build a flow by name, for case files and the CLI.

    Parameters
    ----------
    kind : {"uniform", "rotation", "lamb_oseen", "taylor_green", "shear"}
        :class:`UniformFlow`, :class:`SolidBodyRotation`, :class:`LambOseen`,
        :class:`TaylorGreen` or :class:`Shear`.
    **params
        The constructor parameters of that flow (units as documented there).

    Returns
    -------
    Flow
        ``make_flow(**flow.to_dict())`` rebuilds ``flow``.

    Raises
    ------
    TomoreconError
        For an unknown kind, an unknown or missing parameter (naming it and
        listing the allowed ones), or an invalid value.
    """
    if kind not in FLOW_KINDS:
        raise TomoreconError(f"kind must be one of {', '.join(FLOW_KINDS)}, got {kind!r}")
    required, optional = _PARAMS[kind]
    allowed = required + optional
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise TomoreconError(f"flow {kind!r}: unknown parameter(s) {', '.join(unknown)}; "
                             f"allowed: {', '.join(allowed)}")
    missing = [p for p in required if p not in params]
    if missing:
        raise TomoreconError(f"flow {kind!r}: missing parameter(s) {', '.join(missing)}; "
                             f"required: {', '.join(required)}")
    return FLOW_KINDS[kind](**params)


def advect(points: object, flow: Flow, dt: float, n_steps: int = 4, *,
           t0: float = 0.0) -> np.ndarray:
    """Move points along a flow with the classic fourth-order Runge-Kutta scheme.

    Parameters
    ----------
    points : array_like, shape (N, 3), mm
        Start positions at time ``t0``; not modified.
    flow : Flow
        Anything with ``velocity(points (N, 3), t) -> (N, 3)`` in mm/s.
    dt : float, s
        Time to advance (negative integrates backwards).
    n_steps : int, default 4
        RK4 substeps of ``h = dt / n_steps`` each, >= 1.
    t0 : float, s
        Start time, passed to ``flow.velocity``.

    Returns
    -------
    ndarray, shape (N, 3), mm
        Positions at ``t0 + dt``.

    Notes
    -----
    Per substep ``k1 = u(x, t)``, ``k2 = u(x + h k1 / 2, t + h / 2)``,
    ``k3 = u(x + h k2 / 2, t + h / 2)``, ``k4 = u(x + h k3, t + h)``,
    ``x <- x + h (k1 + 2 k2 + 2 k3 + k4) / 6``. The global error falls like
    ``h^4``; a uniform flow is moved exactly, and for a linear flow ``u = A x``
    one substep multiplies by ``1 + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24``.
    """
    x = _points(points).copy()
    if not callable(getattr(flow, "velocity", None)):
        raise TomoreconError(f"flow must have a velocity(points, t) method, got {flow!r}")
    dt = check_float("dt", dt)
    n_steps = check_int("n_steps", n_steps, minimum=1)
    t = check_float("t0", t0)
    h = dt / n_steps

    def u(p: np.ndarray, time: float) -> np.ndarray:
        v = np.asarray(flow.velocity(p, time), dtype=np.float64)
        if v.shape != p.shape:
            raise TomoreconError(f"flow.velocity must return shape {p.shape}, got {v.shape}")
        return v

    for i in range(n_steps):
        ti = t + i * h
        k1 = u(x, ti)
        k2 = u(x + 0.5 * h * k1, ti + 0.5 * h)
        k3 = u(x + 0.5 * h * k2, ti + 0.5 * h)
        k4 = u(x + h * k3, ti + h)
        x += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
