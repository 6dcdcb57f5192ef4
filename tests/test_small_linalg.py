"""The EKF's small-matrix products and Cholesky solves (`mirrorfdi.observers._small_linalg`)
against NumPy's, and the reason they exist: an EKF run's compiled loop holds no library
kernel (no YNNPACK fusion, no LAPACK call), so XLA compiles it whole."""

import jax
import jax.numpy as jnp
import jax.scipy.linalg
import numpy as np
import pytest

from mirrorfdi import ShapeError
from mirrorfdi.observers import _small_linalg as sl

EPS = np.finfo(np.float64).eps
# sizes on both sides of UNROLL_MAX: written out up to it, the library's kernels above
SIZES = [1, 2, 6, 13, sl.UNROLL_MAX, sl.UNROLL_MAX + 4]


def _spd(rng, n):
    a = rng.standard_normal((n, n))
    return a @ a.T + n * np.eye(n)  # condition number below about 10: a fair forward error


@pytest.mark.parametrize("k", SIZES)
@pytest.mark.parametrize("vector", [False, True])
def test_matmul_is_the_product(k, vector):
    rng = np.random.default_rng(k)
    a = rng.standard_normal((5, k))
    b = rng.standard_normal(k) if vector else rng.standard_normal((k, 3))
    got = np.asarray(jax.jit(sl.matmul)(a, b))
    # a sum of k products in another order: |error| <= k eps (|a| |b|) per entry
    bound = k * EPS * (np.abs(a) @ np.abs(b))
    assert got.shape == (a @ b).shape
    assert np.all(np.abs(got - a @ b) <= bound)


def test_matmul_names_the_shapes_that_do_not_fit():
    with pytest.raises(ShapeError, match=r"\(3, 4\) and \(5, 2\)"):
        sl.matmul(jnp.ones((3, 4)), jnp.ones((5, 2)))


@pytest.mark.parametrize("n", SIZES)
def test_cholesky_is_lapacks_factor(n):
    s = _spd(np.random.default_rng(n), n)
    got = np.asarray(jax.jit(sl.cholesky)(s))
    assert np.all(np.triu(got, 1) == 0.0)  # exactly lower triangular
    # the factor is unique; with cond(S) < 10 both are within a few n eps of each other
    np.testing.assert_allclose(got, np.linalg.cholesky(s), rtol=0, atol=20 * n * EPS)
    np.testing.assert_allclose(got @ got.T, s, rtol=0, atol=20 * n * EPS * np.abs(s).max())


def test_cholesky_of_an_indefinite_matrix_is_nan_as_lapacks():
    s = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 and -1
    assert np.isnan(np.asarray(sl.cholesky(s))).any()
    assert np.isnan(np.asarray(jnp.linalg.cholesky(s))).any()


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("vector", [False, True])
def test_cho_solve_solves(n, vector):
    rng = np.random.default_rng(100 + n)
    s = _spd(rng, n)
    b = rng.standard_normal(n) if vector else rng.standard_normal((n, 4))
    got = np.asarray(jax.jit(lambda s_, b_: sl.cho_solve(sl.cholesky(s_), b_))(s, b))
    # against a dense inverse; cond(S) < 10 keeps the forward error at a few n eps
    np.testing.assert_allclose(got, np.linalg.inv(s) @ b, rtol=0, atol=50 * n * EPS)


@pytest.mark.parametrize("axes", [(0, None), (None, 0), (0, 0)])
def test_under_vmap_each_is_the_library_batched(axes):
    # the batching rule hands a batch to the library: the same results, batched either side
    rng = np.random.default_rng(7)
    runs, n = 3, 6
    s = np.stack([_spd(rng, n) for _ in range(runs)])
    b = rng.standard_normal((runs, n, 2))
    pick = lambda x, ax: x if ax == 0 else x[0]  # noqa: E731
    s_in, b_in = pick(s, axes[0]), pick(b, axes[1])
    solve = jax.vmap(lambda s_, b_: sl.cho_solve(sl.cholesky(s_), b_), in_axes=axes)
    product = jax.vmap(sl.matmul, in_axes=axes)
    for r in range(runs):
        s_r = s[r] if axes[0] == 0 else s[0]
        b_r = b[r] if axes[1] == 0 else b[0]
        np.testing.assert_allclose(solve(s_in, b_in)[r], np.linalg.inv(s_r) @ b_r, atol=1e-13)
        np.testing.assert_allclose(product(s_in, b_in)[r], s_r @ b_r, rtol=1e-14)


def test_derivatives_are_the_librarys_in_both_modes():
    # jax.grad needs a reverse mode, which a custom batching rule alone does not have: the
    # derivatives are the library's, so both modes agree with the library version's
    rng = np.random.default_rng(3)
    a, b, s = rng.standard_normal((4, 6)), rng.standard_normal(6), _spd(rng, 6)

    def ours(a_, s_):
        return jnp.sum(sl.matmul(a_, sl.cho_solve(sl.cholesky(s_), b)) ** 2)

    def library(a_, s_):  # the same factorisation (its derivative reads S as LAPACK does)
        return jnp.sum((a_ @ jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(s_), True), b)) ** 2)

    for mode in (jax.grad, jax.jacfwd):
        for got, want in zip(mode(ours, (0, 1))(a, s), mode(library, (0, 1))(a, s)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_an_ekf_run_of_the_case_study_is_one_loop_without_library_kernels():
    # The case study's EKF has 13 augmented states and 6 outputs: as matrix products its
    # 13 x 13 covariance products were YNNPACK fusions and its Cholesky solves LAPACK
    # calls, each of which keeps XLA's loop kernel by kernel. A batch keeps them (the
    # batching rule): across runs they are the faster kernels.
    import mirrorfdi.casestudies.spacecraft as sc
    from mirrorfdi.casestudies.spacecraft import _reproduce as rep
    from mirrorfdi.simulation import simulate

    system = sc.Spacecraft()
    ekf = rep.method_observer(system, "ekf")
    controller, x0 = sc.AttitudePD(system), sc.initial_state(system)

    def run(scale):
        scenario = sc.scenario("B")
        return simulate(system, controller, scenario, scale * x0, dt=1e-3, n_steps=4, observer=ekf)

    program = jax.jit(run).lower(1.0).compile().as_text()
    assert "__ynn_fusion" not in program
    assert "custom-call(" not in program
    assert 'xla_cpu_small_call="true"' in program  # the loop, compiled as one function
    batch = jax.jit(jax.vmap(run)).lower(jnp.ones(2)).compile().as_text()
    assert "custom-call(" in batch  # LAPACK's batched Cholesky and solves
