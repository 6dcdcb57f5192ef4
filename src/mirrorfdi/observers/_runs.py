r"""An observer's estimates along a run: co-simulated, or offline on recorded telemetry.

Offline, the observer sees telemetry $(t_k, u_k, y_k)$ at a fixed rate $1/\Delta$ and
integrates its ODE over $[t_k, t_{k+1})$ in ``substeps`` RK4 steps of $\Delta/$``substeps``
with $u_k$ and $y_k$ held: the sampled-data convention of the simulator, so that on the
simulator's own samples with ``substeps=1`` both ways give the same estimates.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float

from .._core.errors import ConfigurationError, ShapeError
from .._core.numerics import device_array
from .._core.precision import require_x64
from ..simulation import Trajectory
from ..systems import AbstractControlAffineSystem, validate_system
from ._adaptive import AdaptiveObserver, ObserverState
from ._telemetry import check_fixed_rate

#: Arrays of ``estimates.npz``, with their meaning.
ESTIMATE_ARRAYS = {
    "t": "sample times t_k (s), shape (N,)",
    "x_hat": "state estimate at t_k, before the sample is used, shape (N, n_states)",
    "fa_hat": "actuator fault estimate Wa^T phi_a(x_hat, u_k), shape (N, n_actuator_faults)",
    "fs_hat": "sensor fault estimate Ws^T phi_s(x_hat, u_k), shape (N, n_sensor_faults)",
    "r": "output residual y_k - h(x_hat) - E fs_hat, shape (N, n_outputs)",
    "missing": "True where the telemetry row was missing and the last one was held, shape (N,)",
}


class ObserverRun(eqx.Module):
    """The observer at each sample $t_k$: its state (before $y_k$ is used), the fault
    estimates and the residual it forms from $(u_k, y_k)$, the input ``u`` it used, and
    which rows were missing (held from the last complete one)."""

    t: Float[Array, " N"]
    state: ObserverState
    fa_hat: Float[Array, "N n_actuator_faults"]
    fs_hat: Float[Array, "N n_sensor_faults"]
    r: Float[Array, "N n_outputs"]
    u: Float[Array, "N n_inputs"]
    missing: Bool[Array, " N"]

    @property
    def x_hat(self) -> Float[Array, "N n_states"]:
        return self.state.x_hat

    def arrays(self) -> dict[str, np.ndarray]:
        """The `ESTIMATE_ARRAYS` as NumPy arrays."""
        return {
            "t": np.asarray(self.t),
            "x_hat": np.asarray(self.x_hat),
            "fa_hat": np.asarray(self.fa_hat),
            "fs_hat": np.asarray(self.fs_hat),
            "r": np.asarray(self.r),
            "missing": np.asarray(self.missing),
        }

    def raise_if_diverged(self, blowup: float = 1e6) -> "ObserverRun":
        """Return ``self``, or raise `DivergenceError` at the first sample where the state
        estimate or a weight is non-finite or exceeds ``blowup``."""
        from .._core.errors import DivergenceError

        # an observer state may name the part that is an estimate (not, say, a time stamp)
        state = getattr(self.state, "monitored", self.state)
        leaves = [np.asarray(a).reshape(len(self.t), -1) for a in jax.tree.leaves(state)]
        values = np.concatenate(leaves, axis=1)
        bad = ~np.isfinite(values).all(1) | (np.abs(np.nan_to_num(values)) > blowup).any(1)
        if bad.any():
            k = int(np.argmax(bad))
            raise DivergenceError(
                f"the observer diverged at t = {float(self.t[k]):.6g} s (sample {k}): its "
                f"state or weights became non-finite or exceeded {blowup:g}."
            )
        return self


@eqx.filter_jit  # one program, not each operation dispatched over the N samples
def _along(system, observer, t, state, y, u, missing) -> ObserverRun:
    def one(s, y_k, u_k):
        fa_hat, fs_hat = observer.estimates(system, s, u_k)
        return fa_hat, fs_hat, y_k - system.output(s.x_hat, fs_hat)

    fa_hat, fs_hat, r = jax.vmap(one)(state, y, u)
    return ObserverRun(t=t, state=state, fa_hat=fa_hat, fs_hat=fs_hat, r=r, u=u, missing=missing)


def from_trajectory(
    system: AbstractControlAffineSystem, observer: AdaptiveObserver, trajectory: Trajectory
) -> ObserverRun:
    """The estimates of an observer co-simulated by `simulate` (``observer=`` there)."""
    if trajectory.observer is None:
        raise ConfigurationError("the trajectory was simulated without an observer.")
    if jnp.ndim(trajectory.t) != 1:
        raise ShapeError(f"expected one run (t of shape (N,)), got {jnp.shape(trajectory.t)}.")
    missing = jnp.zeros(trajectory.t.shape, dtype=bool)
    return _along(
        system, observer, trajectory.t, trajectory.observer, trajectory.y, trajectory.u_cmd, missing
    )


def _check_telemetry(system, t, y, u, substeps):
    t, y, u = (np.asarray(a, dtype=float) for a in (t, y, u))
    n = t.shape[0] if t.ndim == 1 else None
    if t.ndim != 1 or n < 2:
        raise ShapeError(f"telemetry t must have shape (N,) with N >= 2, got {t.shape}.")
    for name, a, width in (("y", y, system.n_outputs), ("u", u, system.n_inputs)):
        if a.shape != (n, width):
            raise ShapeError(f"telemetry {name} must have shape ({n}, {width}), got {a.shape}.")
    if not np.isfinite(t).all():
        k = int(np.argmin(np.isfinite(t)))
        raise ValueError(f"telemetry t must be finite: t[{k}] = {t[k]}.")
    if not (t[-1] - t[0]) > 0:
        raise ValueError("telemetry t must increase.")
    delta = check_fixed_rate(t, "telemetry")
    missing = ~(np.isfinite(y).all(1) & np.isfinite(u).all(1))
    if missing[0]:
        raise ValueError("the first telemetry row (t[0]) has NaN in y or u: nothing to hold.")
    if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
        raise ValueError(f"substeps must be a positive int, got {substeps!r}.")
    return t, y, u, missing, delta


def observe_telemetry(
    system: AbstractControlAffineSystem,
    observer: AdaptiveObserver,
    t: Float[Array, " N"],
    y: Float[Array, "N n_outputs"],
    u: Float[Array, "N n_inputs"],
    *,
    substeps: int = 1,
) -> ObserverRun:
    r"""Run ``observer`` offline on telemetry at a fixed sample rate.

    ``t`` (s) must be evenly spaced (rejected otherwise, naming the first bad interval);
    ``u`` is the commanded input the observer's model expects (for the case study the
    wheel-torque command). A row with NaN in ``y`` or ``u`` is a missing sample: the last
    complete row is held over it and the row is flagged in `ObserverRun.missing`.
    """
    require_x64("mirrorfdi.observers.observe_telemetry")
    validate_system(system)
    t, y, u, missing, delta = _check_telemetry(system, t, y, u, substeps)
    y_held, u_held = _hold_last(y, missing), _hold_last(u, missing)
    t, y_held, u_held = device_array(t), device_array(y_held), device_array(u_held)
    state = _offline(
        system, observer, t, y_held, u_held, jnp.asarray(delta / substeps), substeps
    )
    return _along(system, observer, t, state, y_held, u_held, device_array(missing))


def _hold_last(a: np.ndarray, missing: np.ndarray) -> np.ndarray:
    index = np.where(missing, 0, np.arange(len(a)))
    return a[np.maximum.accumulate(index)]


@eqx.filter_jit
def _offline(system, observer, t, y, u, h, substeps):
    def sample(state, inputs):
        t_k, y_k, u_k = inputs

        def sub(i, s):
            return observer.step(system, s, t_k + i * h, y_k, u_k, h)

        return lax.fori_loop(0, substeps, sub, state), state

    _, states = lax.scan(sample, observer.init(system, t[0]), (t, y, u))
    return states
