"""`looped_when_batched`: under `vmap` a loop over the runs, with each run's own result and
the function's own derivatives; the observer's field batched that way gives each run what it
gives alone."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import learned_observer_run
from mirrorfdi._core import compilation
from mirrorfdi._core.batching import looped_when_batched, vectorised_batches

EPS = np.finfo(float).eps


class Params(eqx.Module):
    a: jax.Array
    b: jax.Array
    power: int = eqx.field(static=True)


def _plain(p: Params, x, scale):
    # a small product, transcendental functions and a static leaf: no loop of its own
    y = jnp.tanh(p.a @ x + p.b) ** p.power
    return {"y": scale * y, "norm": jnp.sum(jnp.sin(x) ** 2)}


_looped = looped_when_batched(_plain)


def _args(n):
    rng = np.random.default_rng(3)
    p = Params(jnp.asarray(rng.standard_normal((4, 3))), jnp.asarray(rng.standard_normal(4)), 3)
    return p, jnp.asarray(rng.standard_normal((n, 3))), jnp.asarray(rng.uniform(1, 2, n))


def _assert_close(got, expected, ulps=8):
    for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected), strict=True):
        e = np.asarray(e)
        np.testing.assert_allclose(g, e, rtol=0, atol=ulps * EPS * max(np.abs(e).max(), 1e-300))


def test_the_flag_is_read_from_xla_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "")
    assert not compilation.loops_compiled_whole()
    for value, whole in (("1024", False), ("1000000000", True), ("2e9", True), ("x", False)):
        flags = "--xla_cpu_enable_fast_math=false --xla_backend_extra_options=" + (
            f"{compilation.LOOP_OPTION}={value}"
        )
        monkeypatch.setenv("XLA_FLAGS", flags)
        assert compilation.loops_compiled_whole() is whole, value


@pytest.mark.parametrize("whole", [True, False])
def test_each_run_gets_what_it_gets_alone(monkeypatch, whole):
    """Batched arguments mixed with shared ones (the parameters, a static leaf among them),
    a nested `vmap`, and the same results when the process leaves loops kernel by kernel
    (then the batch is vectorised): each run as `_plain` gives it alone, to a few roundings
    (the same arithmetic, compiled for another program)."""
    if not whole:
        monkeypatch.setenv("XLA_FLAGS", "")
    assert compilation.loops_compiled_whole() is whole
    p, xs, scales = _args(5)
    got = jax.jit(jax.vmap(_looped, in_axes=(None, 0, 0)))(p, xs, scales)
    shared_scale = jax.jit(jax.vmap(_looped, in_axes=(None, 0, None)))(p, xs, scales[0])
    for i in range(5):
        _assert_close(jax.tree.map(lambda a, i=i: a[i], got), _plain(p, xs[i], scales[i]))
        _assert_close(
            jax.tree.map(lambda a, i=i: a[i], shared_scale), _plain(p, xs[i], scales[0])
        )
    grid = jnp.stack([xs, 2 * xs])  # (2, 5, 3): runs within runs
    nested = jax.jit(jax.vmap(jax.vmap(_looped, in_axes=(None, 0, None)), in_axes=(None, 0, None)))
    out = nested(p, grid, scales[1])
    _assert_close(out["y"][1, 3], _plain(p, 2 * xs[3], scales[1])["y"])


@pytest.mark.parametrize("whole", [True, False])
def test_a_batch_is_one_loop_over_its_runs_only_where_loops_are_compiled_whole(
    monkeypatch, whole
):
    if not whole:
        monkeypatch.setenv("XLA_FLAGS", "")
    p, xs, scales = _args(6)
    batched = jax.jit(jax.vmap(looped_when_batched(_plain), in_axes=(None, 0, 0)))
    text = batched.lower(p, xs, scales).as_text()
    assert ("while" in text) is whole
    assert "while" not in jax.jit(jax.vmap(_plain, in_axes=(None, 0, 0))).lower(
        p, xs, scales
    ).as_text()
    with vectorised_batches():  # as for a FLOP count
        again = jax.jit(jax.vmap(looped_when_batched(_plain), in_axes=(None, 0, 0)))
        assert "while" not in again.lower(p, xs, scales).as_text()


def test_derivatives_are_the_functions_own():
    """`jax.grad` (reverse mode, which a custom batching rule alone lacks) and `jax.jacfwd`
    (a batch of tangents) through the looped function, alone and under `vmap`, against the
    plain function's."""
    p, xs, scales = _args(3)

    def loss(fn):
        return lambda p, x, s: jnp.sum(fn(p, x, s)["y"] ** 2) + fn(p, x, s)["norm"]

    grad_plain = jax.grad(loss(_plain), argnums=(0, 1))(p, xs[0], scales[0])
    grad_looped = jax.jit(jax.grad(loss(_looped), argnums=(0, 1)))(p, xs[0], scales[0])
    _assert_close(grad_looped, grad_plain, ulps=32)
    batched_grad = jax.jit(jax.vmap(jax.grad(loss(_looped), argnums=1), in_axes=(None, 0, 0)))
    for i in range(3):
        _assert_close(
            batched_grad(p, xs, scales)[i], jax.grad(loss(_plain), 1)(p, xs[i], scales[i]), 32
        )
    jac_plain = jax.jacfwd(lambda x: _plain(p, x, scales[1])["y"])(xs[1])
    jac_looped = jax.jit(jax.jacfwd(lambda x: _looped(p, x, scales[1])["y"]))(xs[1])
    _assert_close(jac_looped, jac_plain, ulps=32)


def test_learned_observer_runs_in_a_batch_equal_each_run_alone():
    """Three Scenario-B runs with the case study's learned MD observer, past its 1 s
    warm-up, noise drawn per run: one `vmap` of 3, whose field runs one run at a time
    (the networks' layers batched), against each run alone. The same arithmetic compiled
    into two programs through a contracting observer: equal to rounding (bound 1e-11 of
    each array's scale, as for loops compiled whole in tests/test_loop_kernels.py)."""
    run = jax.jit(learned_observer_run())
    keys = jax.random.split(jax.random.key(7), 3)
    batch = jax.jit(jax.vmap(run))(keys)
    for i in range(3):
        alone = run(keys[i])
        leaves = jax.tree.leaves((alone.x, alone.observer))
        assert len(leaves) > 3  # the plant's states and the observer's arrays
        for b, a in zip(jax.tree.leaves((batch.x, batch.observer)), leaves, strict=True):
            a = np.asarray(a)
            np.testing.assert_allclose(b[i], a, rtol=0, atol=1e-11 * np.abs(a).max())
