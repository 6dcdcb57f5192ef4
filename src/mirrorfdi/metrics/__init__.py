"""Metrics of fault and state estimates and of alarms against the truth of a simulated run,
and Markdown tables of them."""

from ._detection import detection_metrics as detection_metrics
from ._detection import fault_windows as fault_windows  # defined in decisions
from ._estimation import estimation_metrics as estimation_metrics
from ._estimation import worst_interval as worst_interval
from ._rates import operating_curve as operating_curve
from ._rates import proportion_interval as proportion_interval
from ._rates import rate_interval as rate_interval
from ._tables import fmt as fmt
from ._tables import markdown_table as markdown_table
