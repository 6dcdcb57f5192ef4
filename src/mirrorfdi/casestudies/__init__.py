"""Case studies: complete, fixed set-ups that make results comparable. One module each.

Each module offers ``SCENARIOS`` and ``run_scenario(name, ...) -> CaseStudyRun``, which is all
the command line needs to know about it.
"""

import dataclasses

import numpy as np

from ..simulation import Trajectory
from ..systems import AbstractControlAffineSystem


@dataclasses.dataclass(frozen=True)
class CaseStudyRun:
    """One simulated scenario with what is needed to show it.

    ``reference`` (N, len(tracked)) is the reference of the ``tracked`` states; ``scale`` and
    ``unit`` display them (and the sensor faults); ``input_unit`` labels the inputs.
    """

    system: AbstractControlAffineSystem
    trajectory: Trajectory
    reference: np.ndarray
    tracked: tuple[int, ...]
    scale: float
    unit: str
    input_unit: str


def get(name: str):
    """The case-study module called ``name``."""
    from . import spacecraft, threetank

    studies = {"spacecraft": spacecraft, "threetank": threetank}
    if name not in studies:
        raise ValueError(f"unknown system {name!r}: expected one of {', '.join(studies)}.")
    return studies[name]
