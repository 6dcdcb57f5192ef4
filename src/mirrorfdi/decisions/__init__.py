"""Decisions from fault estimates: effectiveness of each actuator over a sliding window."""

from ._effectiveness import effectiveness as effectiveness
