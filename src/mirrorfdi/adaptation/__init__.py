"""Online adaptation of the fault estimators' last layer: mirror maps and the law."""

from ._laws import dual_rate as dual_rate
from ._laws import weight_rate as weight_rate
from ._mirror_maps import AbstractMirrorMap as AbstractMirrorMap
from ._mirror_maps import ElasticNet as ElasticNet
from ._mirror_maps import Euclidean as Euclidean
from ._mirror_maps import dense_column_hessian as dense_column_hessian
