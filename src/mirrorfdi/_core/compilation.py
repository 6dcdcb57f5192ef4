"""How a mirrorfdi process sets up JAX: float64, loops compiled whole on the CPU, and what it
keeps on disk between processes (the command line, and every worker process of a campaign):
XLA's compilations and the solved contraction designs."""

import os
import shlex
import warnings
from pathlib import Path

#: Where this process keeps solved contraction designs (`design_cache_dir`): set by
#: `configure_process`, None (nothing kept) in a process that did not call it.
_DESIGNS: Path | None = None


def compilation_cache_dir() -> Path:
    """Where compiled programs are kept: ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX's own
    variable), else ``$XDG_CACHE_HOME/mirrorfdi/jax`` (``~/.cache`` by default). A command
    compiles its programs once per machine and version; later processes load them (a fresh
    `mirrorfdi diagnose` spends most of its time compiling otherwise). Removing the folder is
    always safe."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    return _user_cache() / "jax"


def _user_cache() -> Path:
    """``$XDG_CACHE_HOME/mirrorfdi`` (``~/.cache/mirrorfdi`` by default)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mirrorfdi"


def design_cache_dir() -> Path | None:
    """Where solved contraction LMIs are kept (`design_observer_gain`'s ``cache``):
    ``$MIRRORFDI_DESIGN_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/mirrorfdi/designs``, in a
    process set up by `configure_process`; None otherwise (a library user's process keeps
    nothing on disk unless it asks). An entry is keyed by the whole problem, the Jacobians
    at every sample included, so it is reused only for the same LMI; removing the folder is
    always safe."""
    return _DESIGNS


def _designs_dir() -> Path:
    if os.environ.get("MIRRORFDI_DESIGN_CACHE_DIR"):
        return Path(os.environ["MIRRORFDI_DESIGN_CACHE_DIR"])
    return _user_cache() / "designs"


#: XLA's CPU option: a ``while`` loop whose body accesses fewer bytes than this is compiled
#: into one function (`enable_single_kernel_loops`).
LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"

#: The threshold `enable_single_kernel_loops` sets: every loop of a closed-loop simulation or an
#: observer, for one run or a batch of 256, is below it (XLA's default is 1024 bytes).
LOOP_BYTES = 1_000_000_000


def enable_single_kernel_loops() -> bool:
    """Compile each ``lax.scan`` / ``while_loop`` of this process into one kernel on the CPU.

    XLA's CPU runtime executes a program kernel by kernel ("thunks"), paying a fixed dispatch
    cost for each. One RK4 step of the learned observer is about 240 kernels of a few hundred
    FLOPs each, so a single run spent most of its time in dispatch. A loop whose body
    accesses fewer bytes than XLA's option ``xla_cpu_small_while_loop_byte_threshold``
    (`LOOP_OPTION`; 1024 by default) is instead compiled into one function that runs every
    iteration without returning to the runtime. This sets it to `LOOP_BYTES` in
    ``XLA_FLAGS``. A loop that holds a library kernel stays kernel by kernel whatever the
    option: LAPACK's factorisations (the UKF's; the EKF writes its small ones out,
    `mirrorfdi.observers.AugmentedEKF`), and the YNNPACK products XLA gives a batch of the
    observer (already of 2 runs: its layers become matrix products).

    Measured on Scenario B's closed loop with the learned MD observer (docs/benchmarks.md):
    one run 2.4 to 4.3 times as fast, its batches unchanged, the first compilation of that
    program 2.4 s -> 4.0 s, results equal to within 5e-13 of their scale (the code is
    generated differently, not computed differently). A batch with no library kernel in it
    is compiled whole too and runs on one core: the plain closed loop's batch of 64 lost a
    fifth.

    XLA reads its flags once, when JAX's CPU backend starts (the first array or
    computation). Call this at start-up, before that; `configure_process` does. A value the
    user already set for the option in ``XLA_FLAGS`` is kept, whatever it is.

    **Returns:** whether ``XLA_FLAGS`` sets the option (to `LOOP_BYTES` by this call, or to
    the user's value): False, with a warning, when the backend had already started without
    it, so that setting it now would change nothing.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if LOOP_OPTION in backend_options(flags):
        return True
    if _backend_started():
        warnings.warn(
            "mirrorfdi.enable_single_kernel_loops() was called after JAX's backend started, "
            "so XLA's loops stay kernel by kernel in this process: call it at start-up, before "
            "the first JAX array or computation.",
            RuntimeWarning,
            stacklevel=2,
        )
        return False
    os.environ["XLA_FLAGS"] = with_loop_option(flags, LOOP_BYTES)
    return True


def loops_compiled_whole() -> bool:
    """Whether this process's ``XLA_FLAGS`` set `LOOP_OPTION` to `LOOP_BYTES` or more, so
    that XLA compiles every loop without a library kernel in it into one function
    (`enable_single_kernel_loops`; a lower value the user set is theirs, and may leave a
    loop kernel by kernel)."""
    value = backend_options(os.environ.get("XLA_FLAGS", "")).get(LOOP_OPTION, "")
    try:
        return int(float(value or 0)) >= LOOP_BYTES
    except (ValueError, OverflowError):
        return False


def _backend_started() -> bool:
    try:  # not public API: where a JAX release lacks it, assume the backend has not started
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:
        return False
    return backends_are_initialized()


_EXTRA = "--xla_backend_extra_options="


def backend_options(flags: str) -> dict[str, str]:
    """The ``key=value`` entries of every ``--xla_backend_extra_options`` in ``XLA_FLAGS``
    text ``flags`` (XLA merges repeated ones; quotes around a value are dropped)."""
    try:
        tokens = shlex.split(flags)
    except ValueError:  # an unbalanced quote: XLA will say so; read it word by word here
        tokens = flags.split()
    options = {}
    for token in tokens:
        if token.startswith(_EXTRA):
            for entry in token.removeprefix(_EXTRA).split(","):
                key, _, value = entry.partition("=")
                if key.strip():
                    options[key.strip()] = value
    return options


def with_loop_option(flags: str, threshold: int) -> str:
    """``XLA_FLAGS`` text ``flags``, left as written, with ``--xla_backend_extra_options=``
    `LOOP_OPTION` ``=threshold`` appended (XLA adds a repeated option's entries to the
    others)."""
    return " ".join(part for part in (flags.strip(), f"{_EXTRA}{LOOP_OPTION}={threshold}") if part)


def configure_process() -> None:
    """float64 on, loops compiled whole (`enable_single_kernel_loops`), the on-disk
    compilation cache and the design cache, for the rest of this process. Call it first,
    before any JAX array exists."""
    global _DESIGNS
    import jax

    from .precision import enable_x64

    enable_x64()
    enable_single_kernel_loops()
    jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
    # small programs too: a command is dozens of them, each compiled in 0.05 to 1 s
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    _DESIGNS = _designs_dir()
