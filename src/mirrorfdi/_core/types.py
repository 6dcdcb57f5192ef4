"""The one place where shapes get names.

Signals: ``x`` state, ``u`` input, ``y`` output, ``fa`` actuator fault, ``fs`` sensor fault,
``t`` time. Counts: ``n_states, n_inputs, n_outputs, n_actuator_faults, n_sensor_faults``.
When time appears the argument order is ``(t, x, u)``. A leading space in a dimension string
names a single dimension (jaxtyping convention).
"""

from jaxtyping import Array, ArrayLike, Float, Int

State = Float[Array, " n_states"]
Input = Float[Array, " n_inputs"]
Output = Float[Array, " n_outputs"]
ActuatorFault = Float[Array, " n_actuator_faults"]
SensorFault = Float[Array, " n_sensor_faults"]
Scalar = Float[Array, ""]
ScalarLike = Float[ArrayLike, ""]
IntScalar = Int[Array, ""]

__all__ = [
    "ActuatorFault",
    "Input",
    "IntScalar",
    "Output",
    "Scalar",
    "ScalarLike",
    "SensorFault",
    "State",
]
