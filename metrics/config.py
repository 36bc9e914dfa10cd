"""Every protocol constant in one frozen object (docs/protocol.md). Its hash goes into every output."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

PROTOCOL_NAME = "navsim-lite adapted PDMS (FIVE-VLA NAVSIM-style, non-reactive)"

# Bounds of the model output that can be scored (docs/protocol.md, "Predictions"). The rollout
# costs Ns × substeps steps per observation and the box grid grows with Ns, so an absurd horizon
# (Ns = 20,000) is refused instead of running for minutes. ``data_adapters.predictions`` holds
# the same numbers (it imports nothing of ours); a test keeps the two equal.
MAX_NUM_SPEED = 600  # Ns
MAX_HORIZON_S = 60.0  # Ns·Δ
MAX_NUM_PATH = 1000  # Np
SPEED_DT_RANGE_S = (0.01, 1.0)  # Δ
PATH_SPACING_RANGE_M = (0.01, 10.0)


# Settings outside the paper's protocol (the map terms and the named protocol variants,
# docs/protocol.md): each enters ``as_dict()`` and the hash only when it differs from its default,
# so a run under the paper's protocol keeps the settings and the hash it has always had.
EXTENSION_SETTINGS: frozenset[str] = frozenset({
    "ddc_window_s", "ddc_full_m", "ddc_half_m", "ddc_direction_tolerance_rad",
    "stopped_ego_not_at_fault", "ep_min_recorded_motion_m", "tracker", "comfort_rule",
})
TRACKERS = ("pure_pursuit_pid", "navsim_lqr")  # docs/protocol.md, "Protocol variants"
COMFORT_RULES = ("paper", "navsim_v1", "navsim_v2")
NAVSIM_DT_S = 0.1  # NAVSIM's simulation and comfort interval (proposal_sampling.interval_length)


@dataclass(frozen=True, repr=False)
class ProtocolConfig:
    """Evaluation settings. Times in seconds, distances in metres, speeds in m/s."""

    # A.2 model output
    num_path: int = 30  # Np
    num_speed: int = 30  # Ns
    speed_dt_s: float = 0.1  # Δ
    path_spacing_m: float = 1.0
    # A.3 rollout
    substeps: int = 5
    min_lookahead_m: float = 2.0
    lookahead_time_s: float = 0.2
    kp: float = 5.0
    ki: float = 0.01
    kd: float = 0.03
    integral_window: int = 5
    max_accel_mps2: float | None = None  # optional limits, off by default
    max_decel_mps2: float | None = None
    max_steer_rad: float | None = None
    tracker: str = "pure_pursuit_pid"  # or "navsim_lqr": NAVSIM's LQR on its bicycle model
    # A.4 boxes
    max_track_gap_s: float | None = None  # None: adaptive per clip (see track_gap_limit_us)
    track_gap_min_s: float = 0.5  # adaptive limit g = max(min, factor × median interval)
    track_gap_factor: float = 1.5
    stopped_speed_mps: float = 0.005
    # variant: a contact while the simulated ego is slower than stopped_speed_mps is not at
    # fault (NAVSIM / nuPlan)
    stopped_ego_not_at_fault: bool = False
    # A.4 ego self-detections removed before scoring
    self_detection_min_obs: int = 3
    self_detection_radius_m: float = 1.0
    self_detection_share: float = 0.5  # removed when strictly more than this share is close
    # A.5 metrics
    ttc_offsets_s: tuple[float, ...] = (0.0, 0.3, 0.6, 0.9)
    ttc_min_speed_mps: float = 0.005
    ep_min_reference_m: float = 0.1
    ep_start: str = "first_pose"  # or "origin": project the t0 position instead of t0+Δ
    # variant: EP unavailable unless the recorded ego's t0 → t0+H displacement is >= this (m)
    ep_min_recorded_motion_m: float | None = None
    comfort_window: int = 9
    comfort_order: int = 2
    comfort_a_long_min: float = -4.05
    comfort_a_long_max: float = 2.40
    comfort_a_lat_max: float = 4.89
    comfort_yaw_rate_max: float = 0.95
    comfort_yaw_rate_min_speed: float = 0.5
    comfort_max_violations: int = 1
    comfort_rule: str = "paper"  # or "navsim_v1" / "navsim_v2": NAVSIM's comfort checks
    # A.6 PDMS weights
    weight_ep: float = 5.0
    weight_ttc: float = 5.0
    weight_comfort: float = 2.0
    # A.8 map terms (extension settings: in the hash only when changed)
    ddc_window_s: float = 1.0  # DDC window, round(ddc_window_s / Δ) steps
    ddc_full_m: float = 2.0  # DDC = 1 up to this distance against traffic in a window
    ddc_half_m: float = 6.0  # DDC = 0.5 up to this, else 0
    ddc_direction_tolerance_rad: float = math.pi / 2  # a lane differing by more is against

    def __post_init__(self) -> None:
        if self.ep_start not in ("first_pose", "origin"):
            raise ValueError(f"ep_start must be 'first_pose' or 'origin', got {self.ep_start!r}")
        if not isinstance(self.stopped_ego_not_at_fault, bool):
            raise ValueError("stopped_ego_not_at_fault must be true or false, got "
                             f"{self.stopped_ego_not_at_fault!r}")
        m = self.ep_min_recorded_motion_m
        if m is not None and not 0 < m < math.inf:
            raise ValueError(f"ep_min_recorded_motion_m must be > 0 m (or None), got {m}")
        self._check_variants()
        if self.comfort_window % 2 != 1 or self.comfort_window <= self.comfort_order:
            raise ValueError("comfort_window must be odd and larger than comfort_order")
        for name in ("num_speed", "substeps", "integral_window"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.max_track_gap_s is not None and not 0 < self.max_track_gap_s < math.inf:
            raise ValueError(f"max_track_gap_s must be > 0 (or None), got {self.max_track_gap_s}")
        for name in ("track_gap_min_s", "track_gap_factor"):
            if not 0 < getattr(self, name) < math.inf:
                raise ValueError(f"{name} must be a positive finite number, got "
                                 f"{getattr(self, name)}")
        self._check_horizon()
        self._check_map_terms()

    def _check_map_terms(self) -> None:
        if not 0 < self.ddc_window_s < math.inf:
            raise ValueError(f"ddc_window_s must be a positive finite number, got "
                             f"{self.ddc_window_s}")
        if not 0 <= self.ddc_full_m <= self.ddc_half_m < math.inf:
            raise ValueError(f"need 0 <= ddc_full_m <= ddc_half_m < inf, got "
                             f"{self.ddc_full_m}, {self.ddc_half_m}")
        if not 0 <= self.ddc_direction_tolerance_rad <= math.pi:
            raise ValueError(f"ddc_direction_tolerance_rad must lie in [0, π], got "
                             f"{self.ddc_direction_tolerance_rad}")

    def _check_variants(self) -> None:
        """The tracker and comfort rule of the named protocol variants."""
        if self.tracker not in TRACKERS:
            raise ValueError(f"tracker must be one of {', '.join(TRACKERS)}, got {self.tracker!r}")
        if self.comfort_rule not in COMFORT_RULES:
            raise ValueError(f"comfort_rule must be one of {', '.join(COMFORT_RULES)}, got "
                             f"{self.comfort_rule!r}")
        steps = self.speed_dt_s / NAVSIM_DT_S  # NAVSIM tracks and filters on a 0.1 s grid
        if self.tracker == "navsim_lqr" and (abs(steps - round(steps)) > 1e-9
                                             or round(steps) < 1):
            raise ValueError(f"tracker 'navsim_lqr' needs Δ (speed_dt_s) to be a multiple of "
                             f"NAVSIM's {NAVSIM_DT_S} s, got {self.speed_dt_s}")
        if self.comfort_rule != "paper" and self.dt_us != round(NAVSIM_DT_S * 1e6):
            raise ValueError(f"comfort_rule {self.comfort_rule!r} needs Δ (speed_dt_s) = "
                             f"NAVSIM's {NAVSIM_DT_S} s, got {self.speed_dt_s}")

    def _check_horizon(self) -> None:
        """The bounds of the scored horizon (module constants above)."""
        lo, hi = SPEED_DT_RANGE_S
        if not lo <= self.speed_dt_s <= hi:
            raise ValueError(f"speed_dt_s (Δ) must lie in [{lo}, {hi}] s, got {self.speed_dt_s}")
        if self.num_speed > MAX_NUM_SPEED:
            raise ValueError(f"num_speed (Ns) must be <= {MAX_NUM_SPEED}, got {self.num_speed}")
        if self.num_speed * self.dt_us > round(MAX_HORIZON_S * 1e6):
            raise ValueError(f"the horizon Ns·Δ must be <= {MAX_HORIZON_S:g} s, got "
                             f"{self.num_speed} × {self.speed_dt_s} s")
        if not 1 <= self.num_path <= MAX_NUM_PATH:
            raise ValueError(f"num_path (Np) must lie in [1, {MAX_NUM_PATH}], got "
                             f"{self.num_path}")
        lo, hi = PATH_SPACING_RANGE_M
        if not lo <= self.path_spacing_m <= hi:
            raise ValueError(f"path_spacing_m must lie in [{lo}, {hi}] m, got "
                             f"{self.path_spacing_m}")

    @property
    def horizon_s(self) -> float:
        return self.num_speed * self.speed_dt_s

    @property
    def dt_us(self) -> int:
        return int(round(self.speed_dt_s * 1e6))

    def track_gap_limit_us(self, intervals_us) -> float:
        """Gap limit (µs) of a clip whose same-track observation intervals are
        ``intervals_us``: the explicit ``max_track_gap_s`` when set, else
        max(track_gap_min_s, track_gap_factor × median interval) (the minimum when no track
        has two observations). A float: compared as ``interval > limit``."""
        if self.max_track_gap_s is not None or len(intervals_us) == 0:
            return self.gap_limit_for_median_us(None)
        return self.gap_limit_for_median_us(
            float(np.median(np.asarray(intervals_us, dtype=np.float64))))

    def gap_limit_for_median_us(self, median_us: float | None) -> float:
        """:meth:`track_gap_limit_us` from the median interval (µs; None: no track has two
        observations), for callers that compute the median themselves."""
        if self.max_track_gap_s is not None:
            return float(round(self.max_track_gap_s * 1e6))
        floor = float(round(self.track_gap_min_s * 1e6))
        return floor if median_us is None else max(floor, self.track_gap_factor * median_us)

    @property
    def ttc_offsets_us(self) -> tuple[int, ...]:
        return tuple(int(round(o * 1e6)) for o in self.ttc_offsets_s)

    def as_dict(self) -> dict:
        """Every setting by name (a new dict; the TTC offsets as a list), except the extension
        settings (:data:`EXTENSION_SETTINGS`) left at their defaults. The fields are all scalars
        or tuples of scalars: a shallow copy is ``dataclasses.asdict``'s result."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in EXTENSION_SETTINGS or getattr(self, f.name) != f.default}
        d["ttc_offsets_s"] = list(self.ttc_offsets_s)
        return d

    def hash(self) -> str:
        """sha256 of the canonical JSON of all settings (and the protocol name); computed once
        per distinct configuration (it is frozen)."""
        return _config_hash(self)

    def __repr__(self) -> str:
        """Only the settings that differ from the defaults (``ProtocolConfig()`` for the
        paper's protocol), so ``help()`` on a function with a config default stays short."""
        changed = [f"{f.name}={getattr(self, f.name)!r}" for f in dataclasses.fields(self)
                   if getattr(self, f.name) != f.default]
        return f"ProtocolConfig({', '.join(changed)})"

    def replace(self, **changes) -> ProtocolConfig:
        return dataclasses.replace(self, **changes)


_HASHES: dict[tuple, str] = {}  # exact settings (type and repr of each) -> protocol hash


def _config_hash(config: ProtocolConfig) -> str:
    """Keyed by each setting's type and repr, not by ``==``: configurations that compare equal
    can still differ in their JSON (``kp=5`` and ``kp=5.0``, ``0.0`` and ``-0.0``), and the hash
    must not depend on which of them was hashed first."""
    key = tuple((type(v), repr(v)) for v in
                (getattr(config, f.name) for f in dataclasses.fields(config)))
    h = _HASHES.get(key)
    if h is None:
        blob = json.dumps({"protocol": PROTOCOL_NAME, **config.as_dict()}, sort_keys=True)
        h = hashlib.sha256(blob.encode()).hexdigest()
        if len(_HASHES) < 256:
            _HASHES[key] = h
    return h


DEFAULT = ProtocolConfig()
