"""`parallel_vmap`: a batch in equal chunks on threads gives what one `vmap` gives."""

import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import learned_observer_run
from mirrorfdi import ShapeError
from mirrorfdi.casestudies import spacecraft as sc
from mirrorfdi.simulation import _parallel, parallel_vmap, simulate
from mirrorfdi.simulation._parallel import _compile, chunk_indices
from mirrorfdi.systems import ScenarioDistribution, sample_scenarios


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 300), workers=st.integers(1, 9), chunk=st.none() | st.integers(1, 40))
def test_chunks_cover_the_batch_in_order_with_one_shape(n, workers, chunk):
    rows = chunk_indices(n, workers, chunk)
    sizes = {len(r) for r in rows}
    assert len(sizes) == 1  # one shape, one compiled program
    size = sizes.pop()
    flat = np.concatenate(rows)
    np.testing.assert_array_equal(flat[:n], np.arange(n))
    assert np.all(flat[n:] == n - 1)  # padding repeats the last run
    assert len(flat) - n < size  # never a whole chunk of padding
    if chunk is None:
        assert len(rows) <= min(workers, n)
        assert size == -(-n // min(workers, n))
    else:
        assert size == chunk


EPS = float(np.finfo(float).eps)


class Gain(eqx.Module):
    """A static leaf (the exponent) beside array leaves, as in a model."""

    k: jax.Array
    power: int = eqx.field(static=True)


def _field(params, x, gain):
    # nonlinear, with a reduction and a matrix product inside, pytrees in and out
    a = jnp.tanh(params["a"] @ x) ** gain.power
    return {"y": a * gain.k + params["b"], "s": jnp.sum(jnp.sin(x) * params["b"])}


def _batch(n, seed=0):
    rng = np.random.default_rng(seed)
    params = {"a": jnp.asarray(rng.normal(size=(n, 3, 4))), "b": jnp.asarray(rng.normal(size=n))}
    x = jnp.asarray(rng.normal(size=(n, 4)))
    gain = Gain(k=jnp.asarray(rng.normal(size=n)), power=3)
    return params, x, gain


@pytest.mark.parametrize("n, workers, chunk", [(1, 2, None), (5, 2, None), (7, 3, None),
                                               (8, 2, None), (9, 1, None), (10, 2, 4)])
def test_equals_one_vmap(n, workers, chunk):
    args = _batch(n)
    expected = eqx.filter_vmap(_field)(*args)
    got = parallel_vmap(_field, workers=workers, chunk=chunk)(*args)
    assert jax.tree.structure(got) == jax.tree.structure(expected)
    for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
        assert g.shape == e.shape
        # the same arithmetic, compiled for another batch size: XLA may take a run through
        # vector code in one and the scalar remainder in the other, whose tanh and sine can
        # differ in the last bit; a few eps of each array's scale bound that
        np.testing.assert_allclose(g, e, rtol=0, atol=8 * EPS * float(np.abs(e).max()))


def test_one_compiled_program_and_progress_in_the_calling_thread():
    traces = []

    def fn(x):
        traces.append(x.shape)  # a Python side effect runs only while tracing
        return 2.0 * x

    calls = []
    runs = parallel_vmap(
        fn, workers=2, chunk=4, progress=lambda d, t: calls.append((d, t, threading.get_ident()))
    )
    for n in (5, 8, 11):
        calls.clear()
        out = runs(jnp.arange(float(n)))
        np.testing.assert_array_equal(out, 2.0 * np.arange(n))
        assert [(d, t) for d, t, _ in calls] == [(min(n, k), n) for k in range(4, n + 4, 4)]
        assert {i for *_, i in calls} == {threading.get_ident()}
    assert traces == [()]  # traced once, for chunks of 4, whatever the batch size


def test_errors_name_what_came():
    runs = parallel_vmap(lambda x, y: x + y)
    with pytest.raises(ShapeError, match="same number of runs on its first axis; got 3, 4"):
        runs(jnp.zeros(3), jnp.zeros(4))
    with pytest.raises(ShapeError, match="got none"):
        parallel_vmap(lambda c: c)(2.0)
    with pytest.raises(ShapeError, match="got a 0-d array"):
        runs(jnp.zeros(3), jnp.asarray(1.0))
    with pytest.raises(ShapeError, match="a batch of 0 runs"):
        runs(jnp.zeros(0), jnp.zeros(0))
    with pytest.raises(TypeError, match="by position .* got keywords y"):
        runs(jnp.zeros(3), y=jnp.zeros(3))
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="workers must be a positive int or None"):
            parallel_vmap(lambda x: x, workers=bad)
    with pytest.raises(ValueError, match="chunk must be a positive int or None, got 0"):
        parallel_vmap(lambda x: x, chunk=0)
    # an error inside a chunk reaches the caller
    with pytest.raises(ValueError, match="from a chunk"):
        parallel_vmap(_raises, workers=2)(jnp.zeros(4))


def _raises(x):
    raise ValueError("from a chunk")


def test_closed_loop_batch_equals_one_vmap():
    """Five closed loops of the case study (faults drawn per run, measurement noise), in
    two chunks of 3 against one `vmap` of 5."""
    system = sc.Spacecraft()
    controller = sc.AttitudePD(system)
    x0 = sc.initial_state(system)
    # every channel faulty from early on, so that a short run has them
    early = ScenarioDistribution(
        p_loss=1.0, p_bias=1.0, p_sensor=1.0, start_fraction=(0.0, 0.1), min_duration=0.1
    )
    scenarios = sample_scenarios(4, 5, 4, 3, 0.2, early)
    noise = sc.measurement_noise(1e-4, 1e-4, system=system)

    def run(scenario, key):
        return simulate(system, controller, scenario, x0, dt=1e-3, n_steps=200,
                        noise=noise, key=key, save_every=10)

    keys = jax.random.split(jax.random.key(5), 5)
    expected = eqx.filter_vmap(run)(scenarios, keys)
    got = parallel_vmap(run, workers=2)(scenarios, keys)
    for name in ("x", "y", "u_cmd", "fa", "fs"):
        # rounding as in test_equals_one_vmap, carried through 200 steps of a contracting
        # loop: measured at most 2e-16 of each array's scale, bounded at 1e-13
        e = np.asarray(getattr(expected, name))
        np.testing.assert_allclose(getattr(got, name), e, rtol=0, atol=1e-13 * np.abs(e).max())
    np.testing.assert_array_equal(got.diverged_step, -np.ones(5))
    # each run had faults of its own
    assert np.all(np.abs(got.fa).max(axis=(1, 2)) > 0)
    assert np.all(np.abs(got.fs).max(axis=(1, 2)) > 0)


def _products_and_sums(a, x):
    # per run: a matrix of its own times a vector, written as a sum of products (as
    # mirrorfdi._core.numerics.matvec writes a model's small products), then a product with
    # a matrix every run shares
    return jnp.tanh(jnp.sum(a * x[None, :], axis=1)) @ jnp.ones((12, 5))


def _library_kernels(lowered, options) -> int:
    """YNNPACK kernels of ``lowered`` compiled with ``options`` (None: `BATCH_OPTIONS`)."""
    return _compile(lowered, options).as_text().count("__ynn")


def test_batch_options_give_the_library_only_matrix_products():
    """`BATCH_OPTIONS` keep the batch's reductions in XLA's own fused kernels (by default
    XLA hands a batched sum of products to YNNPACK as a kernel of its own), and leave the
    matrix products to YNNPACK; the results agree to rounding."""
    rng = np.random.default_rng(2)
    a, x = jnp.asarray(rng.normal(size=(64, 12, 7))), jnp.asarray(rng.normal(size=(64, 7)))
    lowered = jax.jit(jax.vmap(_products_and_sums)).lower(a, x)
    xla_default = _library_kernels(lowered, {})
    if xla_default == 0:
        pytest.skip("this jaxlib hands nothing of this batch to YNNPACK")
    assert _library_kernels(lowered, None) == xla_default - 1  # the product stays
    expected = jax.vmap(_products_and_sums)(a, x)
    got = parallel_vmap(_products_and_sums, workers=2)(a, x)
    np.testing.assert_allclose(got, expected, rtol=0, atol=8 * EPS * float(np.abs(expected).max()))


def test_compiler_options_given_are_used_and_unknown_defaults_are_dropped(monkeypatch):
    args = _batch(4)
    expected = eqx.filter_vmap(_field)(*args)
    with pytest.raises(jax.errors.JaxRuntimeError, match="No such compile option"):
        parallel_vmap(_field, compiler_options={"xla_cpu_no_such_option": "1"})(*args)
    # a jaxlib without the default option: XLA's own defaults instead of an error
    monkeypatch.setattr(_parallel, "BATCH_OPTIONS", {"xla_cpu_no_such_option": "1"})
    got = parallel_vmap(_field, workers=2)(*args)
    for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
        np.testing.assert_allclose(g, e, rtol=0, atol=8 * EPS * float(np.abs(e).max()))


def test_learned_observer_batch_equals_one_vmap():
    """Three runs of Scenario B with the case study's learned MD observer past its 1 s
    warm-up, measurement noise drawn per run: two chunks of 2 (compiled with
    `BATCH_OPTIONS`) against one `vmap` of 3 (XLA's defaults). The same arithmetic,
    fused and vectorised differently, through a contracting observer: the runs agree to
    rounding (measured 5e-17 of each array's scale; bound 1e-11, as for loops compiled
    whole in tests/test_loop_kernels.py)."""
    run = learned_observer_run()
    keys = jax.random.split(jax.random.key(7), 3)
    expected = jax.vmap(run)(keys)
    got = parallel_vmap(run, workers=2)(keys)
    leaves = jax.tree.leaves((expected.x, expected.observer))
    assert len(leaves) > 3  # the plant's states and the observer's arrays
    for g, e in zip(jax.tree.leaves((got.x, got.observer)), leaves):
        e = np.asarray(e)
        np.testing.assert_allclose(g, e, rtol=0, atol=1e-11 * np.abs(e).max())
