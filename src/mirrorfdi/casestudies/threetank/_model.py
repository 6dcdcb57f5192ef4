r"""The three-tank benchmark: three cylindrical tanks in series, two pumps, levels measured.

The layout and numbers of the laboratory three-tank system that fault-diagnosis studies
have long used as their benchmark (the DTS200's): tanks T1, T3 and T2 in a row, joined at
the bottom by pipes; pump 1 fills T1, pump 2 fills T2, and T2 drains through its outlet.
State $x = (h_1, h_2, h_3)$, the levels (m); input $u = (Q_1, Q_2)$, the pumps' flows
(m$^3$/s); output $y = (h_1, h_2, h_3)$, three level sensors. With Torricelli's law for
every pipe,

$$A\dot h_1 = Q_1 - q_{13},\qquad A\dot h_2 = Q_2 + q_{32} - q_{20},\qquad
A\dot h_3 = q_{13} - q_{32},$$

$q_{13} = \mu_{13} S_n\, \mathrm{sr}(h_1 - h_3)$, $q_{32} = \mu_{32} S_n\, \mathrm{sr}(h_3 - h_2)$,
$q_{20} = \mu_{20} S_n\, \mathrm{sr}(h_2)$ with $\mathrm{sr}(d) = \sqrt{2 g}\; d /
(d^2 + \delta^2)^{1/4}$: the signed root $\operatorname{sgn}(d)\sqrt{2 g |d|}$ away from
zero, smooth through it (the flow through a pipe whose two levels are within
$\delta$ = 1 mm of each other turns laminar, linear in the difference). At the benchmark's
operating point the smoothing changes a flow by less than $\delta^2 / 4 d^2$ = 1e-5.

Faults: a pump's loss of effectiveness (or a flow bias) enters along its column of $g$,
$G_f = g$; a level sensor's fault adds to its reading, $E = I_3$. Units are SI throughout.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._core.types import Output, State
from ...systems import AbstractControlAffineSystem

#: m^2, a tank's cross-section
TANK_AREA = 0.0154
#: m^2, a connecting pipe's (and the outlet's) cross-section
PIPE_AREA = 5e-5
#: outflow coefficients of the pipes T1-T3, T3-T2 and of T2's outlet
OUTFLOW = (0.5, 0.5, 0.675)
#: m, head difference below which a pipe's flow turns laminar (the smoothing of sr)
LAMINAR_HEAD = 1e-3
#: m/s^2
GRAVITY = 9.81
#: m^3/s, a pump's largest flow
MAX_FLOW = 1e-4
#: m, a tank's height
MAX_LEVEL = 0.62


def signed_root(d, delta=LAMINAR_HEAD):
    r"""$d / (d^2 + \delta^2)^{1/4}$: $\operatorname{sgn}(d)\sqrt{|d|}$ for
    $|d| \gg \delta$, smooth everywhere."""
    return d / (d * d + delta * delta) ** 0.25


class ThreeTank(AbstractControlAffineSystem):
    """The three-tank benchmark (module docstring); parameters as array fields, so that a
    plant that differs from the model (other outflow coefficients) compiles nothing new."""

    area: Float[Array, ""]
    pipe_area: Float[Array, ""]
    outflow: Float[Array, " 3"]
    laminar_head: Float[Array, ""]
    gravity: Float[Array, ""]

    # class constants, not fields: the same for every instance, never traced
    n_states = 3
    n_inputs = 2
    n_outputs = 3
    actuator_fault_inputs = (0, 1)
    n_sensor_faults = 3
    state_names = ("h1", "h2", "h3")
    input_names = ("Q1", "Q2")
    output_names = ("h1", "h2", "h3")
    sensor_fault_names = ("level 1", "level 2", "level 3")

    def __init__(
        self,
        *,
        area=TANK_AREA,
        pipe_area=PIPE_AREA,
        outflow=OUTFLOW,
        laminar_head=LAMINAR_HEAD,
        gravity=GRAVITY,
    ):
        self.area = jnp.asarray(area, dtype=float)
        self.pipe_area = jnp.asarray(pipe_area, dtype=float)
        self.outflow = jnp.asarray(outflow, dtype=float)
        self.laminar_head = jnp.asarray(laminar_head, dtype=float)
        self.gravity = jnp.asarray(gravity, dtype=float)

    @property
    def actuator_fault_names(self) -> tuple[str, ...]:
        return ("pump 1", "pump 2")

    def flows(self, x: State) -> Float[Array, " 3"]:
        """$(q_{13}, q_{32}, q_{20})$ (m$^3$/s)."""
        h1, h2, h3 = x[0], x[1], x[2]
        head = jnp.stack([h1 - h3, h3 - h2, h2])
        root = signed_root(head, self.laminar_head) * jnp.sqrt(2.0 * self.gravity)
        return self.outflow * self.pipe_area * root

    def f(self, x: State) -> State:
        q13, q32, q20 = self.flows(x)
        return jnp.stack([-q13, q32 - q20, q13 - q32]) / self.area

    def g(self, x: State) -> Float[Array, "3 2"]:
        one = 1.0 / self.area + 0.0 * x[0]
        zero = 0.0 * x[0]
        return jnp.stack([jnp.stack([one, zero]), jnp.stack([zero, one]), jnp.stack([zero, zero])])

    def h(self, x: State) -> Output:
        return x

    def actuator_fault_map(self, x: State) -> Float[Array, "3 2"]:
        return self.g(x)

    def sensor_fault_matrix(self) -> Float[Array, "3 3"]:
        return jnp.eye(3)

    def steady_inflows(self, levels: Float[Array, " 3"]) -> Float[Array, " 2"]:
        """The pump flows $(Q_1, Q_2)$ that hold ``levels`` (m) still, the third level
        consistent (`consistent_middle`): $Q_1 = q_{13}$, $Q_2 = q_{20} - q_{32}$."""
        q13, q32, q20 = self.flows(levels)
        return jnp.stack([q13, q20 - q32])

    def consistent_middle(self, h1, h2):
        r"""The middle level $h_3$ at which T3 is still between $h_1 \ge h_2$:
        $\mu_{13}^2 (h_1 - h_3) = \mu_{32}^2 (h_3 - h_2)$ (turbulent flow in both pipes)."""
        a, b = self.outflow[0] ** 2, self.outflow[1] ** 2
        return (a * h1 + b * h2) / (a + b)
