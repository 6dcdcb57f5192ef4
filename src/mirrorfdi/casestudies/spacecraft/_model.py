r"""The spacecraft: a rigid body with four reaction wheels in a pyramid.

State $x = (\theta, \dot\theta)$ with $\theta$ = (roll, pitch, yaw), 3-2-1 Euler angles (rad);
body rates $\omega = B(\theta)\dot\theta$ (rad/s). $A$ (3 x 4) holds the unit wheel axes
$a_i$, $u_i$ is the torque (N m) wheel $i$ delivers to the body along $+a_i$ (its motor
applies $-u_i$ to the wheel), $J_w$ (kg m$^2$) is a wheel's inertia about its axis and
$\Omega_i$ (rad/s) its spin about $+a_i$ *relative to the body*, what its tachometer reads.

Three variants of one model (`Spacecraft`'s ``wheel_momentum`` and
``measured_wheel_speeds``):

- **no wheel momentum** (default, the paper's model, n = 6, m = 4):
  $I\dot\omega = -\omega \times I\omega + A u$;
- **wheel speeds as states** (n = 10, the plant of a real spacecraft): the total angular
  momentum $H = I_t\omega + J_w A\Omega$ obeys $\dot H = -\omega \times H$ in the body frame
  and each wheel $J_w(a_i^T\dot\omega + \dot\Omega_i) = -u_i$, so
  $$I_s\dot\omega = -\omega \times (I_t\omega + J_w A\Omega) + A u,\qquad
  \dot\Omega = -u / J_w - A^T\dot\omega,$$
  with $I_t$ the spacecraft's inertia with its wheels locked and
  $I_s = I_t - J_w A A^T$ (everything but the wheels' spin about their axes). Without
  external torque $R(\theta)H$ is constant, whatever the wheels do;
- **measured wheel speeds** (n = 6, m = 8, an estimator's model): the same body, with the
  tachometers' $\Omega$ as four known inputs after the four torques, $v = (u, \Omega)$. The
  gyroscopic torque $-\omega \times J_w A\Omega$ is linear in $\Omega$, so the model stays
  control-affine; faults act on the torques only.

``inertia`` is $I_t$ when ``wheels_in_inertia`` (the default: a mass-properties table of the
assembled spacecraft), else $I_s$ (the body without its wheels' spin inertia). Without
wheel momentum the distinction is not made: $I$ = ``inertia``.
"""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..._core.errors import ConfigurationError
from ..._core.numerics import array_module, device_array, matmul, matvec
from ..._core.types import Input, Output, Scalar, ScalarLike, State
from ...systems import AbstractControlAffineSystem

#: Pyramid default: elevation arcsin(1/sqrt 3) (35.26 deg) gives isotropic torque authority.
DEFAULT_ELEVATION = math.asin(1.0 / math.sqrt(3.0))
AZIMUTHS_DEG = (45.0, 135.0, 225.0, 315.0)
INERTIA_DIAG = (1.0, 1.0, 0.8)  # kg m^2
WHEEL_INERTIA = 0.01  # kg m^2


def wheel_axes(elevation: ScalarLike = DEFAULT_ELEVATION) -> Float[Array, "3 4"]:
    """Unit wheel axes $a_i = (\\cos b \\cos az_i, \\cos b \\sin az_i, \\sin b)$ as columns."""
    xp = array_module(elevation)
    az = np.deg2rad(np.asarray(AZIMUTHS_DEG, dtype=float))
    b = xp.asarray(elevation, dtype=float)
    axes = xp.stack([xp.cos(b) * xp.cos(az), xp.cos(b) * xp.sin(az), xp.sin(b) * xp.ones(4)])
    return device_array(axes)


def euler_rate_matrix(theta: Float[Array, " 3"]) -> Float[Array, "3 3"]:
    r"""$B(\theta)$ with $\omega = B(\theta)\dot\theta$ for 3-2-1 angles (roll, pitch, yaw)."""
    phi, th = theta[0], theta[1]
    sp, cp, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(th), jnp.cos(th)
    zero, one = jnp.zeros_like(phi), jnp.ones_like(phi)
    return jnp.array([[one, zero, -st], [zero, cp, sp * ct], [zero, -sp, cp * ct]])


def _inverse_kinematics(sp, cp, st, ct, v):
    """$B(\\theta)^{-1} v$ on components, from the sines and cosines of roll and pitch
    (singular at pitch $\\pm 90$ deg, like the angles); the one form of the inverse kinematics."""
    tt, sec = st / ct, 1.0 / ct
    return (
        v[0] + sp * tt * v[1] + cp * tt * v[2],
        cp * v[1] - sp * v[2],
        sp * sec * v[1] + cp * sec * v[2],
    )


def _mv(m, v):
    """``m @ v`` for a small array ``m`` and a tuple of scalar components ``v``."""
    return tuple(sum(m[i, j] * v[j] for j in range(len(v))) for i in range(m.shape[0]))


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _body_rates(sp, cp, st, ct, dtheta):
    """$\\omega = B(\\theta)\\dot\\theta$ on components."""
    dphi, dth, dpsi = dtheta
    return (dphi - st * dpsi, cp * dth + sp * ct * dpsi, -sp * dth + cp * ct * dpsi)


def rotation_matrix(theta: Float[Array, " 3"]) -> Float[Array, "3 3"]:
    r"""Body-to-inertial rotation $R = R_z(\psi) R_y(\vartheta) R_x(\varphi)$ (3-2-1)."""
    phi, th, psi = theta[0], theta[1], theta[2]
    c, s = jnp.cos, jnp.sin
    rx = jnp.array([[1.0, 0.0, 0.0], [0.0, c(phi), -s(phi)], [0.0, s(phi), c(phi)]])
    ry = jnp.array([[c(th), 0.0, s(th)], [0.0, 1.0, 0.0], [-s(th), 0.0, c(th)]])
    rz = jnp.array([[c(psi), -s(psi), 0.0], [s(psi), c(psi), 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


class Spacecraft(AbstractControlAffineSystem):
    """The spacecraft of the module docstring. Parameters are arrays (no recompiles).

    ``total_inertia`` ($I_t$) and ``inertia_inv`` (the inverse of $I_s$ with wheel
    momentum, of $I$ without) are derived from ``inertia`` when the model is built: for
    another inertia (model mismatch, say) build a new `Spacecraft(inertia=...)` rather than
    replacing the field with `eqx.tree_at`.
    """

    inertia: Float[Array, "3 3"]
    total_inertia: Float[Array, "3 3"]
    inertia_inv: Float[Array, "3 3"]
    axes: Float[Array, "3 4"]
    wheel_inertia: Scalar
    wheel_momentum: bool = eqx.field(static=True)
    measured_wheel_speeds: bool = eqx.field(static=True)
    # data, not structure: it only says how ``inertia`` was given, and the derived fields
    # carry its effect, so plants that differ in it share one compiled program
    wheels_in_inertia: Bool[Array, ""]
    n_outputs: int = eqx.field(static=True)

    def __init__(
        self,
        *,
        elevation: ScalarLike = DEFAULT_ELEVATION,
        inertia: Float[Array, "3 3"] | None = None,
        outputs: int = 6,
        wheel_momentum: bool = False,
        measured_wheel_speeds: bool = False,
        wheels_in_inertia: bool = True,
        wheel_inertia: ScalarLike = WHEEL_INERTIA,
        axes: Float[Array, "3 4"] | None = None,
    ):
        """``outputs``: 6 (attitude and rates) or 3 (attitude only). ``axes`` overrides the
        pyramid given by ``elevation`` (e.g. to model misaligned wheels)."""
        if outputs not in (3, 6):
            raise ConfigurationError(f"outputs must be 6 (attitude and rates) or 3, got {outputs}.")
        if wheel_momentum and measured_wheel_speeds:
            raise ConfigurationError(
                "the wheel speeds are either states (wheel_momentum, a plant) or measured "
                "inputs (measured_wheel_speeds, an estimator's model), not both."
            )
        if axes is None:
            axes = wheel_axes(elevation)
        xp = array_module(inertia, axes, wheel_inertia)
        inertia = np.diag(INERTIA_DIAG) if inertia is None else xp.asarray(inertia, dtype=float)
        axes = xp.asarray(axes, dtype=float)
        wheel_inertia = xp.asarray(wheel_inertia, dtype=float)
        self.wheel_momentum = bool(wheel_momentum)
        self.measured_wheel_speeds = bool(measured_wheel_speeds)
        self.wheels_in_inertia = device_array(np.asarray(bool(wheels_in_inertia)))
        spin = wheel_inertia * (axes @ axes.T)  # J_w A A^T
        if not (self.wheel_momentum or self.measured_wheel_speeds):
            total, accelerated = inertia, inertia
        elif wheels_in_inertia:
            total, accelerated = inertia, inertia - spin
        else:
            total, accelerated = inertia + spin, inertia
        self.inertia, self.total_inertia = device_array(inertia), device_array(total)
        self.axes, self.wheel_inertia = device_array(axes), device_array(wheel_inertia)
        # Inverted once here: small LAPACK solves inside the integrator cost more than the
        # rest of the step.
        self.inertia_inv = device_array(xp.linalg.inv(accelerated))
        self.n_outputs = outputs

    def __check_init__(self):
        if self.inertia.shape != (3, 3) or self.axes.shape != (3, 4):
            raise ConfigurationError(
                f"inertia must be (3, 3) and axes (3, 4), got {self.inertia.shape} and "
                f"{self.axes.shape}."
            )

    # --- dimensions and names -------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return 10 if self.wheel_momentum else 6

    @property
    def n_inputs(self) -> int:
        return 8 if self.measured_wheel_speeds else 4

    actuator_fault_inputs = (0, 1, 2, 3)
    n_sensor_faults = 3
    sensor_fault_names = ("roll", "pitch", "yaw")
    #: the wheel speeds' names, as states or as measured inputs
    wheel_speed_names = tuple(f"wheel {i} speed" for i in range(1, 5))

    @property
    def input_names(self) -> tuple[str, ...]:
        torques = ("wheel 1", "wheel 2", "wheel 3", "wheel 4")
        return torques + self.wheel_speed_names if self.measured_wheel_speeds else torques

    @property
    def state_names(self) -> tuple[str, ...]:
        names = ("roll", "pitch", "yaw", "roll rate", "pitch rate", "yaw rate")
        return names + self.wheel_speed_names if self.wheel_momentum else names

    @property
    def output_names(self) -> tuple[str, ...]:
        return self.state_names[: self.n_outputs]

    # --- the model ------------------------------------------------------------------------
    def body_rates(self, x: State) -> Float[Array, " 3"]:
        """$\\omega = B(\\theta)\\dot\\theta$ (rad/s)."""
        return matvec(euler_rate_matrix(x[:3]), x[3:6])

    def wheel_momentum_vector(
        self, x: State, wheel_speed: Float[Array, " 4"] | None = None
    ) -> Float[Array, " 3"]:
        """The wheels' momentum relative to the body, $J_w A\\Omega$ (N m s, body frame):
        from the state with wheel states, else from ``wheel_speed`` (zero when ``None``)."""
        speed = x[6:10] if self.wheel_momentum else wheel_speed
        return jnp.zeros(3) if speed is None else self.wheel_inertia * matvec(self.axes, speed)

    def angular_momentum(
        self, x: State, wheel_speed: Float[Array, " 4"] | None = None
    ) -> Float[Array, " 3"]:
        """Total angular momentum in the inertial frame, $R(\\theta)(I_t\\omega + J_w A\\Omega)$
        (N m s; ``wheel_speed`` as in `wheel_momentum_vector`)."""
        h = matvec(self.total_inertia, self.body_rates(x))
        return rotation_matrix(x[:3]) @ (h + self.wheel_momentum_vector(x, wheel_speed))

    def kinetic_energy(self, x: State) -> Scalar:
        """Rotational kinetic energy (J): $\\frac12\\omega^T I_s\\omega + \\frac12 J_w \\sum_i
        (\\Omega_i + a_i^T\\omega)^2$ with wheel states, $\\frac12\\omega^T I\\omega$ without."""
        w = self.body_rates(x)
        if not self.wheel_momentum:
            return 0.5 * w @ self.inertia @ w
        spin = x[6:10] + self.axes.T @ w  # the wheels' inertial spin rates
        accelerated = self.total_inertia - self.wheel_inertia * (self.axes @ self.axes.T)
        return 0.5 * w @ accelerated @ w + 0.5 * self.wheel_inertia * jnp.sum(spin**2)

    # The vector field is written on scalar components on purpose: every intermediate is
    # then a scalar per run (one contiguous array under `vmap`), where small per-run
    # matrices cost XLA on CPU 3x more time (measured). `euler_rate_matrix` and the tests
    # keep the matrix form as the reference.
    def f(self, x: State) -> State:
        sp, cp, st, ct = jnp.sin(x[0]), jnp.cos(x[0]), jnp.sin(x[1]), jnp.cos(x[1])
        dphi, dth, dpsi = x[3], x[4], x[5]
        w = _body_rates(sp, cp, st, ct, (dphi, dth, dpsi))
        # (d/dt B(theta)) theta_dot
        b_dot = (
            -ct * dth * dpsi,
            -sp * dphi * dth + (cp * ct * dphi - sp * st * dth) * dpsi,
            -cp * dphi * dth - (sp * ct * dphi + cp * st * dth) * dpsi,
        )
        h = _mv(self.total_inertia, w)
        if self.wheel_momentum:
            hw = _mv(self.axes, tuple(x[6:10]))
            h = tuple(h[i] + self.wheel_inertia * hw[i] for i in range(3))
        w_dot = _mv(self.inertia_inv, tuple(-c for c in _cross(w, h)))
        v = tuple(w_dot[i] - b_dot[i] for i in range(3))
        parts = [x[3:6], jnp.stack(_inverse_kinematics(sp, cp, st, ct, v))]
        if self.wheel_momentum:  # a wheel's relative spin falls behind the body's turn
            parts.append(-jnp.stack(_mv(self.axes.T, w_dot)))
        return jnp.concatenate(parts)

    def g(self, x: State) -> Float[Array, "n_states n_inputs"]:
        sp, cp, st, ct = jnp.sin(x[0]), jnp.cos(x[0]), jnp.sin(x[1]), jnp.cos(x[1])
        per_torque = matmul(self.inertia_inv, self.axes)  # body acceleration per wheel torque
        columns = [
            jnp.stack(_inverse_kinematics(sp, cp, st, ct, tuple(per_torque[:, k])))
            for k in range(4)
        ]
        if self.measured_wheel_speeds:  # the gyroscopic torque J_w a_i x omega per speed
            w = _body_rates(sp, cp, st, ct, (x[3], x[4], x[5]))
            for k in range(4):
                torque = tuple(self.wheel_inertia * c for c in _cross(self.axes[:, k], w))
                accel = _mv(self.inertia_inv, torque)
                columns.append(jnp.stack(_inverse_kinematics(sp, cp, st, ct, accel)))
        rows = [jnp.zeros((3, self.n_inputs), dtype=x.dtype), jnp.stack(columns, axis=1)]
        if self.wheel_momentum:
            rows.append(-jnp.eye(4, dtype=x.dtype) / self.wheel_inertia - self.axes.T @ per_torque)
        return jnp.concatenate(rows)

    def input_field(self, x: State, u: Input) -> State:
        # g(x) u without forming g(x): (0, B^-1 w_dot, -u / J_w - A^T w_dot) with wheel
        # states, w_dot = I^-1 (A u - omega x J_w A Omega) with measured speeds
        sp, cp, st, ct = jnp.sin(x[0]), jnp.cos(x[0]), jnp.sin(x[1]), jnp.cos(x[1])
        torque = _mv(self.axes, tuple(u[k] for k in range(4)))
        if self.measured_wheel_speeds:
            w = _body_rates(sp, cp, st, ct, (x[3], x[4], x[5]))
            hw = _mv(self.axes, tuple(u[k] for k in range(4, 8)))
            gyro = _cross(w, hw)
            torque = tuple(torque[i] - self.wheel_inertia * gyro[i] for i in range(3))
        accel = _mv(self.inertia_inv, torque)
        parts = [jnp.zeros(3, dtype=x.dtype), jnp.stack(_inverse_kinematics(sp, cp, st, ct, accel))]
        if self.wheel_momentum:
            parts.append(-u / self.wheel_inertia - jnp.stack(_mv(self.axes.T, accel)))
        return jnp.concatenate(parts)

    def actuator_fault_map(self, x: State) -> Float[Array, "n_states 4"]:
        return self.g(x)[:, :4]  # Gf = g on the torques

    def actuator_fault_field(self, x: State, fa: Input) -> State:
        if self.measured_wheel_speeds:  # the faults act on the torques, not on the speeds
            return self.input_field(x, jnp.concatenate([fa, jnp.zeros(4, dtype=fa.dtype)]))
        return self.input_field(x, fa)

    def h(self, x: State) -> Output:
        return x[: self.n_outputs]

    def sensor_fault_matrix(self) -> Float[Array, "n_outputs 3"]:
        return jnp.eye(self.n_outputs, 3)
