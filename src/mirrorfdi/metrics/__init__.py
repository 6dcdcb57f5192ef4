"""Metrics of fault and state estimates against the truth of a simulated run."""

from ._estimation import estimation_metrics as estimation_metrics
