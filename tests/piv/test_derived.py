"""Derived PIV fields (:mod:`tomorecon.piv.derived`) against analytic flows.

Oracles: linear fields (solid-body rotation, uniform flow, shear), whose second-order
differences are exact; the Lamb-Oseen vortex, whose vorticity and Q are written out
below, with the O(h^2) truncation error checked by halving h; and a brute-force loop
of the finite-difference formulas on a small random field.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.piv import (
    DerivedFields,
    derived_fields,
    divergence,
    q_criterion,
    velocity_gradient,
    vorticity,
)
from tomorecon.synthesis.flows import LambOseen

# Linear fields are differentiated exactly; what is left is float64 rounding of
# differences of values of order |Omega| * extent, relative ~1e-15 per operation.
EXACT_RTOL = 1e-12
EXACT_ATOL = 1e-12


def grid_points(shape, spacing, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Point coordinates (nx, ny, nz, 3): ``origin + (i, j, k) * spacing``."""
    h = np.broadcast_to(np.asarray(spacing, float), (3,))
    axes = [origin[a] + h[a] * np.arange(shape[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


# --- linear flows --------------------------------------------------------------------------


def test_solid_body_rotation_gradient_vorticity_and_q_are_exact():
    omega = np.array([0.3, -0.7, 1.1])  # angular velocity, rad/s
    spacing = (0.5, 0.25, 0.4)
    X = grid_points((7, 6, 5), spacing, origin=(-1.5, -0.6, -0.8))
    u = np.cross(omega, X)  # u = Omega x r: mm/s for r in mm
    grad = velocity_gradient(u, spacing)
    # d(Omega x r)_i / d x_j = eps_ikj Omega_k: the cross-product matrix [Omega]_x
    cross = np.array([[0.0, -omega[2], omega[1]],
                      [omega[2], 0.0, -omega[0]],
                      [-omega[1], omega[0], 0.0]])
    assert grad.shape == (7, 6, 5, 3, 3)
    np.testing.assert_allclose(grad, np.broadcast_to(cross, grad.shape),
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)
    d = derived_fields(u, spacing)
    np.testing.assert_allclose(d.vorticity, np.broadcast_to(2 * omega, d.vorticity.shape),
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)
    # no strain; ||Omega_tensor||^2 = 2 |Omega|^2, so Q = |Omega|^2
    np.testing.assert_allclose(d.q, np.full(d.q.shape, omega @ omega), rtol=EXACT_RTOL)
    np.testing.assert_allclose(d.divergence, 0.0, atol=EXACT_ATOL)
    assert isinstance(d, DerivedFields) and d.shape == (7, 6, 5) and d.spacing == spacing


def test_uniform_flow_has_no_vorticity_and_no_q():
    u = np.broadcast_to([2.0, -1.0, 0.5], (5, 4, 3, 3))
    d = derived_fields(u, 0.2)
    np.testing.assert_allclose(d.vorticity, 0.0, atol=EXACT_ATOL)
    np.testing.assert_allclose(d.q, 0.0, atol=EXACT_ATOL)
    np.testing.assert_allclose(d.divergence, 0.0, atol=EXACT_ATOL)


def test_shear_flow_vorticity_is_minus_a_and_q_zero():
    a = 3.0  # 1/s
    X = grid_points((6, 7, 4), 0.3)
    u = np.zeros_like(X)
    u[..., 0] = a * X[..., 1]  # u = (a y, 0, 0)
    d = derived_fields(u, 0.3)
    np.testing.assert_allclose(d.vorticity, np.broadcast_to([0.0, 0.0, -a], d.vorticity.shape),
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)
    # rotation and strain are equally strong in a simple shear: ||Omega||^2 = ||S||^2 = a^2/2
    np.testing.assert_allclose(d.q, 0.0, atol=EXACT_ATOL)


def test_derivatives_match_a_loop_over_the_difference_formulas():
    # an independent oracle for the stencils, on a random field (not linear): central
    # differences inside, (-3 f0 + 4 f1 - f2) / 2h at the low edge and its mirror at the high
    # edge, the plain difference on a 2-point axis and 0 on a 1-point axis
    rng = np.random.default_rng(3)
    u = rng.normal(size=(5, 2, 4, 3))
    h = (0.5, 0.7, 0.3)
    grad = velocity_gradient(u, h)
    want = np.zeros_like(grad)
    for idx in np.ndindex(u.shape[:3]):
        for axis in range(3):
            n = u.shape[axis]
            i = idx[axis]

            def at(k, idx=idx, axis=axis):
                p = list(idx)
                p[axis] = k
                return u[tuple(p)]

            if n == 2:
                d = (at(1) - at(0)) / h[axis]
            elif i == 0:
                d = (-3 * at(0) + 4 * at(1) - at(2)) / (2 * h[axis])
            elif i == n - 1:
                d = (3 * at(n - 1) - 4 * at(n - 2) + at(n - 3)) / (2 * h[axis])
            else:
                d = (at(i + 1) - at(i - 1)) / (2 * h[axis])
            want[idx][:, axis] = d
    np.testing.assert_allclose(grad, want, rtol=1e-12, atol=1e-12)  # same sums, other order
    one_plane = velocity_gradient(u[:, :, :1], h)
    np.testing.assert_array_equal(one_plane[..., 2], 0.0)


def test_vorticity_q_and_divergence_of_a_given_gradient():
    # a single gradient tensor, worked by hand: omega = curl, Q = -tr(g g) / 2, div = tr g
    g = np.array([[1.0, 2.0, 3.0],
                  [4.0, 5.0, 6.0],
                  [7.0, 8.0, 10.0]])
    np.testing.assert_allclose(vorticity(g), [8.0 - 6.0, 3.0 - 7.0, 4.0 - 2.0], rtol=1e-15)
    np.testing.assert_allclose(q_criterion(g), -0.5 * np.trace(g @ g), rtol=1e-14)
    np.testing.assert_allclose(divergence(g), 16.0, rtol=1e-15)


# --- the Lamb-Oseen vortex -----------------------------------------------------------------

GAMMA = 50.0  # circulation, mm^2/s
R_CORE = 1.0  # core radius r_c, mm


def lamb_oseen_case(n: int):
    """The vortex (axis z through 0) on an n x n x 3 grid over [-2.5, 2.5]^2 mm.

    Returns the derived fields, the analytic omega_z and Q, and the step h.

    With u_theta(r) = Gamma / (2 pi r) (1 - exp(-r^2 / r_c^2)) and no radial or axial
    velocity, the gradient in the local (r, theta) basis is [[0, -u_theta / r],
    [du_theta/dr, 0]], so

        omega_z = du_theta/dr + u_theta / r = Gamma / (pi r_c^2) exp(-r^2 / r_c^2),
        S:S     = (du_theta/dr - u_theta / r)^2 / 2   (the two off-diagonal entries),
        Q       = (omega_z^2 / 2 - S:S) / 2 = (u_theta / r) du_theta/dr
                = Omega(r) (omega_z(r) - Omega(r)),   Omega(r) = u_theta / r,

    using du_theta/dr = omega_z - u_theta / r. On the axis Q = Omega(0)^2 (a solid-body
    core), and Q < 0 outside r ~ 1.12 r_c, where strain dominates.
    """
    flow = LambOseen(GAMMA, R_CORE)
    x = np.linspace(-2.5, 2.5, n)
    h = float(x[1] - x[0])
    X = np.stack(np.meshgrid(x, x, [-0.1, 0.0, 0.1], indexing="ij"), axis=-1)
    u = flow.velocity(X.reshape(-1, 3)).reshape(X.shape)
    d = derived_fields(u, (h, h, 0.1))
    r = np.hypot(X[..., 0], X[..., 1])
    omega_z = GAMMA / (math.pi * R_CORE**2) * np.exp(-(r / R_CORE) ** 2)
    rate = flow.angular_velocity(r)  # u_theta / r, finite on the axis
    q = rate * (omega_z - rate)
    return d, omega_z, q, h


def test_lamb_oseen_vorticity_and_q_to_second_order():
    coarse, omega_c, q_c, h_c = lamb_oseen_case(41)
    fine, omega_f, q_f, h_f = lamb_oseen_case(81)
    # the central differences' leading error is h^2/6 times a third derivative, which for a
    # Gaussian core of radius r_c is of order (max value) / r_c^2: measured 0.5 (h/r_c)^2 for
    # omega and 1.0 (h/r_c)^2 for Q, relative to their peaks; 2 (h/r_c)^2 bounds both
    tol = 2.0 * (h_f / R_CORE) ** 2
    np.testing.assert_allclose(fine.vorticity[..., 2], omega_f, rtol=0,
                               atol=tol * omega_f.max())
    np.testing.assert_allclose(fine.q, q_f, rtol=0, atol=tol * np.abs(q_f).max())
    # a vortex along z: no in-plane vorticity, no divergence beyond the truncation error
    np.testing.assert_allclose(fine.vorticity[..., :2], 0.0, atol=1e-12 * omega_f.max())
    np.testing.assert_allclose(fine.divergence, 0.0, atol=tol * omega_f.max())
    # halving h divides the error by 4 (second order): between 3.5 and 4.5
    for got_c, want_c, got_f, want_f in ((coarse.vorticity[..., 2], omega_c,
                                          fine.vorticity[..., 2], omega_f),
                                         (coarse.q, q_c, fine.q, q_f)):
        ratio = np.abs(got_c - want_c).max() / np.abs(got_f - want_f).max()
        assert 3.5 < ratio < 4.5, ratio
    assert h_c == pytest.approx(2 * h_f)
    # Q > 0 marks the core: on the axis, not at the corners
    assert fine.q[40, 40, 1] > 0 and fine.q[0, 0, 1] < 0


# --- missing vectors -----------------------------------------------------------------------


def test_a_missing_vector_makes_only_its_stencil_nan():
    omega = np.array([0.0, 0.0, 1.5])
    X = grid_points((9, 8, 7), 0.5)
    u = np.cross(omega, X)
    # at least 3 points from every edge, so no one-sided stencil reaches it
    u[4, 3, 3, 1] = np.nan  # one component missing: the whole vector is missing
    grad = velocity_gradient(u, 0.5)
    bad = np.isnan(grad).any(axis=(-2, -1))
    want = np.zeros((9, 8, 7), bool)
    want[4, 3, 3] = True
    for axis in range(3):
        for step in (-1, 1):
            p = [4, 3, 3]
            p[axis] += step
            want[tuple(p)] = True
    np.testing.assert_array_equal(bad, want)
    # each neighbour loses only the derivative along its own axis
    assert np.isnan(grad[5, 3, 3][:, 0]).all() and np.isfinite(grad[5, 3, 3][:, 1:]).all()
    d = derived_fields(u, 0.5)
    assert np.isnan(d.velocity[4, 3, 3]).all()
    finite = ~want
    np.testing.assert_allclose(d.vorticity[finite], np.broadcast_to(2 * omega, (finite.sum(), 3)),
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)
    assert np.isnan(d.q[want]).all()


def test_a_missing_vector_next_to_an_edge_reaches_the_one_sided_stencil():
    u = np.ones((6, 3, 3, 3))
    u[2, 1, 1] = np.nan
    grad = velocity_gradient(u, 1.0)
    bad_x = np.isnan(grad[:, 1, 1, 0, 0])
    # index 0 uses points 0, 1, 2 (one-sided); 1 and 3 are central neighbours; 2 is missing
    np.testing.assert_array_equal(bad_x, [True, True, True, True, False, False])


def test_inputs_are_not_modified():
    u = np.ones((3, 3, 3, 3))
    u[1, 1, 1, 0] = np.nan
    before = u.copy()
    derived_fields(u, 1.0)
    np.testing.assert_array_equal(u, before)


# --- bad inputs ----------------------------------------------------------------------------


@pytest.mark.parametrize("velocity", [np.zeros((4, 4, 3)), np.zeros((4, 4, 4, 2)),
                                      np.zeros((0, 4, 4, 3)), np.full((2, 2, 2, 3), np.inf)])
def test_bad_velocity_is_refused_by_name(velocity):
    with pytest.raises(TomoreconError, match="velocity"):
        velocity_gradient(velocity, 1.0)


@pytest.mark.parametrize("spacing", [0.0, -1.0, np.nan, (1.0, 2.0), (1.0, 0.0, 1.0), "1",
                                     True])
def test_bad_spacing_is_refused_by_name(spacing):
    with pytest.raises(TomoreconError, match="spacing"):
        derived_fields(np.zeros((3, 3, 3, 3)), spacing)


def test_bad_gradient_is_refused_by_name():
    for fn in (vorticity, q_criterion, divergence):
        with pytest.raises(TomoreconError, match="grad"):
            fn(np.zeros((4, 3)))


def test_velocity_of_strings_is_a_type_error():
    with pytest.raises(TypeError, match="velocity"):
        velocity_gradient(np.full((2, 2, 2, 3), "a"), 1.0)


def test_repr_is_short_and_names_the_grid():
    d = derived_fields(np.zeros((3, 4, 5, 3)), 0.5)
    text = repr(d)
    assert text.startswith("DerivedFields(") and "3x4x5" in text and len(text) < 300
    assert "<table>" in d._repr_html_()
