"""Figures. Plot functions take result objects, compute nothing new, and return a Figure.

They build `matplotlib.figure.Figure` objects directly (no pyplot), so they touch no global
matplotlib state and work headless.
"""

from ._estimates_plot import estimates_plot as estimates_plot
from ._estimates_plot import lyapunov_plot as lyapunov_plot
from ._isolability_plot import isolability_angles_plot as isolability_angles_plot
from ._isolability_plot import pairwise_angles_plot as pairwise_angles_plot
from ._trajectory_plot import trajectory_plot as trajectory_plot
