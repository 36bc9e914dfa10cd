"""Scoring metrics as pure numpy functions (no files, no CLI, no torch).

One-call entry: ``metrics.pdms(rollout, boxes, reference_xy)`` (a runnable example that builds
the inputs from a clip: the docstring of ``metrics/pdms.py``, and README "From
Python"); :func:`box_times_us` lists the box times a rollout needs. Where a clip has a map,
:func:`dac`, :func:`ddc` (world-frame map, the rollout's t0 pose in it) and :func:`pdms_map`
score the map terms (docs/protocol.md, "Map terms"). Every metric returns a
:class:`MetricResult` (value or None, the reason when None, and diagnostic facts).
"""

from metrics.collision import contacts, excluded_at_t0, no_at_fault_collision
from metrics.comfort import comfort, comfort_channels, savgol_apply, savgol_coefficients
from metrics.config import DEFAULT, ProtocolConfig
from metrics.displacement import displacement_errors, path_ground_truth
from metrics.map_terms import dac, ddc
from metrics.pdms import (
    PDMSResult,
    aggregate,
    box_times_us,
    combine_pdms,
    combine_pdms_arrays,
    combine_pdms_map_arrays,
    pdms,
    pdms_map,
)
from metrics.progress import ego_progress
from metrics.ttc import time_to_collision
from metrics.types import ROLLOUT_NOT_FINITE, Boxes, MetricResult, Rollout, rollout_states_finite

__all__ = [
    "DEFAULT",
    "ROLLOUT_NOT_FINITE",
    "Boxes",
    "MetricResult",
    "PDMSResult",
    "ProtocolConfig",
    "Rollout",
    "aggregate",
    "box_times_us",
    "combine_pdms",
    "combine_pdms_arrays",
    "combine_pdms_map_arrays",
    "comfort",
    "comfort_channels",
    "contacts",
    "dac",
    "ddc",
    "displacement_errors",
    "ego_progress",
    "excluded_at_t0",
    "no_at_fault_collision",
    "path_ground_truth",
    "pdms",
    "pdms_map",
    "rollout_states_finite",
    "savgol_apply",
    "savgol_coefficients",
    "time_to_collision",
]
