"""Fields derived from a PIV velocity field: velocity gradient, vorticity, Q-criterion, divergence.

Everything here works on a velocity field sampled on a regular grid, as
:func:`~tomorecon.piv.piv3d` returns it on its window centres (after
:meth:`~tomorecon.piv.PIVField.to_world`, reshaped to ``(nx, ny, nz, 3)``):
``velocity[i, j, k]`` is the velocity at ``origin + (i, j, k) * spacing`` and
component ``c`` is along array axis ``c`` (x, y, z).

Units follow the inputs: with the velocity in mm/s and the spacing in mm, the
gradient, the vorticity and the divergence are in 1/s and Q in 1/s^2.

Missing vectors are NaN (a NaN in any component makes the whole vector
missing). A derivative is NaN exactly where its difference stencil touches a
missing vector, and at the missing vector itself; the rest of the field is
untouched, so a few holes do not spread through the volume.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tomorecon.core.checks import as_real_array
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError

__all__ = [
    "DerivedFields",
    "derived_fields",
    "divergence",
    "q_criterion",
    "velocity_gradient",
    "vorticity",
]


def _check_spacing(spacing: object) -> tuple[float, float, float]:
    """``spacing`` as three positive finite floats (one number is used for every axis)."""
    if isinstance(spacing, numbers.Real) and not isinstance(spacing, bool):
        values = np.full(3, float(spacing))
    else:
        try:
            values = as_real_array("spacing", spacing)
        except TypeError:
            raise TomoreconError(f"spacing must be a positive number or 3 of them (mm), "
                                 f"got {spacing!r}") from None
    if values.shape != (3,) or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise TomoreconError(f"spacing must be a positive number or 3 of them (mm), "
                             f"got {spacing!r}")
    return float(values[0]), float(values[1]), float(values[2])


def _check_velocity(velocity: object) -> np.ndarray:
    """``velocity`` as a float64 (nx, ny, nz, 3) copy; any non-finite vector becomes all NaN."""
    vel = np.array(as_real_array("velocity", velocity), dtype=np.float64)  # a private copy
    if vel.ndim != 4 or vel.shape[-1] != 3 or 0 in vel.shape:
        raise TomoreconError(f"velocity must have shape (nx, ny, nz, 3) with every n >= 1, "
                             f"got {vel.shape}")
    if np.any(np.isinf(vel)):
        raise TomoreconError("velocity must be finite or NaN (NaN marks a missing vector), "
                             "found inf")
    vel[np.isnan(vel).any(axis=-1)] = np.nan
    return vel


def _check_grad(grad: object) -> np.ndarray:
    g = as_real_array("grad", grad)
    if g.ndim < 2 or g.shape[-2:] != (3, 3):
        raise TomoreconError(f"grad must have shape (..., 3, 3) (d u_i / d x_j), got {g.shape}")
    return g


def velocity_gradient(velocity: np.ndarray, spacing: float | Sequence[float]) -> np.ndarray:
    """The velocity gradient tensor on a regular grid, by second-order finite differences.

    Parameters
    ----------
    velocity : array_like, shape (nx, ny, nz, 3)
        Velocity at the grid points, any length per time unit (for example
        mm/s); component ``c`` along array axis ``c``. NaN marks a missing
        vector (NaN in any component); inf is refused.
    spacing : float or sequence of 3 floats
        Grid step along each axis, mm (one number for a cubic grid), > 0.

    Returns
    -------
    ndarray, shape (nx, ny, nz, 3, 3)
        ``grad[..., i, j] = d u_i / d x_j``, in velocity units per mm (1/s for
        mm/s).

    Raises
    ------
    TomoreconError
        If ``velocity`` is not (nx, ny, nz, 3) or holds inf, or ``spacing`` is
        not one or three positive finite numbers.
    TypeError
        If ``velocity`` is not an array of real numbers.

    Notes
    -----
    Along an axis of ``n >= 3`` points: central differences
    ``(u[i+1] - u[i-1]) / (2 h)`` inside and the second-order one-sided
    ``(-3 u[0] + 4 u[1] - u[2]) / (2 h)`` (and its mirror) at the two ends
    (``numpy.gradient`` with ``edge_order=2``), so the truncation error is
    O(h^2) everywhere and a linear field is differentiated exactly. An axis of
    2 points gets the one first-order difference; an axis of 1 point (a single
    plane of vectors) has no derivative along it, which is returned as 0.

    A derivative is NaN where its stencil holds a missing vector: the
    neighbours at ``i +- 1`` along that axis (``i +- 2`` too next to an edge,
    whose one-sided stencil is three points wide) and the missing point itself.
    """
    vel = _check_velocity(velocity)
    h = _check_spacing(spacing)
    grad = np.zeros((*vel.shape[:3], 3, 3))
    for axis in range(3):
        n = vel.shape[axis]
        if n == 1:
            continue  # one plane: nothing varies along this axis that we could measure
        grad[..., axis] = np.gradient(vel, h[axis], axis=axis, edge_order=2 if n >= 3 else 1)
    # np.gradient's central difference skips the point itself: a missing vector gets none
    grad[np.isnan(vel).any(axis=-1)] = np.nan
    return grad


def vorticity(grad: np.ndarray) -> np.ndarray:
    """The vorticity (curl of the velocity) from the velocity gradient.

    Parameters
    ----------
    grad : array_like, shape (..., 3, 3)
        ``grad[..., i, j] = d u_i / d x_j``, as :func:`velocity_gradient` returns it.

    Returns
    -------
    ndarray, shape (..., 3)
        ``omega = (dw/dy - dv/dz, du/dz - dw/dx, dv/dx - du/dy)`` with
        ``(u, v, w)`` the velocity components along (x, y, z); 1/s for a
        gradient in 1/s. A solid-body rotation at angular velocity ``Omega``
        has ``omega = 2 Omega``.
    """
    g = _check_grad(grad)
    return np.stack([g[..., 2, 1] - g[..., 1, 2],
                     g[..., 0, 2] - g[..., 2, 0],
                     g[..., 1, 0] - g[..., 0, 1]], axis=-1)


def q_criterion(grad: np.ndarray) -> np.ndarray:
    """The Q-criterion of Hunt, Wray & Moin (1988): where rotation dominates strain.

    Parameters
    ----------
    grad : array_like, shape (..., 3, 3)
        ``grad[..., i, j] = d u_i / d x_j`` (1/s).

    Returns
    -------
    ndarray, shape (...)
        ``Q = (||Omega||^2 - ||S||^2) / 2``, 1/s^2 for a gradient in 1/s.

    Notes
    -----
    With the velocity gradient split into its symmetric part, the strain rate
    ``S = (grad + grad^T) / 2``, and its antisymmetric part, the rotation rate
    ``Omega = (grad - grad^T) / 2``, and ``||.||`` the Frobenius norm,
    ``Q = (||Omega||^2 - ||S||^2) / 2``. ``Q > 0`` marks where rotation
    dominates strain: Hunt et al. define a vortex (an "eddy zone") as a region
    of positive Q, and an iso-surface of Q at a positive level outlines the
    vortex cores. ``||Omega||^2 = |omega|^2 / 2`` for the vorticity ``omega``,
    so a solid-body rotation at angular velocity ``Omega`` (no strain) has
    ``Q = Omega^2``, and a pure shear ``Q = 0``.

    References
    ----------
    J. C. R. Hunt, A. A. Wray and P. Moin, "Eddies, streams, and convergence
    zones in turbulent flows", Center for Turbulence Research, Proceedings of
    the Summer Program 1988, Report CTR-S88, pp. 193-208.
    """
    g = _check_grad(grad)
    gt = np.swapaxes(g, -1, -2)
    strain = 0.5 * (g + gt)
    rotation = 0.5 * (g - gt)
    return 0.5 * (np.sum(rotation**2, axis=(-2, -1)) - np.sum(strain**2, axis=(-2, -1)))


def divergence(grad: np.ndarray) -> np.ndarray:
    """The divergence of the velocity, the trace of its gradient: a check of measurement quality.

    Parameters
    ----------
    grad : array_like, shape (..., 3, 3)
        ``grad[..., i, j] = d u_i / d x_j`` (1/s).

    Returns
    -------
    ndarray, shape (...)
        ``du/dx + dv/dy + dw/dz``, 1/s. An incompressible flow has none, so in
        a liquid its size next to the vorticity's measures the error of the
        measured velocities (and of their differentiation).
    """
    g = _check_grad(grad)
    return np.trace(g, axis1=-2, axis2=-1)


@dataclass(frozen=True, eq=False, repr=False)
class DerivedFields(CompactRepr):
    """A velocity field with the fields derived from its gradient, on one regular grid.

    Attributes
    ----------
    velocity : ndarray, shape (nx, ny, nz, 3)
        The velocity (for example mm/s), missing vectors NaN in every component.
    vorticity : ndarray, shape (nx, ny, nz, 3)
        Curl of the velocity (1/s for mm/s and mm).
    q : ndarray, shape (nx, ny, nz)
        Q-criterion (1/s^2), see :func:`q_criterion`.
    divergence : ndarray, shape (nx, ny, nz)
        Trace of the velocity gradient (1/s).
    spacing : tuple of 3 floats
        Grid step along each axis, mm.
    """

    velocity: np.ndarray
    vorticity: np.ndarray
    q: np.ndarray
    divergence: np.ndarray
    spacing: tuple[float, float, float]

    def __post_init__(self) -> None:
        for name in ("velocity", "vorticity", "q", "divergence"):
            arr = np.array(getattr(self, name))  # a private, read-only copy
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "spacing", _check_spacing(self.spacing))

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid shape ``(nx, ny, nz)``."""
        return tuple(int(n) for n in self.q.shape)

    def _repr_items(self) -> list[tuple[str, str]]:
        q = self.q[np.isfinite(self.q)]
        div = self.divergence[np.isfinite(self.divergence)]
        return [("shape", shape_text(self.shape)), ("spacing", short_value(self.spacing)),
                ("max_q", short_value(float(q.max()) if q.size else float("nan"))),
                ("rms_divergence",
                 short_value(float(np.sqrt(np.mean(div**2))) if div.size else float("nan"))),
                ("missing", short_value(int(np.count_nonzero(np.isnan(self.q)))))]


def derived_fields(velocity: np.ndarray, spacing: float | Sequence[float]) -> DerivedFields:
    """Vorticity, Q-criterion and divergence of a velocity field on a regular grid.

    Parameters
    ----------
    velocity : array_like, shape (nx, ny, nz, 3)
        Velocity at the grid points (for example mm/s); NaN marks a missing vector.
    spacing : float or sequence of 3 floats
        Grid step along each axis, mm, > 0.

    Returns
    -------
    DerivedFields
        With the gradient of :func:`velocity_gradient`: vorticity in 1/s and Q
        in 1/s^2 for a velocity in mm/s and a spacing in mm.

    Raises
    ------
    TomoreconError
        For a bad ``velocity`` or ``spacing`` (see :func:`velocity_gradient`).
    """
    h = _check_spacing(spacing)
    vel = _check_velocity(velocity)
    grad = velocity_gradient(vel, h)
    return DerivedFields(velocity=vel, vorticity=vorticity(grad), q=q_criterion(grad),
                         divergence=divergence(grad), spacing=h)
