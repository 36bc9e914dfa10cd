"""Runs that cannot be put side by side without a warning (docs/reports.md#mixed-runs).

``report`` and ``compare`` refuse runs that are not comparable — another protocol (hash), or
other data: other clips, labels or ego vehicle — unless ``--allow-mixed``; then every affected
table carries a marker naming what differs. Also the per-run coverage and plausibility notes
the reports print at the top."""

from __future__ import annotations

from data_adapters.errors import InputError
from reports.loading import Run

PROTOCOL_KEYS = ("num_speed", "speed_dt_s", "num_path", "path_spacing_m")


def _protocol_diff(runs: list[Run]) -> str:
    ps = [r.summary.get("protocol") or {} for r in runs]
    keys = sorted({k for p in ps for k in p if len({repr(q.get(k)) for q in ps}) > 1},
                  key=lambda k: (k not in PROTOCOL_KEYS, k))
    return ", ".join(f"{k} " + " vs ".join(str(p.get(k)) for p in ps) for k in keys[:4])


def mixed_reasons(runs: list[Run]) -> list[str]:
    """What makes the runs not comparable, by the one rule of ``report`` and ``compare``: the
    same protocol (hash), and the same data — the same clips (and their egomotion), the same
    obstacle labels and the same ego vehicle (summary.json ``data_content``). A run without
    ``data_content`` (an older navsim-lite) is compared by its dataset's file fingerprint."""
    out = []
    hashes = [str(r.summary.get("protocol_hash")) for r in runs]
    if len(set(hashes)) > 1:
        out.append("protocol hashes differ (" + ", ".join(
            f"{r.name}: {h[:12]}" for r, h in zip(runs, hashes)) + "; " +
            _protocol_diff(runs) + ")")
    return out + _data_reasons(runs)


def _data_reasons(runs: list[Run]) -> list[str]:
    contents = [r.summary.get("data_content") for r in runs]
    if not all(isinstance(c, dict) for c in contents):
        fps = [str(((r.summary.get("inputs") or {}).get("data") or {}).get("fingerprint"))
               for r in runs]
        if len(set(fps)) == 1:
            return []
        old = ", ".join(r.name for r, c in zip(runs, contents) if not isinstance(c, dict))
        each = ", ".join(f"{r.name}: {f[:12]}" for r, f in zip(runs, fps))
        return [f"datasets differ (file fingerprints {each}; "
                f"{old} carry no data_content (an older navsim-lite), so the files are "
                f"compared, not the clips: rescore them to compare by content)"]
    if len({c.get("clips") for c in contents}) > 1:
        return ["they scored different clips (or the same clips with other egomotion: " +
                ", ".join(f"{r.name}: {c.get('n_clips')} clip(s)" for r, c in zip(runs, contents))
                + "): another dataset, or predictions that leave clips out"]
    if len({c.get("labels") for c in contents}) > 1:
        return ["the obstacle labels differ on the same clips (label rows or label spans: "
                "another conversion or label source)"]
    if len({c.get("vehicle") for c in contents}) > 1:
        return ["the ego vehicles differ (" + ", ".join(
            f"{r.name}: {_vehicles(c.get('vehicles'))}" for r, c in zip(runs, contents)) + ")"]
    if all("map" in c for c in contents) and len({c["map"] for c in contents}) > 1:
        return ["the maps differ on the same clips (another map file or map source, or a run "
                "scored without a map: " + ", ".join(
                    f"{r.name}: {_map_text(r)}" for r in runs) + ")"]
    return []


def _map_text(run: Run) -> str:
    m = run.summary.get("map")
    ids = m.get("map_ids") if isinstance(m, dict) else None
    return "no map" if not ids else ", ".join(str(i) for i in ids[:3]) + (
        " …" if len(ids) > 3 else "")


def _vehicles(vs) -> str:
    """``length × width m, wheelbase ... m`` of each distinct vehicle of a run."""
    shown = [("none" if v is None else f"{v[0]:g} × {v[1]:g} m, wheelbase {v[2]:g} m, rear "
              f"axle to centre {v[3]:g} m") for v in vs or []]
    return " / ".join(shown) or "?"


def mixed_marker(runs: list[Run]) -> str | None:
    why = mixed_reasons(runs)
    return None if not why else "MIXED RUNS, not comparable: " + "; ".join(why)


def check_mixed(runs: list[Run], allow: bool, command: str) -> list[str]:
    """Refuse runs that are not comparable unless ``allow``; returns the marker lines (empty
    when comparable)."""
    why = mixed_reasons(runs)
    if why and not allow:
        raise InputError(f"the runs are not comparable (runs compare when they share the "
                         f"protocol, the clips, the labels, the ego vehicle and the map): "
                         f"{'; '.join(why)}. Pass --allow-mixed to show them side by side "
                         f"anyway (every table is then marked)")
    return why


def coverage_percent(run: Run) -> float | None:
    """Share (%) of the run's listed observations that have a prediction; None without an
    observation list (the predictions define the set)."""
    s = run.summary
    c = s.get("coverage")
    if isinstance(c, dict) and c.get("list") == "implied":  # no list: see implied_note
        return None
    if isinstance(c, dict) and c.get("percent") is not None:
        return float(c["percent"])
    obs = s.get("observations")
    if isinstance(obs, dict) and obs.get("n_listed"):
        n = int(obs["n_listed"])
        return 100.0 * (n - int(obs.get("n_missing") or 0)) / n
    return None


def notes(runs: list[Run]) -> list[str]:
    """Warnings shown above the tables: coverage below 100 % and plausibility flags."""
    out = []
    for r in runs:
        c = coverage_percent(r)
        if c is not None and c < 100.0:
            cv = r.summary.get("coverage") or {}
            how = {"fail": "scored as failed", "skip": "left out"}.get(cv.get("missing"),
                                                                        "left out")
            out.append(f"{r.name}: coverage {c:.1f} % of the listed observations "
                       f"({cv.get('n_missing', '?')} without a prediction, {how})")
        implied = implied_note(r)
        if implied:
            out.append(f"{r.name}: {implied}")
        out += [f"{r.name}: {why}" for why in plausibility_flags(r)]
    return out


def implied_note(run: Run) -> str | None:
    """A run without an observation list whose predictions miss observations the data implies
    (summary.json ``coverage`` with ``list`` = ``implied``, docs/protocol.md#9-coverage)."""
    c = run.summary.get("coverage")
    if not isinstance(c, dict) or c.get("list") != "implied":
        return None
    pct = c.get("percent")
    gone = c.get("n_clips_without_predictions") or 0
    if (pct is None or pct >= 100.0) and not gone:
        return None
    share = "n/a" if pct is None else f"{pct:.1f} %"
    return (f"no observation list: the predictions cover {share} of the observations the "
            f"data implies on their clips ({c.get('n_missing')} without a prediction), and "
            f"{gone} of {c.get('n_clips')} clip(s) have none")


WORLD_FRAME = ("the predictions look like world-frame coordinates (first waypoints far from "
               "the ego); these scores are meaningless")


def plausibility_flags(run: Run) -> list[str]:
    """Why a run's figures may be meaningless: the plausibility checks that fired (its
    ``summary.json`` ``plausibility`` block)."""
    p = run.summary.get("plausibility") or {}
    return ([WORLD_FRAME] if p.get("world_frame") else []) + \
        [f"plausibility: {w}" for w in p.get("warnings") or []]
