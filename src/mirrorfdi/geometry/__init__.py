"""Geometric isolability: output differential map, principal angles, along trajectories.

model -> geometry: everything here takes an `AbstractControlAffineSystem` and operating
points (or a fault-free trajectory) and needs float64.
"""

from ._isolability import ISOLABILITY_TOL as ISOLABILITY_TOL
from ._isolability import VARIANTS as VARIANTS
from ._isolability import IsolabilityReport as IsolabilityReport
from ._isolability import PointIsolability as PointIsolability
from ._isolability import isolability_along as isolability_along
from ._isolability import isolability_at as isolability_at
from ._isolability import mirror_map_weights as mirror_map_weights
from ._isolability import robust_lower_bound as robust_lower_bound
from ._lie import RELATIVE_DEGREE_RTOL as RELATIVE_DEGREE_RTOL
from ._lie import default_order as default_order
from ._lie import input_derivatives_from_samples as input_derivatives_from_samples
from ._lie import output_derivatives as output_derivatives
from ._lie import output_jacobians as output_jacobians
from ._lie import relative_degree as relative_degree
from ._subspaces import RANK_RTOL as RANK_RTOL
from ._subspaces import angle_to_span as angle_to_span
from ._subspaces import min_angle_between_bases as min_angle_between_bases
from ._subspaces import min_principal_angle as min_principal_angle
from ._subspaces import orthonormal_basis as orthonormal_basis
from ._subspaces import residual_matrix as residual_matrix
from ._subspaces import span as span
from ._subspaces import verify_residual_matrix as verify_residual_matrix
from ._windowed import WindowedIsolability as WindowedIsolability
from ._windowed import fault_parameter_names as fault_parameter_names
from ._windowed import window_sensitivities as window_sensitivities
from ._windowed import windowed_isolability as windowed_isolability
