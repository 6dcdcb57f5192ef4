"""Offline learning of the fault estimators' features (the paper's composite adaptation).

Data by batched closed-loop simulation of random fault scenarios, two 4-layer MLPs with the
last layer explicit, training by optax in two modes, and artefacts on disk with metadata.
"""

from ._artefacts import load_estimators as load_estimators
from ._artefacts import save_estimators as save_estimators
from ._data import Dataset as Dataset
from ._data import DatasetSpec as DatasetSpec
from ._data import generate_dataset as generate_dataset
from ._data import load_or_generate as load_or_generate
from ._networks import FaultEstimator as FaultEstimator
from ._networks import LearnedFeatures as LearnedFeatures
from ._training import MODES as MODES
from ._training import TrainConfig as TrainConfig
from ._training import TrainResult as TrainResult
from ._training import train_estimator as train_estimator
from ._training import train_estimators as train_estimators
