"""Models: the control-affine system class and the faults that act on it."""

from ._base import AbstractControlAffineSystem as AbstractControlAffineSystem
from ._base import check_model_products as check_model_products
from ._base import validate_system as validate_system
from ._faults import AbstractProfile as AbstractProfile
from ._faults import FaultProfile as FaultProfile
from ._faults import FaultScenario as FaultScenario
from ._faults import SumProfile as SumProfile
from ._faults import bias as bias
from ._faults import drift as drift
from ._faults import intermittent as intermittent
from ._faults import loss_of_effectiveness as loss_of_effectiveness
from ._faults import ramp as ramp
from ._faults import sinusoid as sinusoid
from ._faults import step as step
from ._sampling import ScenarioDistribution as ScenarioDistribution
from ._sampling import sample_scenario as sample_scenario
from ._sampling import sample_scenarios as sample_scenarios
