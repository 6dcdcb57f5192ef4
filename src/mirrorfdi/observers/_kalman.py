r"""Augmented-state Kalman filters: the baselines a user would otherwise write.

The state is extended with each actuator channel's effectiveness $\eta$ and each sensor
channel's fault $f_s$, both random walks: $z = (x, \eta, f_s)$,

$$x_{k+1} = \Phi_{dt}(x_k;\ u_k,\ f_a = (\eta_k - 1)u_k),\quad \eta_{k+1} = \eta_k + w_\eta,
\quad f_{s,k+1} = f_{s,k} + w_s,\qquad y_k = h(x_k) + E f_{s,k} + v_k,$$

with $\Phi_{dt}$ one RK4 step over the sample (u held: the simulator's sampled-data
convention), process covariance $Q\,dt$ (``q`` per unit time, per component of $z$) and
measurement covariance $R$. A torque bias is *not* in this model (the filters' parametric
blind spot). At each sample the filter first updates with $y_k$, then predicts to
$t_{k+1}$; like `AdaptiveObserver` its recorded state at $t_k$ is the prior. The gains use
Cholesky solves, covariances are symmetrised after every update and prediction.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jaxtyping import Array, Float

from .._core.errors import ShapeError
from .._core.numerics import float_array
from ..simulation import RK4, AbstractObserver
from ._small_linalg import cho_solve, cholesky
from ._small_linalg import matmul as mm


class KalmanState(eqx.Module):
    """Mean and covariance of the augmented state; ``x_hat``, ``eta``, ``fs`` are views."""

    z: Float[Array, " n_aug"]
    P: Float[Array, "n_aug n_aug"]
    n_states: int = eqx.field(static=True)
    n_actuator_faults: int = eqx.field(static=True)

    @property
    def x_hat(self):
        return self.z[..., : self.n_states]

    @property
    def eta(self):
        n = self.n_states
        return self.z[..., n : n + self.n_actuator_faults]

    @property
    def fs(self):
        return self.z[..., self.n_states + self.n_actuator_faults :]


def _sym(p):
    return 0.5 * (p + p.T)


class _AugmentedFilter(AbstractObserver):
    x_hat0: Float[Array, " n_states"]
    P0: Float[Array, " n_aug"]
    q: Float[Array, " n_aug"]
    R: Float[Array, " n_outputs"]

    def __init__(self, *, x_hat0, P0, q, R):
        """``P0`` and ``q`` (per second) are the diagonals over $z = (x, \\eta, f_s)$, ``R``
        the measurement-noise variances (diagonal), in the squared units of each entry."""
        self.x_hat0 = float_array(x_hat0)
        self.P0 = float_array(P0)
        self.q = float_array(q)
        self.R = float_array(R)

    def _check(self, system):
        n_aug = system.n_states + system.n_actuator_faults + system.n_sensor_faults
        for name, a, size in (
            ("x_hat0", self.x_hat0, system.n_states),
            ("P0", self.P0, n_aug),
            ("q", self.q, n_aug),
            ("R", self.R, system.n_outputs),
        ):
            if a.shape != (size,):
                raise ShapeError(f"{name} must have shape ({size},), got {a.shape}.")

    def init(self, system, t0) -> KalmanState:
        del t0
        self._check(system)
        z0 = jnp.concatenate(
            [self.x_hat0, jnp.ones(system.n_actuator_faults), jnp.zeros(system.n_sensor_faults)]
        )
        return KalmanState(
            z=z0,
            P=jnp.diag(self.P0),
            n_states=system.n_states,
            n_actuator_faults=system.n_actuator_faults,
        )

    def estimates(self, system, state: KalmanState, u):
        """$(\\hat f_a, \\hat f_s)$ with $\\hat f_a = (\\hat\\eta - 1)u$."""
        bias = jnp.zeros(system.n_actuator_faults)
        return system.actuator_fault_signal(u, state.eta, bias), state.fs

    @staticmethod
    def _split(system, z):
        n, m = system.n_states, system.n_actuator_faults
        return z[:n], z[n : n + m], z[n + m :]

    def _transition(self, system, z, u, dt):
        x, eta, fs = self._split(system, z)
        fa = system.actuator_fault_signal(u, eta, jnp.zeros_like(eta))
        x_next = RK4().step(lambda _t, x_: system.dynamics(x_, u, fa), 0.0, x, dt)
        return jnp.concatenate([x_next, eta, fs])

    def _measure(self, system, z):
        x, _, fs = self._split(system, z)
        return system.output(x, fs)


class AugmentedEKF(_AugmentedFilter):
    """Extended Kalman filter on $z = (x, \\eta, f_s)$, Jacobians by forward-mode autodiff.

    Its products and Cholesky solves are written out for small matrices (`_small_linalg`),
    so that a run's loop is compiled whole rather than kernel by kernel around library calls.
    """

    def step(self, system, state: KalmanState, t, y, u, dt) -> KalmanState:
        del t
        z, p = state.z, state.P
        r = jnp.diag(self.R)
        # each Jacobian brings its function's value along (traced once, not twice)
        h, y_hat = jax.jacfwd(_with_value(lambda z_: self._measure(system, z_)), has_aux=True)(z)
        hp = mm(h, p)
        s = _sym(mm(hp, h.T) + r)
        k = cho_solve(cholesky(s), hp).T  # P H^T S^-1, as S is symmetric
        z = z + mm(k, y - y_hat)
        i_kh = jnp.eye(z.shape[0]) - mm(k, h)
        p = _sym(mm(mm(i_kh, p), i_kh.T) + mm(mm(k, r), k.T))  # Joseph form
        transition = _with_value(lambda z_: self._transition(system, z_, u, dt))
        f, z = jax.jacfwd(transition, has_aux=True)(z)
        p = _sym(mm(mm(f, p), f.T) + jnp.diag(self.q * dt))
        return KalmanState(
            z=z, P=p, n_states=state.n_states, n_actuator_faults=state.n_actuator_faults
        )


def _with_value(fun):
    """``z -> (fun(z), fun(z))`` from one call: `jax.jacfwd` with ``has_aux`` then gives
    the Jacobian and the value together."""

    def both(z):
        value = fun(z)
        return value, value

    return both


def sigma_points(mean, cov, *, alpha=1.0, beta=2.0, kappa=0.0):
    r"""Scaled unscented sigma points $\chi_0 = \mu$, $\chi_{\pm i} = \mu \pm
    (\sqrt{(n+\lambda)P})_i$, $\lambda = \alpha^2(n+\kappa) - n$, and their mean and
    covariance weights; shapes (2n+1, n), (2n+1,), (2n+1,)."""
    n = mean.shape[0]
    lam = alpha**2 * (n + kappa) - n
    root = jnp.linalg.cholesky((n + lam) * cov)
    points = jnp.concatenate([mean[None, :], mean[None, :] + root.T, mean[None, :] - root.T])
    wm = jnp.full(2 * n + 1, 0.5 / (n + lam)).at[0].set(lam / (n + lam))
    wc = wm.at[0].add(1.0 - alpha**2 + beta)
    return points, wm, wc


class AugmentedUKF(_AugmentedFilter):
    """Unscented Kalman filter on $z = (x, \\eta, f_s)$ (scaled sigma points)."""

    alpha: float = eqx.field(static=True, default=1.0)
    beta: float = eqx.field(static=True, default=2.0)
    kappa: float = eqx.field(static=True, default=0.0)

    def step(self, system, state: KalmanState, t, y, u, dt) -> KalmanState:
        del t
        kw = dict(alpha=self.alpha, beta=self.beta, kappa=self.kappa)
        z, p = state.z, state.P
        chi, wm, wc = sigma_points(z, p, **kw)
        ys = jax.vmap(lambda c: self._measure(system, c))(chi)
        y_mean = wm @ ys
        dy, dz = ys - y_mean[None, :], chi - z[None, :]
        s = _sym((wc[:, None] * dy).T @ dy + jnp.diag(self.R))
        pzy = (wc[:, None] * dz).T @ dy
        chol = jsl.cho_factor(s, lower=True)
        k = jsl.cho_solve(chol, pzy.T).T
        z = z + k @ (y - y_mean)
        p = _sym(p - k @ s @ k.T)
        chi, wm, wc = sigma_points(z, p, **kw)
        nxt = jax.vmap(lambda c: self._transition(system, c, u, dt))(chi)
        z = wm @ nxt
        d = nxt - z[None, :]
        p = _sym((wc[:, None] * d).T @ d + jnp.diag(self.q * dt))
        return KalmanState(
            z=z, P=p, n_states=state.n_states, n_actuator_faults=state.n_actuator_faults
        )
