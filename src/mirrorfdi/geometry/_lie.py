r"""The output differential map: Lie derivatives of the output along the frozen-input field.

Freeze the input and the fault values over the instant and let
$F(x) = f(x) + g(x)u + G_f(x) f_a$. Then $y^{(0)} = h(x) + E f_s$ and
$y^{(k)} = L_F^k h(x)$ for $k \ge 1$; $Y_R = (y^{(0)}, \dots, y^{(R)})$. Each Lie derivative is
one more forward-mode `jax.jvp`, so any order is available in float64 (the cost roughly
doubles with each order).

With known input derivatives $(\dot u, \ddot u, \dots)$ from a trajectory, the derivatives are
taken along the augmented field on $z = (x, u, \dot u, \dots)$ whose input part moves with
those derivatives (the highest one held constant).
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.precision import require_x64
from .._core.types import ActuatorFault, Input, SensorFault, State
from ..systems import AbstractControlAffineSystem


def _lie(phi, field):
    return lambda z: jax.jvp(phi, (z,), (field(z),))[1]


def output_derivatives(
    system: AbstractControlAffineSystem,
    x: State,
    u: Input,
    *,
    order: int,
    fa: ActuatorFault | None = None,
    fs: SensorFault | None = None,
    input_derivatives: Float[Array, "r n_inputs"] | None = None,
) -> Float[Array, "order+1 n_outputs"]:
    r"""$Y_R$ as an array of shape (order + 1, n_outputs): row $k$ is $y^{(k)}$.

    ``input_derivatives`` (optional, shape (r, n_inputs)) are $u^{(1)}, \dots, u^{(r)}$;
    without them the input is frozen ($u^{(k)} = 0$).
    """
    if not isinstance(order, int) or order < 0:
        raise ValueError(f"order must be a non-negative int, got {order!r}.")
    fa = jnp.zeros(system.n_actuator_faults) if fa is None else fa
    fs = jnp.zeros(system.n_sensor_faults) if fs is None else fs
    n, m = system.n_states, system.n_inputs
    if input_derivatives is None:
        z0 = x

        def field(z):
            return system.dynamics(z, u, fa)

        def output(z):
            return system.h(z)
    else:
        r = input_derivatives.shape[0]
        z0 = jnp.concatenate([x, u, input_derivatives.reshape(-1)])

        def field(z):
            us = z[n:].reshape(r + 1, m)
            dx = system.dynamics(z[:n], us[0], fa)
            return jnp.concatenate([dx, us[1:].reshape(-1), jnp.zeros(m, dtype=z.dtype)])

        def output(z):
            return system.h(z[:n])

    rows = [system.output(x, fs)]
    phi = output
    for _ in range(order):
        phi = _lie(phi, field)
        rows.append(phi(z0))
    return jnp.stack(rows)


def output_jacobians(
    system: AbstractControlAffineSystem,
    x: State,
    u: Input,
    *,
    order: int,
    input_derivatives: Float[Array, "r n_inputs"] | None = None,
) -> tuple[Float[Array, "m n_states"], Float[Array, "m qa"], Float[Array, "m qs"]]:
    r"""$(C_R, F_a, E_s)$ at $(x^*, u^*, f_a = 0, f_s = 0)$, with $m = p(R+1)$ rows.

    $C_R = \partial Y_R / \partial x$; column $i$ of $F_a$ is $F_{a,i} = \partial Y_R /
    \partial f_{a,i}$; column $j$ of $E_s$ is $E_{s,j} = (e_j, 0, \dots, 0)$. Rows are ordered
    by derivative order, then output.
    """
    require_x64("mirrorfdi.geometry.output_jacobians")

    def stacked(x_, fa_, fs_):
        return output_derivatives(
            system, x_, u, order=order, fa=fa_, fs=fs_, input_derivatives=input_derivatives
        ).reshape(-1)

    fa0 = jnp.zeros(system.n_actuator_faults, dtype=x.dtype)
    fs0 = jnp.zeros(system.n_sensor_faults, dtype=x.dtype)
    return jax.jacfwd(stacked, argnums=(0, 1, 2))(x, fa0, fs0)


#: Relative tolerance of the relative-degree test: $L_g L_f^{r-1} h_l$ counts as non-zero
#: when it exceeds 1e-8 times the largest such term seen over all orders and samples.
RELATIVE_DEGREE_RTOL = 1e-8


def relative_degree(
    system: AbstractControlAffineSystem,
    x: State,
    *,
    max_order: int | None = None,
    n_neighbours: int = 4,
    radius: float = 1e-2,
    seed: int = 0,
) -> tuple[int | None, ...]:
    r"""Relative degree of each output: the smallest $r$ with $L_{g_k} L_f^{r-1} h_l \ne 0$
    for some input $k$, or ``None`` if none up to ``max_order`` (default ``n_states``).

    $L_{g} L_f^{r-1} h = \partial (L_F^r h) / \partial u$ at $u = 0$ for every $r$ up to the
    relative degree. It is evaluated at ``x`` and at ``n_neighbours`` random states within
    ``radius`` of it (so that an accidental zero at one point does not decide), and compared
    with `RELATIVE_DEGREE_RTOL`.
    """
    max_order = system.n_states if max_order is None else max_order
    key = jax.random.key(seed)
    points = jnp.concatenate(
        [x[None], x[None] + radius * jax.random.normal(key, (n_neighbours, x.shape[0]), x.dtype)]
    )
    u0 = jnp.zeros(system.n_inputs, dtype=x.dtype)

    def gains(xp):
        def top(u):
            return output_derivatives(system, xp, u, order=max_order)[1:]

        return jax.jacfwd(top)(u0)  # (max_order, p, m)

    mags = jnp.max(jnp.abs(jax.vmap(gains)(points)), axis=(0, 3))  # (max_order, p)
    scale = float(jnp.max(mags))
    degrees = []
    for row in jnp.asarray(mags).T:
        nonzero = [k + 1 for k, v in enumerate(row) if float(v) > RELATIVE_DEGREE_RTOL * scale]
        degrees.append(nonzero[0] if nonzero else None)
    return tuple(degrees)


def default_order(degrees: tuple[int | None, ...]) -> int:
    """The paper's default $R = \\max_l r_l$ over outputs with a finite relative degree."""
    finite = [r for r in degrees if r is not None]
    if not finite:
        raise ValueError("no output has a finite relative degree: pass the order explicitly.")
    return max(finite)


def input_derivatives_from_samples(
    t: Float[Array, " N"], u: Float[Array, "N n_inputs"], count: int
) -> Float[Array, "N count n_inputs"]:
    r"""$u^{(1)}, \dots, u^{(count)}$ at every sample of a recorded input, for
    ``input_derivatives``: repeated second-order finite differences (`numpy.gradient`,
    one-sided at the ends), so each derivative carries an $O(h^2)$ error for a sample step
    $h$. A sampled-and-held command is piecewise constant: pass the smooth command the
    controller would produce (e.g. recorded at the integration rate), not a coarse hold.
    """
    import numpy as np

    t, u = np.asarray(t, dtype=float), np.asarray(u, dtype=float)
    if t.ndim != 1 or u.ndim != 2 or u.shape[0] != t.size or t.size < 3:
        raise ValueError(
            f"need t of shape (N,) and u of shape (N, n_inputs) with N >= 3, got {t.shape} "
            f"and {u.shape}."
        )
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}.")
    derivatives, current = [], u
    for _ in range(count):
        current = np.gradient(current, t, axis=0, edge_order=2)
        derivatives.append(current)
    return jnp.asarray(np.stack(derivatives, axis=1))
