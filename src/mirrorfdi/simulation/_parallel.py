r"""`jax.vmap` over a batch of runs, with the batch cut into chunks that run on every core.

A `vmap`-ped closed loop is one program over the whole batch, and XLA's CPU runtime keeps
it on about one core: a loop it compiles whole (the plain closed loop) runs on one thread,
and one it runs kernel by kernel (an observer's, whose products go to YNNPACK) finds little
to run side by side, each kernel waiting for the one before. Equal chunks of the batch in
threads, one per core, each a `vmap` of its own, use them all: JAX releases the interpreter
lock while a compiled program runs, and every chunk runs the same compiled program, compiled
with `BATCH_OPTIONS`, which leave YNNPACK the batch's matrix products only.
docs/benchmarks.md measures both on the case study's estimators.
"""

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core.cores import usable_cores
from .._core.errors import ShapeError

#: XLA's options for the programs `parallel_vmap` compiles, unless it is given others. XLA's
#: CPU backend hands a batch's matrix products to the YNNPACK library, and by default its
#: fused sums of products (reductions) too, each a kernel of its own; with these, YNNPACK
#: gets the matrix products alone, one by one, and the sums stay in XLA's own fused kernels.
#: Measured on the case study's learned observer, a batch of 256 in 2 chunks: 1.2 to 1.7
#: times as fast as with XLA's defaults, until its field apart from the networks ran one run
#: at a time (`mirrorfdi._core.batching`), since when the two are within 1 %; the EKF 2 to
#: 16 % faster, the UKF within the noise (docs/benchmarks.md). A jaxlib that lacks the
#: option compiles with its own defaults.
BATCH_OPTIONS: dict[str, str] = {
    "xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"
}


def parallel_vmap(
    fn: Callable,
    *,
    workers: int | None = None,
    chunk: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    compiler_options: dict[str, str | bool] | None = None,
) -> Callable:
    r"""``fn`` mapped over the leading axis of every array in its arguments, as
    ``eqx.filter_vmap(fn)`` (compiled), with the batch's chunks run in ``workers`` threads.

    The batch of $n$ runs is cut into chunks of ``chunk`` runs, by default
    $\lceil n / w\rceil$ for $w$ = ``workers`` (the cores this process may use: one chunk
    per core). The last chunk is padded with copies of the batch's last run, so every chunk
    has one shape and one compiled program, and the padding is dropped from the result; a
    fixed ``chunk`` keeps that one program for batches of any size. Each run's result is
    the one ``jax.vmap`` gives it up to rounding: compiled for the chunk's size, the same
    arithmetic may take a run through other vector lanes (or YNNPACK's products through
    other blocks), which can move its last bits.

    Arguments are pytrees whose array leaves all carry the batch as their first axis; other
    leaves are static, as in ``eqx.filter_vmap`` (close over arrays shared by every run).
    The result has the runs on its leading axis. ``progress(done, total)`` (runs) is called
    in the calling thread as the chunks complete, in order.

    ``compiler_options`` are XLA's options for the compiled program, as in
    ``jax.stages.Lowered.compile``: `BATCH_OPTIONS` by default, ``{}`` for XLA's own
    defaults.

    Raises `ShapeError` when the arguments hold no batched array or disagree on the batch
    size, ``ValueError`` for a ``workers`` or ``chunk`` that is not a positive int.
    """
    for name, value in (("workers", workers), ("chunk", chunk)):
        if value is not None and (
            not isinstance(value, int) or isinstance(value, bool) or value < 1
        ):
            raise ValueError(f"{name} must be a positive int or None, got {value!r}.")
    mapped = eqx.filter_jit(eqx.filter_vmap(fn))
    programs = {}  # chunk signature -> compiled program

    def program(first):
        signature = _signature(first)
        if signature in programs:
            return programs[signature]
        compiled = _compile(mapped.lower(*first), compiler_options)
        if signature is not None:
            programs[signature] = compiled
        return compiled

    def run(*args, **kwargs):
        if kwargs:
            raise TypeError(
                f"parallel_vmap takes the batch's arguments by position (each with the runs "
                f"on its first axis); got keywords {', '.join(sorted(kwargs))}."
            )
        n = _batch_size(args)
        threads = workers or usable_cores()
        index = chunk_indices(n, threads if chunk is None else None, chunk)
        if len(index) == 1 and index[0].size == n:
            out = program(args)(*args)
            if progress is not None:
                jax.block_until_ready(out)
                progress(n, n)
            return out

        def chosen(rows):
            return jax.tree.map(lambda a: a[rows] if eqx.is_array(a) else a, args)

        first = chosen(index[0])
        # compiled here, before the threads start: each would otherwise compile it
        compiled = program(first)

        def part(i):
            return jax.block_until_ready(compiled(*(first if i == 0 else chosen(index[i]))))

        outs = []
        with ThreadPoolExecutor(min(threads, len(index))) as pool:
            for rows, out in zip(index, pool.map(part, range(len(index)))):
                outs.append(out)
                if progress is not None:
                    progress(min(n, int(rows[-1]) + 1), n)
        return jax.tree.map(
            lambda *xs: jnp.concatenate(xs)[:n] if eqx.is_array(xs[0]) else xs[0], *outs
        )

    return run


def _compile(lowered, options):
    """``lowered`` compiled with XLA's ``options`` (`BATCH_OPTIONS` for None), or with XLA's
    defaults where this jaxlib does not know the default options."""
    if options is not None:
        return lowered.compile(options)
    try:
        return lowered.compile(BATCH_OPTIONS)
    except jax.errors.JaxRuntimeError as error:
        if "compile option" not in str(error) and "enum value" not in str(error):
            raise
        return lowered.compile()


def chunk_indices(n: int, workers: int | None, chunk: int | None = None) -> list[np.ndarray]:
    """The runs of each chunk of a batch of ``n``: consecutive, all of one size (``chunk``,
    or the smallest that cuts the batch into at most ``workers`` chunks), the last padded
    with run ``n - 1``."""
    size = chunk if chunk is not None else -(-n // min(workers, n))
    count = -(-n // size)
    rows = np.minimum(np.arange(count * size), n - 1)
    return list(rows.reshape(count, size))


def _signature(args):
    """What makes a compiled program for ``args``: their tree, shapes, dtypes and static
    leaves; None when a static leaf cannot be hashed."""
    leaves, tree = jax.tree.flatten(args)
    key = (tree, tuple((a.shape, a.dtype) if eqx.is_array(a) else a for a in leaves))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _batch_size(args) -> int:
    """The leading size shared by every array leaf of ``args``."""
    shapes = [np.shape(a) for a in jax.tree.leaves(args) if eqx.is_array(a)]
    if not shapes:
        raise ShapeError(
            "parallel_vmap needs at least one array argument with the runs on its first "
            "axis; got none."
        )
    if any(len(s) == 0 for s in shapes):
        raise ShapeError(
            "every array argument of parallel_vmap needs the runs on its first axis; got a "
            "0-d array (close over arrays that every run shares)."
        )
    sizes = sorted({s[0] for s in shapes})
    if len(sizes) != 1:
        raise ShapeError(
            f"every array argument of parallel_vmap needs the same number of runs on its "
            f"first axis; got {', '.join(map(str, sizes))}."
        )
    if sizes[0] == 0:
        raise ShapeError("parallel_vmap got a batch of 0 runs; it needs at least one.")
    return sizes[0]
