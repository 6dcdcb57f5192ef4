"""mirrorfdi: fault detection, isolation and identification for control-affine systems.

Data flow: ``systems`` (models, faults) -> ``simulation`` (closed-loop runs) -> estimators,
decisions and metrics; ``casestudies`` holds complete set-ups such as the spacecraft.
Importing mirrorfdi changes no JAX setting: see `enable_x64` and `enable_single_kernel_loops`.
"""

from importlib.metadata import PackageNotFoundError, version

from ._core.compilation import enable_single_kernel_loops as enable_single_kernel_loops
from ._core.errors import ConfigurationError as ConfigurationError
from ._core.errors import DivergenceError as DivergenceError
from ._core.errors import ShapeError as ShapeError
from ._core.precision import enable_x64 as enable_x64
from ._core.precision import x64_enabled as x64_enabled
from .simulation import Noise as Noise
from .simulation import Trajectory as Trajectory
from .simulation import parallel_vmap as parallel_vmap
from .simulation import simulate as simulate
from .systems import AbstractControlAffineSystem as AbstractControlAffineSystem
from .systems import FaultScenario as FaultScenario
from .systems import validate_system as validate_system

try:
    __version__ = version("mirrorfdi")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"
