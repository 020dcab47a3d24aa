"""Training objectives (floor 2: they need only :mod:`ttp_rl.keys`)."""

from ttp_rl.objectives.flow_matching import (
    FlowMatchingLoss,
    sample_flow_time,
    tactile_from_flow,
    tactile_to_flow,
)

__all__ = ["FlowMatchingLoss", "sample_flow_time", "tactile_from_flow", "tactile_to_flow"]
