r"""Contraction-based design of a constant observer gain (paper Assumption contraction).

Find constant $M \succeq I$ and $L$ with, at every sampled $(x, u)$,

$$A^T M + M A - C^T Y^T - Y C + 2\lambda M \preceq 0,\qquad Y = M L,$$

$A = \partial (f + g u)/\partial x$, $C = \partial h/\partial x$: an LMI in $(M, Y)$ for a given
rate $\lambda$ (1/s), solved with cvxpy (Clarabel, or SCS). Among the feasible $(M, Y)$ the
design minimises $\|Y\|_2$ with $M \preceq$ ``max_metric`` $I$, so the gain is no larger than
the rate needs. `contraction_rates` verifies a design along any trajectory.

A solve takes seconds (cvxpy's compilation of the N LMIs and the interior-point method), so
`design_observer_gain` can keep its solutions in a folder (``cache``), keyed by the whole
problem; `save_design` and `load_design` write and read one design.
"""

import dataclasses
import hashlib
import os
import threading
import zipfile
from pathlib import Path

import jax
import numpy as np

from .._core.errors import ConfigurationError
from .._core.numerics import float_array
from ..systems import AbstractControlAffineSystem, validate_system


@dataclasses.dataclass(frozen=True)
class ContractionDesign:
    """``gain`` L (n, p), ``metric`` M (n, n), the requested ``rate`` (1/s), the smallest
    rate achieved at the design samples, and the solver's status."""

    gain: np.ndarray
    metric: np.ndarray
    rate: float
    achieved_rate: float
    status: str


def _jacobians(system, xs, us):
    fa0 = float_array(np.zeros(system.n_actuator_faults))

    def one(x, u):
        a = jax.jacfwd(lambda x_: system.dynamics(x_, u, fa0))(x)
        c = jax.jacfwd(system.h)(x)
        return a, c

    a, c = jax.jit(jax.vmap(one))(float_array(xs), float_array(us))
    return np.asarray(a), np.asarray(c)


def contraction_rates(system: AbstractControlAffineSystem, metric, gain, xs, us) -> np.ndarray:
    r"""The contraction rate of the error dynamics at each sample (1/s): the largest
    $\lambda$ with $(A - LC)^T M + M(A - LC) + 2\lambda M \preceq 0$, i.e.
    $-\tfrac12 \lambda_{\max}(M^{-1/2}[(A-LC)^T M + M(A-LC)]M^{-1/2})$. Negative means
    expansion at that sample."""
    a, c = _jacobians(system, xs, us)
    m = np.asarray(metric, float)
    w, v = np.linalg.eigh(m)
    m_inv_half = v @ np.diag(w**-0.5) @ v.T
    rates = []
    for ak, ck in zip(a, c):
        closed = ak - np.asarray(gain) @ ck
        sym = closed.T @ m + m @ closed
        rates.append(-0.5 * np.linalg.eigvalsh(m_inv_half @ sym @ m_inv_half).max())
    return np.asarray(rates)


def save_design(design: ContractionDesign, path: Path) -> None:
    """Write ``design`` to the ``.npz`` file ``path`` (atomically: a reader never sees half
    a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # a name of this process's own: campaign workers may solve the same problem at once
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with open(tmp, "wb") as handle:
        np.savez(
            handle,
            gain=design.gain,
            metric=design.metric,
            rate=design.rate,
            achieved_rate=design.achieved_rate,
            status=design.status,
        )
    tmp.replace(path)


def load_design(path: Path) -> ContractionDesign:
    """The design `save_design` wrote to ``path``, the same floats bit for bit."""
    with np.load(Path(path)) as data:
        return ContractionDesign(
            gain=np.array(data["gain"]),
            metric=np.array(data["metric"]),
            rate=float(data["rate"]),
            achieved_rate=float(data["achieved_rate"]),
            status=str(data["status"]),
        )


def _problem_key(a, c, rate, max_metric, solver) -> str:
    """A digest of everything the LMI's solution depends on: the Jacobians at every sample,
    the rate, the metric's bound, the solver and the versions of cvxpy and the solver."""
    from importlib import metadata

    digest = hashlib.sha256()
    for name in ("cvxpy", solver.lower()):
        try:
            digest.update(f"{name}={metadata.version(name)};".encode())
        except metadata.PackageNotFoundError:
            digest.update(f"{name}=?;".encode())
    digest.update(f"{float(rate)!r};{float(max_metric)!r};{solver};{a.shape};{c.shape}".encode())
    digest.update(np.ascontiguousarray(a, dtype=float).tobytes())
    digest.update(np.ascontiguousarray(c, dtype=float).tobytes())
    return digest.hexdigest()[:32]


def design_observer_gain(
    system: AbstractControlAffineSystem,
    xs,
    us,
    *,
    rate: float,
    max_metric: float = 1e4,
    solver: str = "CLARABEL",
    cache: Path | None = None,
) -> ContractionDesign:
    """Solve the LMI at the sampled states ``xs`` (N, n) and inputs ``us`` (N, m).

    ``cache``: a folder where solutions are kept, keyed by the problem (the Jacobians at
    every sample, ``rate``, ``max_metric``, ``solver`` and the solver's version): the same
    problem is then read back, not solved again; an unreadable entry is solved again.

    Raises `ConfigurationError` when no constant (M, L) achieves ``rate`` at every sample
    (e.g. an unstable mode the outputs do not see), naming the solver's status.
    """
    validate_system(system)
    if rate < 0:
        raise ValueError(f"rate must be >= 0 (1/s), got {rate}.")
    a, c = _jacobians(system, xs, us)
    path = None
    if cache is not None:
        path = Path(cache) / f"design-{_problem_key(a, c, rate, max_metric, solver)}.npz"
        try:
            return load_design(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # absent, or not a whole design: solved again
    design = _solve(system, a, c, xs, us, rate, max_metric, solver)
    if path is not None:
        save_design(design, path)
    return design


def _solve(system, a, c, xs, us, rate, max_metric, solver) -> ContractionDesign:
    import cvxpy as cp

    n, p = system.n_states, system.n_outputs
    m = cp.Variable((n, n), symmetric=True)
    y = cp.Variable((n, p))
    t = cp.Variable()
    constraints = [m >> np.eye(n), m << max_metric * np.eye(n)]
    for ak, ck in zip(a, c):
        lmi = ak.T @ m + m @ ak - ck.T @ y.T - y @ ck + 2 * rate * m
        constraints.append(0.5 * (lmi + lmi.T) << 0)
    constraints.append(cp.bmat([[t * np.eye(p), y.T], [y, np.eye(n)]]) >> 0)
    problem = cp.Problem(cp.Minimize(t), constraints)
    try:
        problem.solve(solver=solver)
    except cp.error.SolverError as err:
        raise ConfigurationError(f"the LMI solver {solver} failed: {err}") from err
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise ConfigurationError(
            f"no constant metric M (I <= M <= {max_metric:g} I) and gain L give contraction rate "
            f"{rate:g} 1/s at all {len(a)} samples (solver status: {problem.status}). Lower the "
            "rate, raise max_metric, or check that the outputs see every unstable mode."
        )
    metric = np.asarray(m.value)
    gain = np.linalg.solve(metric, np.asarray(y.value))
    achieved = float(contraction_rates(system, metric, gain, xs, us).min())
    return ContractionDesign(
        gain=gain, metric=metric, rate=rate, achieved_rate=achieved, status=problem.status
    )
