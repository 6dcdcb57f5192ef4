"""Isolability geometry against independent answers: SymPy, SciPy, hand-built subspaces."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import sympy as sp

from helpers import LinearSystem
from mirrorfdi import geometry as geo
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.systems import AbstractControlAffineSystem

# --- a small nonlinear system, written twice: in JAX and in SymPy ----------------------------


class Toy(AbstractControlAffineSystem):
    n_states = 3
    n_inputs = 1
    n_outputs = 2
    actuator_fault_inputs = (0,)
    n_sensor_faults = 1
    state_names = ("x1", "x2", "x3")
    input_names = ("u",)
    output_names = ("y1", "y2")
    sensor_fault_names = ("s",)

    def f(self, x):
        return jnp.stack([x[1], -jnp.sin(x[0]) + x[2] * x[1], -x[2] + x[0] ** 2])

    def g(self, x):
        return jnp.stack([jnp.zeros_like(x[0]), 1.0 + 0.0 * x[0], x[0]])[:, None]

    def h(self, x):
        return jnp.stack([x[0], x[1] * x[2]])

    def actuator_fault_map(self, x):
        return self.g(x)

    def sensor_fault_matrix(self):
        return jnp.array([[1.0], [0.0]])


def sympy_output_map(order):
    x = sp.symbols("x1:4")
    u, fa, fs = sp.symbols("u fa fs")
    f = sp.Matrix([x[1], -sp.sin(x[0]) + x[2] * x[1], -x[2] + x[0] ** 2])
    g = sp.Matrix([0, 1, x[0]])
    field = f + g * u + g * fa
    h = sp.Matrix([x[0], x[1] * x[2]])
    rows = [h + sp.Matrix([fs, 0])]
    current = h
    for _ in range(order):
        current = current.jacobian(x) * field
        rows.append(current)
    y = sp.Matrix.vstack(*rows)
    args = (*x, u, fa, fs)
    return (
        sp.lambdify(args, y, "numpy"),
        sp.lambdify(args, y.jacobian(x), "numpy"),
        sp.lambdify(args, y.jacobian([fa]), "numpy"),
        sp.lambdify(args, y.jacobian([fs]), "numpy"),
    )


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_lie_derivatives_and_jacobians_match_sympy(order):
    y_ref, c_ref, fa_ref, fs_ref = sympy_output_map(order)
    rng = np.random.default_rng(order)
    system = Toy()
    for _ in range(4):
        x = rng.uniform(-1, 1, 3)
        u = rng.uniform(-1, 1, 1)
        args = (*x, u[0], 0.0, 0.0)
        y = geo.output_derivatives(system, jnp.asarray(x), jnp.asarray(u), order=order)
        np.testing.assert_allclose(np.ravel(y), np.ravel(y_ref(*args)), rtol=1e-9, atol=1e-12)
        c, fa, es = geo.output_jacobians(system, jnp.asarray(x), jnp.asarray(u), order=order)
        np.testing.assert_allclose(c, np.asarray(c_ref(*args), float), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(fa, np.asarray(fa_ref(*args), float), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(es, np.asarray(fs_ref(*args), float), rtol=1e-9, atol=1e-12)


def test_known_input_derivatives_on_a_linear_system():
    rng = np.random.default_rng(0)
    a, b, c = rng.normal(size=(3, 3)), rng.normal(size=(3, 2)), rng.normal(size=(2, 3))
    system = LinearSystem(a, b, c, np.eye(2))
    x, u, du, ddu = rng.normal(size=3), rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)
    y = geo.output_derivatives(
        system,
        jnp.asarray(x),
        jnp.asarray(u),
        order=3,
        input_derivatives=jnp.asarray(np.stack([du, ddu])),
    )
    np.testing.assert_allclose(y[2], c @ a @ a @ x + c @ a @ b @ u + c @ b @ du, rtol=1e-12)
    np.testing.assert_allclose(
        y[3], c @ a @ a @ a @ x + c @ a @ a @ b @ u + c @ a @ b @ du + c @ b @ ddu, rtol=1e-12
    )


def test_relative_degree():
    system = sc.Spacecraft()
    assert geo.relative_degree(system, sc.initial_state(system)) == (2, 2, 2, 1, 1, 1)
    assert geo.default_order((2, 2, 2, 1, 1, 1)) == 2
    chain = LinearSystem(
        np.diag([1.0, 1.0], 1),
        np.array([[0.0], [0.0], [1.0]]),
        np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        np.zeros((2, 0)),
    )
    assert geo.relative_degree(chain, jnp.zeros(3)) == (3, 2)
    decoupled = LinearSystem(
        np.zeros((2, 2)), np.array([[1.0], [0.0]]), np.eye(2), np.zeros((2, 0))
    )
    assert geo.relative_degree(decoupled, jnp.zeros(2)) == (1, None)


# --- principal angles -------------------------------------------------------------------------


def _random_subspaces(rng, m, ka, kb):
    return rng.normal(size=(m, ka)), rng.normal(size=(m, kb))


@pytest.mark.parametrize("dims", [(6, 1, 1), (6, 2, 3), (9, 3, 2), (5, 3, 3), (12, 1, 5)])
def test_min_angle_matches_scipy(dims):
    rng = np.random.default_rng(sum(dims))
    m, ka, kb = dims
    for _ in range(5):
        a, b = _random_subspaces(rng, *dims)
        expected = scipy.linalg.subspace_angles(a, b).min()
        got = float(geo.min_principal_angle(a, b))
        if ka + kb > m:
            # The subspaces must intersect: the true angle is 0. SciPy returns up to ~1e-7
            # here (it takes the arcsine of a square root); the sine form stays at rounding.
            assert got < 1e-14 and expected < 1e-6
        else:
            np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("delta", [1e-5, 1e-7, 1e-8, 3e-9])
def test_tiny_angles_are_resolved(delta):
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(8, 4)))
    v1, v2, w = q[:, 0], q[:, 1], q[:, 2]
    u = math.cos(delta) * v1 + math.sin(delta) * w
    plane = np.stack([v1 + 0.3 * v2, v2], axis=1)
    ref = scipy.linalg.subspace_angles(u[:, None], plane).min()
    got = float(geo.min_principal_angle(u[:, None], plane))
    assert got == pytest.approx(delta, rel=1e-6) and ref == pytest.approx(delta, rel=1e-6)
    # the vmappable path (pivoted Gram–Schmidt + vector angle) agrees
    basis, rank = geo.orthonormal_basis(jnp.asarray(plane), 1e-9)
    assert int(rank) == 2
    assert float(geo.angle_to_span(jnp.asarray(u), basis, rank, 1e-9)) == pytest.approx(
        delta, rel=1e-6
    )
    # arccos of the cosine would not resolve it below ~1e-8
    naive = math.acos(min(1.0, float(np.linalg.norm(np.linalg.qr(plane)[0].T @ u))))
    assert delta > 2e-8 or abs(naive - delta) > 0.1 * delta


def test_angles_are_invariant_to_basis_change_and_scaling():
    rng = np.random.default_rng(4)
    a, b = _random_subspaces(rng, 7, 2, 3)
    theta = float(geo.min_principal_angle(a, b))
    ma, mb = rng.normal(size=(2, 2)), rng.normal(size=(3, 3))
    assert float(geo.min_principal_angle(a @ ma, b @ mb)) == pytest.approx(theta, rel=1e-10)
    assert float(geo.min_principal_angle(1e-4 * a, 3e3 * b)) == pytest.approx(theta, rel=1e-9)
    assert float(geo.min_principal_angle(b, a)) == pytest.approx(theta, rel=1e-10)


def test_known_intersection_and_known_angle():
    e = np.eye(4)
    plane = e[:, :2]
    assert float(geo.min_principal_angle((e[:, 0] + e[:, 1])[:, None], plane)) < 1e-15
    # two planes sharing a line: angle 0 although neither contains the other
    assert float(geo.min_principal_angle(e[:, [0, 2]], e[:, [0, 3]])) < 1e-15
    for a in (0.3, 1.0, math.pi / 2 - 1e-9):
        line = (math.cos(a) * e[:, 0] + math.sin(a) * e[:, 2])[:, None]
        assert float(geo.min_principal_angle(line, plane)) == pytest.approx(a, rel=1e-12)
    # conventions: an empty residue leaves a defined channel at pi/2; a zero signature is NaN
    assert float(geo.min_principal_angle(e[:, :1], np.zeros((4, 1)))) == pytest.approx(math.pi / 2)
    assert math.isnan(float(geo.min_principal_angle(np.zeros((4, 1)), plane)))


def test_orthonormal_basis_reveals_rank_like_the_svd():
    rng = np.random.default_rng(7)
    for rank in range(0, 5):
        m = rng.normal(size=(9, rank)) @ rng.normal(size=(rank, 6)) if rank else np.zeros((9, 6))
        basis, r = geo.orthonormal_basis(jnp.asarray(m), 1e-9 * max(1.0, np.abs(m).max()))
        assert int(r) == np.linalg.matrix_rank(m) == rank
        q = np.asarray(basis)[:, : int(r)]
        np.testing.assert_allclose(q.T @ q, np.eye(int(r)), atol=1e-13)
        # same column space: projecting m onto it loses nothing
        np.testing.assert_allclose(q @ (q.T @ m), m, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_residual_matrix_properties(seed):
    rng = np.random.default_rng(seed)
    residue = rng.normal(size=(10, 4))
    signature = rng.normal(size=(10, 1))
    h = geo.residual_matrix(residue, atol=1e-9)
    assert h.shape == (6, 10)
    np.testing.assert_allclose(h @ h.T, np.eye(6), atol=1e-13)
    report = geo.verify_residual_matrix(h, residue, signature, atol=1e-9)
    assert report["annihilates_residue"] and report["keeps_signature_rank"]
    theta = float(geo.min_principal_angle(signature, residue))
    assert report["sensitivity"] == pytest.approx(math.sin(theta), rel=1e-10)
    # a signature inside the residue is lost by H: not isolable
    inside = residue @ rng.normal(size=(4, 1))
    assert not geo.verify_residual_matrix(h, residue, inside, atol=1e-9)["keeps_signature_rank"]


# --- the analysis on models -------------------------------------------------------------------


def test_point_analysis_on_a_linear_system_with_a_known_answer():
    # x' = u + fa (two integrators), y = x + E fs: the actuator signatures at order 1 are the
    # columns of B in the y' block, the sensor signature is e_1 in the y block.
    b = np.array([[1.0, 1.0], [0.0, 1.0]])
    system = LinearSystem(np.zeros((2, 2)), b, np.eye(2), np.array([[1.0], [0.0]]))
    r = geo.isolability_at(system, jnp.zeros(2), jnp.zeros(2), order=1)
    # channel 1 vs channel 2: angle between (1, 0) and (1, 1) is 45 deg; the sensor is
    # orthogonal to both (different derivative order)
    np.testing.assert_allclose(r.angles, [math.pi / 4, math.pi / 4, math.pi / 2], rtol=1e-12)
    np.testing.assert_allclose(r.pairwise[0, 1], math.pi / 4, rtol=1e-12)
    assert int(r.rank_c) == 2 and int(r.rank_actuators) == 2 and int(r.rank_all) == 3
    d = geo.isolability_at(system, jnp.zeros(2), jnp.zeros(2), order=1, variant="decoupled")
    # Im C_R contains the sensor direction (y = x): the sensor fault looks like a state error
    assert float(d.angles[2]) < 1e-12
    # scaling a signature does not change any angle
    scaled = LinearSystem(
        np.zeros((2, 2)), b * np.array([1.0, 250.0]), np.eye(2), np.array([[1e-3], [0.0]])
    )
    rs = geo.isolability_at(scaled, jnp.zeros(2), jnp.zeros(2), order=1)
    np.testing.assert_allclose(rs.angles, r.angles, rtol=1e-12)
    np.testing.assert_array_equal(r.isolable(), [True, True, True])
    np.testing.assert_array_equal(d.isolable(), [True, True, False])


@pytest.fixture(scope="module")
def nominal_samples():
    return sc.nominal_samples(sample_step=0.5, horizon=20.0)


def test_spacecraft_wheels_are_never_instantaneously_isolable(nominal_samples):
    tr = nominal_samples
    for order in (1, 2, 3):
        rep = geo.isolability_along(sc.Spacecraft(), tr.t, tr.x, tr.u_cmd, order=order)
        summary = rep.channel_summary()
        for k in ("a1", "a2", "a3", "a4"):
            # four wheels, three torque axes: every wheel's signature lies in the others' span
            assert summary[k]["defined"] and summary[k]["max_deg"] < 1e-9
        for k in ("s1", "s2", "s3"):
            assert summary[k]["min_deg"] == pytest.approx(90.0)
        assert rep.rank_actuators.max() == 3
    order0 = geo.isolability_along(sc.Spacecraft(), tr.t, tr.x, tr.u_cmd, order=0)
    assert order0.channel_summary()["a1"] == {"label": "wheel 1", "defined": False}


def test_report_json_matrix_and_markdown(nominal_samples):
    tr = nominal_samples
    rep = geo.isolability_along(
        sc.Spacecraft(outputs=3), tr.t, tr.x, tr.u_cmd, order=2, variant="decoupled"
    )
    data = rep.to_json()
    assert set(data["channels"]) == {"a1", "a2", "a3", "a4", "s1", "s2", "s3"}
    for k in ("min_deg", "median_deg", "max_deg", "frac_isolable"):
        assert k in data["channels"]["s1"]
    assert set(data["ranks"]) == {"C_R", "actuators", "all"}
    m = np.asarray(data["isolability_matrix"]["matrix"])
    assert m.shape == (7, 7) and (np.diag(m) == 1).all()
    # wheels cannot be told apart pairwise at an instant? They can: two wheel axes differ.
    assert m[0, 1] == 1
    assert "| a1 | wheel 1 |" in rep.markdown()


def test_mirror_map_weights_are_monotone_and_normalised():
    theta = np.array([0.0, 1e-4, 0.01, 0.3, math.pi / 2])
    xi = geo.mirror_map_weights(theta, kappa=1.0, s_floor=1e-3)
    assert xi.min() == pytest.approx(1.0) and xi[-1] == pytest.approx(1.0)
    assert (np.diff(xi) <= 0).all() and xi[0] == pytest.approx(1e3)
    assert np.allclose(geo.mirror_map_weights(theta, kappa=0.0), 1.0)
    with pytest.raises(ValueError):
        geo.mirror_map_weights(theta, s_floor=0.0)


def test_analysis_is_jit_and_vmap_consistent(nominal_samples):
    tr = nominal_samples
    system = sc.Spacecraft()
    rep = geo.isolability_along(system, tr.t, tr.x, tr.u_cmd, order=2, variant="decoupled")
    one = geo.isolability_at(system, tr.x[7], tr.u_cmd[7], order=2, variant="decoupled")
    np.testing.assert_allclose(rep.angles[7], one.angles, rtol=1e-9, atol=1e-15)


def test_spacecraft_third_order_map_matches_sympy():
    import sympy_spacecraft

    c_fun, fa_fun = sympy_spacecraft.output_map(3, outputs=6)
    rng = np.random.default_rng(11)
    xs, us = rng.uniform(-0.5, 0.5, (4, 6)), rng.uniform(-0.1, 0.1, (4, 4))
    c_ref, fa_ref = sympy_spacecraft.evaluate(c_fun, fa_fun, xs, us)
    system = sc.Spacecraft()
    for k in range(4):
        c, fa, es = geo.output_jacobians(system, jnp.asarray(xs[k]), jnp.asarray(us[k]), order=3)
        np.testing.assert_allclose(c, c_ref[k], rtol=1e-9, atol=1e-9 * np.abs(c_ref[k]).max())
        np.testing.assert_allclose(fa, fa_ref[k], rtol=1e-9, atol=1e-9 * np.abs(fa_ref[k]).max())
        np.testing.assert_array_equal(es, np.eye(24, 3))  # (E, 0, 0, 0) with E = [I; 0]


def test_input_derivatives_from_samples_and_their_use_along_a_trajectory():
    t = np.linspace(0.0, 10.0, 1001)
    u = np.stack([np.sin(t), np.cos(2 * t)], axis=1)
    d = np.asarray(geo.input_derivatives_from_samples(t, u, 2))
    inner = slice(5, -5)
    # second-order differences at h = 0.01: error ~ h^2 |u'''| / 6 (first), a few 1e-4 (second)
    np.testing.assert_allclose(d[inner, 0, 0], np.cos(t[inner]), atol=2e-5)
    np.testing.assert_allclose(d[inner, 0, 1], -2 * np.sin(2 * t[inner]), atol=2e-4)
    np.testing.assert_allclose(d[inner, 1, 0], -np.sin(t[inner]), atol=1e-4)
    # along a linear system, the map with these derivatives is C A^2 x + C A B u + C B u'
    rng = np.random.default_rng(5)
    a, b, c = rng.normal(size=(2, 2)), rng.normal(size=(2, 2)), np.eye(2)
    system = LinearSystem(a, b, c, np.eye(2))
    xs = rng.normal(size=(t.size, 2))
    rep = geo.isolability_along(system, t, xs, u, order=2, input_derivatives=d[:, :1])
    y = geo.output_derivatives(
        system,
        jnp.asarray(xs[50]),
        jnp.asarray(u[50]),
        order=2,
        input_derivatives=jnp.asarray(d[50, :1]),
    )
    np.testing.assert_allclose(y[2], a @ a @ xs[50] + a @ b @ u[50] + b @ d[50, 0], rtol=1e-12)
    assert rep.angles.shape == (t.size, 4)
    with pytest.raises(ValueError, match="N >= 3"):
        geo.input_derivatives_from_samples(t[:2], u[:2], 1)
