"""Which observations of a clip are scored: recorded ego sample times on a stride grid whose
egomotion (and, with ``labels="require"``, label coverage) spans the horizon."""

from __future__ import annotations

import numpy as np

from data_adapters.canonical import Clip

# The one default of ``observations``, ``baseline`` and the coverage of a run without a list
# (docs/protocol.md §7): every t0 with egomotion; NC/TTC may then be unavailable (with a reason).
LABELS_DEFAULT = "ignore"
SHORT_EGO = "egomotion shorter than history + horizon"
EGO_GAPS = "egomotion gaps longer than the largest allowed break every window"
# What to change when a reason removed every observation (the options of ``observations``,
# ``baseline`` and ``score --observations``).
_HINTS = {SHORT_EGO: "clips must hold at least history + horizon of egomotion "
                     "(--history-s, --horizon-s)",
          EGO_GAPS: "--max-ego-gap-s sets the largest gap between ego samples inside a window "
                    "(ego poses at 0.5 s keyframes with timing jitter need a little more than "
                    "0.5, e.g. --max-ego-gap-s 0.6)",
          "no obstacle labels": "--labels ignore scores egomotion-only clips (NC and TTC are "
                                "then unavailable)",
          "label coverage shorter than the horizon": "--labels ignore, or a smaller "
                                                     "--label-margin-s"}


def no_observations_message(reasons: dict[str, int], n_clips: int) -> str:
    """Why a dataset gave zero observations: each rule that removed clips, counted, and the
    option that changes it."""
    parts = [f"{n} clip(s): {why}" for why, n in sorted(reasons.items())]
    hints = [f"{why}: {_HINTS[why]}" for why in sorted(reasons) if why in _HINTS]
    return (f"no observation satisfies the coverage rules ({n_clips} clip(s); "
            f"{'; '.join(parts) or 'none'})" + (f". To change it: {' | '.join(hints)}"
                                              if hints else ""))


def observation_times(clip: Clip, *, stride_us: int = 500_000, horizon_us: int = 3_000_000,
                      history_us: int = 0, labels: str = LABELS_DEFAULT,
                      label_margin_us: int = 900_000,
                      max_ego_gap_us: int = 500_000) -> tuple[np.ndarray, str | None]:
    """Observation times t0_us (recorded ego sample times) of one clip, and why there are none
    (``None`` when some were found)."""
    if labels not in ("require", "ignore"):
        raise ValueError("labels must be 'require' or 'ignore'")
    if stride_us <= 0:
        raise ValueError("stride must be positive")
    t = np.asarray(clip.ego.t_us, dtype=np.int64)
    if t.size == 0:
        return t, "no egomotion"
    if labels == "require" and not clip.has_labels:
        return np.zeros(0, np.int64), "no obstacle labels"
    ok = (t - history_us >= t[0]) & (t + horizon_us <= t[-1])
    if not ok.any():
        return np.zeros(0, np.int64), SHORT_EGO
    gaps = np.flatnonzero(np.diff(t) > max_ego_gap_us)
    if gaps.size:
        g_lo, g_hi = t[gaps], t[gaps + 1]
        # a window [a, b] is broken by a gap (g_lo, g_hi) when g_lo < b and g_hi > a
        a, b = t - history_us, t + horizon_us
        k = np.searchsorted(g_lo, b, side="left")  # gaps with g_lo < b are gaps[:k]
        # among those, the latest-ending one decides; g_hi is increasing with g_lo
        last_hi = np.where(k > 0, g_hi[np.maximum(k - 1, 0)], np.iinfo(np.int64).min)
        ok &= ~(last_hi > a)
    if not ok.any():
        return np.zeros(0, np.int64), EGO_GAPS
    if labels == "require":
        ok &= (t >= clip.label_t_min_us) & \
              (t + horizon_us + label_margin_us <= clip.label_t_max_us)
        if not ok.any():
            return np.zeros(0, np.int64), "label coverage shorter than the horizon"
    tv = t[ok]
    k0 = -(-int(tv[0]) // stride_us)  # ceil
    k1 = int(tv[-1]) // stride_us
    if k1 < k0 - 1:
        return np.zeros(0, np.int64), "no grid point inside the covered span"
    grid = np.arange(k0 - 1, k1 + 2, dtype=np.int64) * stride_us
    j = np.clip(np.searchsorted(tv, grid), 1, tv.size - 1) if tv.size > 1 else \
        np.zeros(grid.size, dtype=np.int64)
    if tv.size > 1:
        left, right = tv[j - 1], tv[j]
        pick = np.where(np.abs(grid - left) <= np.abs(right - grid), left, right)
    else:
        pick = np.full(grid.size, tv[0])
    half_dt = float(np.median(np.diff(t))) / 2 if t.size > 1 else 0.0
    keep = np.abs(pick - grid) <= min(half_dt, stride_us / 2)
    out = np.unique(pick[keep])
    if out.size == 0:
        return out, "no recorded sample near a grid point"
    return out, None
