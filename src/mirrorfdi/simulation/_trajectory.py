"""The typed result of a simulation."""

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from .._core.errors import DivergenceError

#: Arrays written to ``trajectory.npz``, with their meaning and units (case study: SI).
TRAJECTORY_ARRAYS = {
    "t": "sample times t_k (s), shape (N,)",
    "x": "true state x(t_k), shape (N, n_states)",
    "y": "measured output y_k = h(x_k) + E fs(t_k) + noise, shape (N, n_outputs)",
    "u_cmd": "commanded input u_k = controller(t_k, y_k), shape (N, n_inputs)",
    "u_applied": "input the actuators deliver over [t_k, t_k + dt), shape (N, n_inputs)",
    "eta": "true actuator effectiveness eta(t_k), shape (N, n_actuator_faults)",
    "fa": "true actuator fault signal (eta - 1) u + bias, shape (N, n_actuator_faults)",
    "fs": "true sensor fault signal fs(t_k), shape (N, n_sensor_faults)",
}


class Trajectory(eqx.Module):
    """Samples of one closed-loop run at ``t_k = t0 + k dt`` (every ``save_every`` steps).

    Fields are the `TRAJECTORY_ARRAYS`, plus ``observer`` (the observer state at each
    sample, or ``None``) and ``diverged_step``: the first integration step at which the
    state became non-finite or exceeded the blow-up threshold, or -1 if it never did. A batch
    from `vmap` has a leading run axis on every field.
    """

    t: Float[Array, "*batch N"]
    x: Float[Array, "*batch N n_states"]
    y: Float[Array, "*batch N n_outputs"]
    u_cmd: Float[Array, "*batch N n_inputs"]
    u_applied: Float[Array, "*batch N n_inputs"]
    eta: Float[Array, "*batch N n_actuator_faults"]
    fa: Float[Array, "*batch N n_actuator_faults"]
    fs: Float[Array, "*batch N n_sensor_faults"]
    observer: PyTree[Array] | None
    diverged_step: Int[Array, "*batch"]
    dt: Float[Array, "*batch"]

    @property
    def ok(self):
        """True for each run that stayed finite and bounded."""
        return self.diverged_step < 0

    def raise_if_diverged(self) -> "Trajectory":
        """Return ``self``, or raise `DivergenceError` saying which runs diverged and when."""
        steps = np.atleast_1d(np.asarray(self.diverged_step))
        bad = np.flatnonzero(steps >= 0)
        if bad.size:
            t0 = np.atleast_2d(np.asarray(self.t))[:, 0]
            dt = np.atleast_1d(np.asarray(self.dt))
            when = ", ".join(
                f"run {i} at t = {t0[i] + steps[i] * dt[i]:.6g} s (step {steps[i]})"
                for i in bad[:5]
            )
            more = f" and {bad.size - 5} more" if bad.size > 5 else ""
            raise DivergenceError(
                f"the simulation diverged (non-finite or beyond the blow-up threshold): "
                f"{when}{more}. Check the model, the gains and the step size."
            )
        return self

    def arrays(self) -> dict[str, np.ndarray]:
        """The `TRAJECTORY_ARRAYS` as NumPy arrays, ready for ``np.savez``."""
        return {name: np.asarray(getattr(self, name)) for name in TRAJECTORY_ARRAYS}

    def __getitem__(self, run: int) -> "Trajectory":
        """Run ``run`` of a batch."""
        return jax.tree.map(lambda a: a[run], self)
