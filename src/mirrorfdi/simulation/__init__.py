"""Simulation: closed-loop runs of a model with a controller, faults, noise and an observer."""

from ._integrators import RK4 as RK4
from ._integrators import AbstractIntegrator as AbstractIntegrator
from ._integrators import Euler as Euler
from ._interfaces import AbstractController as AbstractController
from ._interfaces import AbstractObserver as AbstractObserver
from ._interfaces import Noise as Noise
from ._replay import ReplayController as ReplayController
from ._parallel import parallel_vmap as parallel_vmap
from ._simulate import simulate as simulate
from ._trajectory import TRAJECTORY_ARRAYS as TRAJECTORY_ARRAYS
from ._trajectory import Trajectory as Trajectory
