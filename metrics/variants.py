"""Named protocol variants (docs/protocol.md#13-protocol-variants): each a documented,
one-at-a-time difference to :class:`metrics.config.ProtocolConfig`, hashed like any setting.

Plain data: a variant is a name, what it changes, the settings it sets and its docs anchor.
A variant whose settings this ``ProtocolConfig`` does not have is listed but not usable
(:func:`missing_settings`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from metrics.config import ProtocolConfig

DOC = "docs/protocol.md"


@dataclass(frozen=True)
class Variant:
    """One named variant: ``changes`` are ProtocolConfig settings by name."""

    name: str
    description: str
    changes: Mapping[str, Any]
    anchor: str  # heading anchor in docs/protocol.md

    @property
    def docs(self) -> str:
        return f"{DOC}#{self.anchor}"


VARIANTS: tuple[Variant, ...] = (
    Variant("navsim-lqr", "NAVSIM's LQR tracker on the kinematic bicycle instead of pure "
            "pursuit + PID", {"tracker": "navsim_lqr"}, "navsim-lqr"),
    Variant("navsim-comfort-v1", "NAVSIM v1 comfort (its thresholds and checks) instead of the "
            "paper's", {"comfort_rule": "navsim_v1"},
            "navsim-comfort-v1-and-navsim-comfort-v2"),
    Variant("navsim-comfort-v2", "NAVSIM v2 comfort, with the recorded 1.5 s history",
            {"comfort_rule": "navsim_v2"},
            "navsim-comfort-v1-and-navsim-comfort-v2"),
    Variant("stopped-ego-not-at-fault", "a contact while the ego is stopped is not at fault "
            "(NAVSIM, nuPlan)", {"stopped_ego_not_at_fault": True}, "stopped-ego-not-at-fault"),
    Variant("ep-moving-only", "EP unavailable unless the recorded ego moved >= 2 m over the "
            "horizon", {"ep_min_recorded_motion_m": 2.0}, "ep-moving-only"),
    Variant("ep-from-origin", "EP measured from the t0 origin instead of the first simulated "
            "pose", {"ep_start": "origin"}, "settings-a-user-already-has"),
    Variant("ttc-horizon-0.6", "TTC projections up to 0.6 s instead of 0.9 s",
            {"ttc_offsets_s": (0.0, 0.3, 0.6)}, "settings-a-user-already-has"),
    Variant("substeps-10", "10 rollout substeps per waypoint interval instead of 5",
            {"substeps": 10}, "settings-a-user-already-has"),
    Variant("lookahead-3m", "pure-pursuit minimum lookahead 3 m instead of 2 m",
            {"min_lookahead_m": 3.0}, "settings-a-user-already-has"),
    Variant("stopped-speed-0.05", "stopped below 0.05 m/s (nuPlan's threshold) instead of "
            "0.005 m/s", {"stopped_speed_mps": 0.05}, "settings-a-user-already-has"),
)
BY_NAME: dict[str, Variant] = {v.name: v for v in VARIANTS}
_FIELDS = frozenset(f.name for f in dataclasses.fields(ProtocolConfig))


def missing_settings(variant: Variant) -> list[str]:
    """The settings of ``variant`` that this ProtocolConfig does not have (empty: usable)."""
    return [k for k in variant.changes if k not in _FIELDS]


def available() -> list[Variant]:
    """The registered variants this ProtocolConfig can express."""
    return [v for v in VARIANTS if not missing_settings(v)]


def get(name: str) -> Variant:
    """The usable variant ``name``; ValueError naming the known ones otherwise."""
    v = BY_NAME.get(name)
    if v is None:
        raise ValueError(f"unknown protocol variant '{name}' (known: "
                         f"{', '.join(x.name for x in available())}; see navsim-lite variants)")
    missing = missing_settings(v)
    if missing:
        raise ValueError(f"protocol variant '{name}' needs the setting(s) "
                         f"{', '.join(missing)}, which this navsim-lite does not have")
    return v


def combined_changes(names: Iterable[str], fixed: Mapping[str, Any] | None = None
                     ) -> dict[str, Any]:
    """The settings of the variants ``names`` together; ValueError when two of them (or one of
    them and ``fixed``, settings given explicitly) set one setting to different values."""
    out: dict[str, Any] = {}
    owner: dict[str, str] = {k: "the command line" for k in fixed or {}}
    values: dict[str, Any] = dict(fixed or {})
    for name in names:
        for k, val in get(name).changes.items():
            if k in values and values[k] != val:
                raise ValueError(f"protocol variant '{name}' sets {k} = {val!r}, but "
                                 f"{owner[k]} sets it to {values[k]!r}")
            values[k], owner[k] = val, f"variant '{name}'"
            out[k] = val
    return out


def apply(config: ProtocolConfig, names: Iterable[str]) -> ProtocolConfig:
    """``config`` with the variants ``names`` applied (see :func:`combined_changes`)."""
    return config.replace(**combined_changes(names))


def matching(config: ProtocolConfig) -> list[str]:
    """The registered variants whose every setting ``config`` has (the names a run's summary
    records)."""
    return [v.name for v in available()
            if all(getattr(config, k) == val for k, val in v.changes.items())]
