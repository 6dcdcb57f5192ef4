"""The array helpers that keep Python's share of a process small: constants converted without
a program of their own (`float_array`), and one trace for a function called several times
within one (`traced_once`)."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mirrorfdi._core.numerics import float_array, traced_once


@pytest.mark.parametrize(
    "value, ndmin",
    [
        (3, 0),
        (2.5, 1),
        ([1, 2, 3], 0),
        (np.arange(6, dtype=np.int32).reshape(2, 3), 1),
        (np.float32(0.1), 1),
        (jnp.arange(4.0, dtype=jnp.float32), 0),
    ],
)
def test_float_array_is_numpys_conversion_as_a_jax_array(value, ndmin):
    got = float_array(value, ndmin=ndmin)
    expected = np.array(value, dtype=np.float64, ndmin=ndmin)
    assert isinstance(got, jax.Array)
    assert got.dtype == jnp.float64 and got.shape == expected.shape
    np.testing.assert_array_equal(np.asarray(got), expected)  # the same float64 values


def test_float_array_keeps_a_float64_array_and_a_traced_value():
    a = jnp.arange(3.0)
    assert float_array(a) is a

    def f(x):
        y = float_array(x, ndmin=1)
        assert isinstance(y, jax.core.Tracer)  # still traced: no host round trip
        return y

    assert jax.jit(f)(2.0).shape == (1,)


def test_float_array_compiles_nothing_where_jnp_asarray_does(caplog):
    # A shape no other test uses, so that neither call finds a program already compiled.
    value = np.arange(13 * 17, dtype=np.int32).reshape(13, 17)
    with caplog.at_level(logging.WARNING, logger="jax"), jax.log_compiles(True):
        float_array(value)
        ours = [r for r in caplog.records if "compil" in r.getMessage()]
        caplog.clear()
        jnp.asarray(value, dtype=float)
        theirs = [r for r in caplog.records if "compil" in r.getMessage()]
    assert ours == []
    assert theirs, "jnp.asarray no longer compiles a conversion: float_array may be moot"


def test_traced_once_traces_a_repeated_call_once_and_leaves_eager_calls_alone():
    calls = []

    def fun(x):
        calls.append(1)
        return jnp.sin(x) * 2.0

    assert traced_once(fun, np.ones(2)) is fun  # nothing traced: run as it is

    def three(x):
        g = traced_once(fun, x)
        return g(g(g(x)))

    x = jnp.linspace(0.0, 1.0, 5)
    out = jax.jit(three)(x)
    assert len(calls) == 1
    calls.clear()
    # the same value as the three calls traced one by one (same compiled arithmetic)
    np.testing.assert_array_equal(out, jax.jit(lambda v: fun(fun(fun(v))))(x))
    assert len(calls) == 3
