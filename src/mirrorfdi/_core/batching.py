r"""Functions that a batch runs one run at a time, in a loop compiled whole.

`vmap` turns a function of one run into one of the whole batch, operation by operation, and
the CPU backend runs such a batched program kernel by kernel as soon as one of its loops holds
a library kernel: the observer's batches hand their network layers to YNNPACK as matrix
products over all runs, which pays, and every other operation of the vector field becomes
a small fused kernel over the batch, each paying the runtime's dispatch and a round trip
through memory. Those operations are cheaper one run at a time, all of them in one
function: one run compiled whole runs them from registers and cache. The case study's
learned observer (its field apart from the networks) gained a fifth in batches of 256, its
primal law 1.3 to 1.6 times; the Kalman filters' Jacobians and sigma points, looped the same way, lost
5 to 10 %, and stay vectorised (docs/benchmarks.md).

`looped_when_batched(fn)` is ``fn`` itself, except under `vmap`: there the batch runs
through ``fn`` one run at a time in a `jax.lax.map`, a loop that XLA compiles into one
function when this process compiles loops whole (`loops_compiled_whole`; the command line's
setting, `mirrorfdi.enable_single_kernel_loops`). In a process that does not, a loop over
the runs would be run kernel by kernel, so the batch is `vmap`-ped as usual, and so it is
within `vectorised_batches()` (XLA's cost analysis counts a loop's body once, so a FLOP
count of a batch needs the vectorised program). Derivatives are those of ``fn`` (a custom
JVP: a custom batching rule alone has no reverse mode), and a batch of derivatives
(`jax.jacfwd`) is `vmap`-ped.
"""

from collections.abc import Callable
from contextlib import contextmanager
from contextvars import ContextVar

import equinox as eqx
import jax
from jax.custom_batching import custom_vmap

from .compilation import loops_compiled_whole

_VECTORISED = ContextVar("vectorised_batches", default=False)


@contextmanager
def vectorised_batches():
    """Within this context (in this thread), what is traced batches `looped_when_batched`
    functions as `vmap` does, operation by operation."""
    token = _VECTORISED.set(True)
    try:
        yield
    finally:
        _VECTORISED.reset(token)


def with_batch_rule(fn: Callable, rule: Callable, derivative_of: Callable) -> Callable:
    """``fn`` (of arrays), batched under `vmap` by ``rule(in_batched, *args)`` (which
    returns the batch's results and which of them are batched, as
    `jax.custom_batching.custom_vmap`'s rule does, less the axis size), with the derivatives
    of ``derivative_of`` (the same mathematics): a custom batching rule alone has no reverse
    mode, so `jax.grad` goes through a custom JVP."""
    batched_by_rule = custom_vmap(fn)
    batched_by_rule.def_vmap(lambda _size, in_batched, *args: rule(in_batched, *args))
    with_derivative = jax.custom_jvp(lambda *args: batched_by_rule(*args))

    @with_derivative.defjvp
    def _derivative(primals, tangents):
        return batched_by_rule(*primals), jax.jvp(derivative_of, primals, tangents)[1]

    return with_derivative


def looped_when_batched(fn: Callable) -> Callable:
    """``fn``, batched under `vmap` by a loop over the runs (module docstring).

    ``fn``'s arguments are pytrees; their array leaves are what `vmap` may batch, the other
    leaves are static. Its results are a pytree of arrays. Everything a batch may vary must
    come in through the arguments: a closure over a batched value is an error of JAX's
    batching rule (the loop could not give each run its own). Each run's result is the one
    ``fn`` gives it alone, up to rounding (compiled once for the loop's body, the same
    arithmetic may be generated differently than in the vectorised batch)."""

    def wrapped(*args):
        dynamic, static = eqx.partition(args, eqx.is_array)
        leaves, treedef = jax.tree.flatten(dynamic)

        def flat(*leaves):
            return fn(*eqx.combine(jax.tree.unflatten(treedef, list(leaves)), static))

        def rule(in_batched, *leaves):
            if not any(in_batched):
                out = flat(*leaves)
                return out, jax.tree.map(lambda _: False, out)
            if _VECTORISED.get() or not loops_compiled_whole():
                axes = tuple(0 if b else None for b in in_batched)
                out = jax.vmap(flat, in_axes=axes)(*leaves)
                return out, jax.tree.map(lambda _: True, out)
            where = [i for i, b in enumerate(in_batched) if b]

            def one_run(run_leaves):
                full = list(leaves)
                for i, leaf in zip(where, run_leaves, strict=True):
                    full[i] = leaf
                return flat(*full)

            out = jax.lax.map(one_run, [leaves[i] for i in where])
            return out, jax.tree.map(lambda _: True, out)

        return with_batch_rule(flat, rule, flat)(*leaves)

    return wrapped
