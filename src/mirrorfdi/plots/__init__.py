"""Figures. Plot functions take result objects, compute nothing new, and return a Figure.

They build `matplotlib.figure.Figure` objects directly (no pyplot), so they touch no global
matplotlib state and work headless.
"""

from ._comparison_plots import channel_comparison_plot as channel_comparison_plot
from ._comparison_plots import event_timeline_plot as event_timeline_plot
from ._comparison_plots import hypothesis_fit_plot as hypothesis_fit_plot
from ._comparison_plots import state_error_plot as state_error_plot
from ._estimates_plot import estimates_plot as estimates_plot
from ._estimates_plot import lyapunov_plot as lyapunov_plot
from ._isolability_plot import isolability_angles_plot as isolability_angles_plot
from ._isolability_plot import pairwise_angles_plot as pairwise_angles_plot
from ._trajectory_plot import trajectory_plot as trajectory_plot
