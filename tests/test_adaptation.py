"""Mirror maps and the adaptation law against dense algebra and a closed-loop example."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mirrorfdi.adaptation import (
    AbstractMirrorMap,
    ElasticNet,
    Euclidean,
    dense_column_hessian,
    dual_rate,
    weight_rate,
)
from mirrorfdi.simulation import RK4

columns = hnp.arrays(np.float64, (5, 2), elements=st.floats(-3, 3))
params = dict(
    alpha=st.floats(0.0, 2.0),
    beta=st.floats(0.1, 3.0),
    eps=st.floats(1e-4, 1.0),
    xi=st.floats(0.5, 5.0),
)


@settings(deadline=None, max_examples=60)
@given(w=columns, v=columns, **params)
def test_closed_form_inverse_hessian_equals_the_dense_inverse(w, v, alpha, beta, eps, xi):
    mm = ElasticNet(alpha=alpha, beta=beta, eps=eps, xi=[xi, 2 * xi])
    got = np.asarray(mm.inverse_hessian_vector_product(jnp.asarray(w), jnp.asarray(v)))
    for j in range(2):
        k = np.asarray(dense_column_hessian(mm, jnp.asarray(w), j))  # autodiff Hessian
        s = np.sqrt(w[:, j] @ w[:, j] + eps)
        xi_j = [xi, 2 * xi][j]
        formula = (beta * xi_j + alpha / s) * np.eye(5) - alpha / s**3 * np.outer(w[:, j], w[:, j])
        np.testing.assert_allclose(k, formula, rtol=1e-10, atol=1e-12)
        # K is well conditioned here (eigenvalues within [beta xi, beta xi + alpha/sqrt eps])
        np.testing.assert_allclose(got[:, j], np.linalg.solve(k, v[:, j]), rtol=1e-9, atol=1e-12)


@settings(deadline=None, max_examples=60)
@given(a=columns, b=columns, **params)
def test_bregman_divergence_is_nonnegative_and_zero_on_the_diagonal(a, b, alpha, beta, eps, xi):
    for mm in (ElasticNet(alpha=alpha, beta=beta, eps=eps, xi=[xi, xi]), Euclidean()):
        d = float(mm.bregman_divergence(jnp.asarray(a), jnp.asarray(b)))
        scale = 1.0 + float(mm.potential(jnp.asarray(a))) + float(mm.potential(jnp.asarray(b)))
        assert d >= -1e-12 * scale
        assert abs(float(mm.bregman_divergence(jnp.asarray(a), jnp.asarray(a)))) <= 1e-12 * scale
        if not np.allclose(a, b):
            assert d > 0


@settings(deadline=None, max_examples=60)
@given(
    w=columns,
    phi=hnp.arrays(np.float64, 5, elements=st.floats(-3, 3)),
    e=hnp.arrays(np.float64, 2, elements=st.floats(-3, 3)),
    mask=hnp.arrays(np.bool_, (5, 2)),
    **params,
)
def test_masked_law_is_mirror_descent_on_the_unmasked_weights(
    w, phi, e, mask, alpha, beta, eps, xi
):
    """Holding the masked weights at zero, column j's potential is a function of its kept
    weights w_S alone, with Hessian K_j[S, S]; mirror descent on it moves w_S at
    K_j[S, S]^{-1} (gamma_j phi_S e_j) - sigma w_S (a dense solve here) and the rest not at
    all."""
    w = np.where(mask, w, 0.0)
    mm = ElasticNet(alpha=alpha, beta=beta, eps=eps, xi=[xi, 2 * xi])
    gamma, sigma = np.array([1.5, 0.5]), 0.2
    got = np.asarray(
        weight_rate(
            mm,
            jnp.asarray(w),
            jnp.asarray(phi),
            jnp.asarray(e),
            gamma=gamma,
            sigma=sigma,
            mask=jnp.asarray(mask),
        )
    )
    assert np.all(got[~mask] == 0.0)  # exactly: the masked weights never leave zero
    for j in range(2):
        keep = mask[:, j]
        k = np.asarray(dense_column_hessian(mm, jnp.asarray(w), j))[np.ix_(keep, keep)]
        want = np.linalg.solve(k, gamma[j] * phi[keep] * e[j]) - sigma * w[keep, j]
        np.testing.assert_allclose(got[keep, j], want, rtol=1e-9, atol=1e-12)


def test_gradient_matches_autodiff():
    mm = ElasticNet(alpha=0.7, beta=1.3, eps=1e-2, xi=[1.0, 3.0])
    w = jnp.asarray(np.random.default_rng(0).normal(size=(4, 2)))
    np.testing.assert_allclose(mm.grad_potential(w), jax.grad(mm.potential)(w), rtol=1e-12)


def test_md_with_alpha_zero_and_unit_beta_xi_is_gd_exactly():
    rng = np.random.default_rng(1)
    w, phi, e = rng.normal(size=(6, 3)), rng.normal(size=6), rng.normal(size=3)
    gamma = np.array([1.0, 2.0, 0.5])
    md = weight_rate(
        ElasticNet(alpha=0.0, beta=1.0, eps=1e-3, xi=np.ones(3)),
        jnp.asarray(w),
        jnp.asarray(phi),
        jnp.asarray(e),
        gamma=gamma,
        sigma=0.1,
    )
    gd = weight_rate(
        Euclidean(), jnp.asarray(w), jnp.asarray(phi), jnp.asarray(e), gamma=gamma, sigma=0.1
    )
    np.testing.assert_array_equal(md, gd)
    np.testing.assert_allclose(gd, np.outer(phi, gamma * e) - 0.1 * w, rtol=1e-14)


def test_normalised_law_divides_by_feature_energy():
    phi = jnp.array([3.0, 4.0])
    raw = weight_rate(Euclidean(), jnp.zeros((2, 1)), phi, jnp.array([1.0]), gamma=[1.0])
    norm = weight_rate(
        Euclidean(), jnp.zeros((2, 1)), phi, jnp.array([1.0]), gamma=[1.0], normalisation=5.0
    )
    np.testing.assert_allclose(norm, raw / (1 + 25.0 / 25.0))


def _scalar_loop(mirror_map, sign, *, gain=2.0, gamma=5.0, fault=0.3, t1=30.0, dt=1e-3):
    """x' = u + fa, y = x; observer xh' = u + w + L (y - xh); w' = sign * law(L r)."""

    def field(t, z):
        del t
        x, xh, w = z[0], z[1], z[2:].reshape(1, 1)
        r = x - xh
        dw = sign * weight_rate(mirror_map, w, jnp.ones(1), jnp.atleast_1d(gain * r), gamma=[gamma])
        return jnp.concatenate(
            [jnp.atleast_1d(fault), jnp.atleast_1d(w[0, 0] + gain * r), dw.reshape(-1)]
        )

    def body(z, _):
        return RK4().step(field, 0.0, z, dt), None

    z, _ = jax.lax.scan(body, jnp.array([0.0, 0.1, 0.0]), None, length=round(t1 / dt))
    return z


@pytest.mark.parametrize(
    "mm", [Euclidean(), ElasticNet(alpha=0.1, beta=1.0, eps=1e-3, xi=[1.0])], ids=["GD", "MD"]
)
def test_descent_sign_converges_and_the_printed_sign_diverges(mm):
    gain, gamma = 2.0, 5.0
    z = _scalar_loop(mm, +1.0, gain=gain, gamma=gamma)
    assert abs(float(z[2]) - 0.3) < 1e-4 and abs(float(z[0] - z[1])) < 1e-4
    z_bad = _scalar_loop(mm, -1.0, gain=gain, gamma=gamma)
    assert not np.isfinite(float(z_bad[2])) or abs(float(z_bad[2])) > 1e3
    # the linearised error dynamics: s^2 + L s + gamma L (stable) against s^2 + L s - gamma L
    assert (np.roots([1, gain, gamma * gain]).real < 0).all()
    assert (np.roots([1, gain, -gamma * gain]).real > 0).any()


dual_params = dict(
    alpha=st.floats(0.0, 2.0),
    beta=st.floats(0.1, 3.0),
    eps=st.sampled_from([0.0, 1e-8, 1e-4, 1e-2, 1.0]),
    xi=st.floats(0.5, 5.0),
)


@settings(deadline=None, max_examples=80)
@given(theta=columns, scale=st.floats(1e-6, 1e3), **dual_params)
def test_grad_conjugate_inverts_grad_potential(theta, scale, alpha, beta, eps, xi):
    mm = ElasticNet(alpha=alpha, beta=beta, eps=eps, xi=[xi, 3 * xi])
    theta = scale * theta
    w = np.asarray(mm.grad_conjugate(jnp.asarray(theta)))
    back = np.asarray(mm.grad_potential(jnp.asarray(w)))
    norm = np.linalg.norm(theta, axis=0)
    for j in range(2):
        if eps == 0 and norm[j] <= alpha:
            # the group soft-threshold: inside the ball of radius alpha the column is zero,
            # where the subdifferential alpha * (unit ball) holds theta
            assert not w[:, j].any()
        else:
            # rounding of |theta| times a few steps' worth
            np.testing.assert_allclose(back[:, j], theta[:, j], rtol=0, atol=1e-13 * (1 + norm[j]))
    np.testing.assert_array_equal(np.asarray(Euclidean().grad_conjugate(jnp.asarray(theta))), theta)


def test_grad_conjugate_against_a_root_finder_and_autodiff():
    """An independent inverse (SciPy's root finder on grad psi) and the derivative of the
    inverse, which for a smooth map is the inverse Hessian."""
    from scipy.optimize import root

    rng = np.random.default_rng(3)
    for eps in (1e-4, 1e-2, 1.0):
        mm = ElasticNet(alpha=0.7, beta=1.3, eps=eps, xi=[1.0, 2.5])
        theta = rng.standard_normal((4, 2)) * np.array([0.5, 3.0])  # one inside, one outside
        w = np.asarray(mm.grad_conjugate(jnp.asarray(theta)))
        for j in range(2):
            col = mm.grad_potential

            def residual(c, j=j):
                full = np.zeros((4, 2))
                full[:, j] = c
                return np.asarray(col(jnp.asarray(full)))[:, j] - theta[:, j]

            sol = root(residual, theta[:, j], tol=1e-14)
            assert sol.success
            np.testing.assert_allclose(w[:, j], sol.x, rtol=1e-9, atol=1e-12)
            jac = jax.jacfwd(
                lambda c, j=j: mm.grad_conjugate(jnp.asarray(theta).at[:, j].set(c))[:, j]
            )(jnp.asarray(theta[:, j]))
            hessian = np.asarray(dense_column_hessian(mm, jnp.asarray(w), j))
            np.testing.assert_allclose(
                np.asarray(jac), np.linalg.inv(hessian), rtol=1e-8, atol=1e-10
            )
        # the generic Newton of the base class finds the same weights where it converges
        generic = AbstractMirrorMap.grad_conjugate(mm, jnp.asarray(theta))
        np.testing.assert_allclose(np.asarray(generic), w, rtol=1e-10, atol=1e-12)


@settings(deadline=None, max_examples=60)
@given(
    w=columns,
    phi=hnp.arrays(np.float64, 5, elements=st.floats(-3, 3)),
    e=hnp.arrays(np.float64, 2, elements=st.floats(-3, 3)),
    mask=hnp.arrays(np.bool_, (5, 2)),
    normalised=st.booleans(),
    **params,
)
def test_the_dual_law_is_the_primal_law_in_the_dual_variables(
    w, phi, e, mask, normalised, alpha, beta, eps, xi
):
    """Theta = grad psi(W) moves at K(W) W': the dual rate, mapped back by the inverse
    Hessian, is `weight_rate`, masked, leaky and normalised alike; and K v is the Hessian
    (autodiff) times v."""
    w = np.where(mask, w, 0.0)
    kw = dict(gamma=np.array([1.5, 0.5]), sigma=0.2, mask=jnp.asarray(mask))
    kw["normalisation"] = 2.0 if normalised else None
    for mm in (ElasticNet(alpha=alpha, beta=beta, eps=eps, xi=[xi, 2 * xi]), Euclidean()):
        args = (mm, jnp.asarray(w), jnp.asarray(phi), jnp.asarray(e))
        dual = dual_rate(*args, **kw)
        primal = np.asarray(weight_rate(*args, **kw))
        back = np.asarray(mm.inverse_hessian_vector_product(jnp.asarray(w), dual))
        scale = 1.0 + np.abs(primal).max()
        np.testing.assert_allclose(back, primal, rtol=0, atol=1e-9 * scale)
        assert np.all(np.asarray(dual)[~mask] == 0.0)
        v = jnp.asarray(phi[:, None] * e[None, :])
        for j in range(2):
            k = np.asarray(dense_column_hessian(mm, jnp.asarray(w), j))
            np.testing.assert_allclose(
                np.asarray(mm.hessian_vector_product(jnp.asarray(w), v))[:, j],
                k @ np.asarray(v)[:, j],
                rtol=1e-10,
                atol=1e-10,
            )


def test_the_elastic_nets_newton_converges_everywhere_before_its_bound():
    """Every column stops by the convergence test, never by `NEWTON_STEPS`, over a grid of
    the parameters and of |theta| from far inside the ball of radius alpha (inactive columns,
    whose rho is far below |theta|: before the residual test they always ran all 40 steps)
    through the kink to far outside; and the weights found invert grad psi."""
    from mirrorfdi.adaptation._mirror_maps import NEWTON_STEPS

    alpha, beta, eps = np.meshgrid(
        [1e-3, 1e-2, 1.0], [0.1, 1.0, 5.0], [1e-12, 1e-8, 1e-4, 1.0], indexing="ij"
    )
    params = [jnp.asarray(a.ravel()) for a in (alpha, beta, eps)]

    def steps_and_error(a, b, e, norm):
        mm = ElasticNet(alpha=a, beta=b, eps=e, xi=[1.0])
        rho, steps = mm.radius(norm[None])
        theta = jnp.stack([norm, jnp.zeros(())])[:, None]  # one column of norm |theta|
        back = mm.grad_potential(mm.grad_conjugate(theta))
        return steps, jnp.max(jnp.abs(back - theta)) / (1.0 + norm), rho[0]

    for scale in (1e-6, 0.5, 1.0 - 1e-9, 1.0 + 1e-9, 2.0, 1e3):
        norms = params[0] * scale  # |theta| / alpha = scale
        steps, error, rho = jax.jit(jax.vmap(steps_and_error))(*params, norms)
        assert int(steps.max()) < NEWTON_STEPS, scale
        assert float(error.max()) < 1e-13, scale  # rounding of |theta| times a few steps
        assert bool(jnp.all(rho >= 0.0))


@settings(deadline=None, max_examples=60)
@given(w=columns, zero=st.sampled_from([None, 0, 1]), **dual_params)
def test_the_dual_leak_is_the_curvature_times_the_weights_and_finite_at_eps_zero(
    w, zero, alpha, beta, eps, xi
):
    """K(W) W, the leak of the dual law: the Hessian (autodiff, dense) times W wherever the
    Hessian is finite; with eps = 0 a zero column (unbounded curvature) gets the limit 0, and
    every other column (beta xi_j) w_j, as (alpha/s - alpha |w|^2/s^3) w cancels exactly.
    The inverse Hessian of such a column is 0, the others' the dense inverse's."""
    w = np.where(np.abs(w) < np.finfo(float).tiny, 0.0, w)  # XLA's CPU flushes subnormals
    if zero is not None:
        w[:, zero] = 0.0
    mm = ElasticNet(alpha=alpha, beta=beta, eps=eps, xi=[xi, 2 * xi])
    got = np.asarray(mm.curvature_times_weights(jnp.asarray(w)))
    inverse = np.asarray(mm.inverse_hessian_vector_product(jnp.asarray(w), jnp.ones((5, 2))))
    assert np.isfinite(got).all() and np.isfinite(inverse).all()
    for j in range(2):
        norm = np.linalg.norm(w[:, j])
        if eps == 0 and not np.any(w[:, j]):
            assert np.all(got[:, j] == 0.0)
            # alpha = 0 is the ridge alone, K = beta xi_j I (autodiff's Hessian is NaN there;
            # XLA's CPU flushes a subnormal alpha to 0)
            limit = 0.0 if alpha >= np.finfo(float).tiny else 1.0 / (beta * xi * (1 + j))
            np.testing.assert_allclose(inverse[:, j], limit, rtol=1e-15)
            continue
        if eps == 0 and norm < 1e-6:
            continue  # the dense Hessian's alpha / s^3 overflows its cancellation here
        k = np.asarray(dense_column_hessian(mm, jnp.asarray(w), j))
        expected = k @ w[:, j]
        # the largest entry of K times that of w (|w|^2 may underflow where w does not)
        scale = (beta * xi * (1 + j) + alpha / np.sqrt(norm**2 + eps)) * np.abs(w[:, j]).max()
        np.testing.assert_allclose(got[:, j], expected, rtol=1e-10, atol=1e-10 * scale)
        if eps == 0:
            expected = beta * xi * (1 + j) * w[:, j]  # to a subnormal, which XLA flushes
            np.testing.assert_allclose(got[:, j], expected, rtol=1e-13, atol=np.finfo(float).tiny)
        np.testing.assert_allclose(
            inverse[:, j], np.linalg.solve(k, np.ones(5)), rtol=1e-8, atol=1e-12
        )
