"""``doctor --data [--preds P]``: expert replay scored on a sample of the user's clips (it should
sit near the ceiling), why observations are skipped or unavailable, ego self-detections, and
with ``--preds`` how much of the data the predictions cover and whether they look like
ego-frame waypoints."""

from __future__ import annotations

import argparse
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from navsim_lite.cli.commands.doctor_labels import sample_ids
from navsim_lite.errors import RunError

if TYPE_CHECKING:
    from navsim_lite.cli.commands.doctor import Report

# Expert replay on real data: below these it is not "near the ceiling" (NAVSIM's human
# PDMS is ~94; the recorded driver can be uncomfortable or close in on a lead, but rarely).
CEILING = {"nc": 99.0, "comfort": 95.0, "pdms": 85.0}
ADE_EXPERT_MAX_M = 0.05


@dataclass
class _Replay:
    """Expert replay over the sampled clips: what was found per clip, and its predictions."""
    why_none: Counter[str] = field(default_factory=Counter)  # clips without observations
    why_none_labels: Counter[str] = field(default_factory=Counter)  # ... with label coverage
    n_labels: int = 0  # clips with obstacle labels
    n_map: int = 0  # clips with a map (docs/adapters.md, "The map table")
    n_obs: int = 0
    n_obs_labels: int = 0  # observations with label coverage
    cids: list[str] = field(default_factory=list)  # one per prediction row
    ts: list[np.ndarray] = field(default_factory=list)  # per clip: t0_us
    ps: list[np.ndarray] = field(default_factory=list)  # per clip: path waypoints
    ss: list[np.ndarray] = field(default_factory=list)  # per clip: speed waypoints
    self_dets: dict[str, list[tuple[str, str, int]] | None] = field(default_factory=dict)
    # why the reader dropped label rows of a clip (Physical AI AV), None where it dropped none
    drops: dict[str, str | None] = field(default_factory=dict)


def _options(args: argparse.Namespace) -> dict:
    """The reader options of ``-o KEY=VALUE`` (the same syntax as ``score`` and ``convert``)."""
    from data_adapters.sources import parse_options

    return parse_options(getattr(args, "option", None))


def check_data(rep: Report, args: argparse.Namespace) -> None:
    """The ``--data`` section (and ``--preds``, once the expert replay scored)."""
    from metrics.config import DEFAULT
    from navsim_lite.run.pipeline import open_dataset

    print(f"expert replay on {args.data}")
    ds = open_dataset(args.data, args.data_format, _options(args))
    ids = list(ds.clip_ids)
    if not ids:
        rep.check(False, "dataset has clips", "it has none")
        return
    sample = sample_ids(ids, args.max_clips)
    rep.info(f"{len(ids)} clip(s); checking {len(sample)}")
    cfg = DEFAULT
    replay = _expert_replay(ds, sample, cfg)
    _coverage_section(rep, replay, sample)
    self_detection_section(rep, replay.self_dets)
    t0 = np.concatenate(replay.ts) if replay.ts else np.zeros(0, np.int64)
    if t0.size == 0:
        rep.check(False, "expert replay has observations to score",
                  "none: every clip is too short or its egomotion has gaps — a score over this "
                  "data would be over zero observations")
        return
    if _score_expert(rep, args, replay, t0, cfg) and args.preds:
        check_preds(rep, args, ds, set(sample),
                    dict_expert(replay.cids, t0, np.concatenate(replay.ss)))


def _expert_replay(ds, sample: list[str], cfg) -> _Replay:
    """Observation times (labels ignored and required), self-detections and expert replay
    predictions of each sampled clip."""
    from navsim_lite.protocol.observations import observation_times
    from navsim_lite.tools.baselines import predict_clip

    h_us = cfg.num_speed * cfg.dt_us
    r = _Replay()
    for clip in ds.iter_clips(clip_ids=sample):
        r.self_dets[clip.clip_id] = found_self_detections(clip, cfg)
        r.drops[clip.clip_id] = clip.attrs.get("labels_dropped_reason")
        r.n_labels += bool(clip.has_labels)
        r.n_map += clip.map is not None
        t_ign, why = observation_times(clip, horizon_us=h_us, labels="ignore")
        if why:
            r.why_none[why] += 1
        t_req, why2 = observation_times(clip, horizon_us=h_us, labels="require")
        if why2:
            r.why_none_labels[why2] += 1
        r.n_obs += t_ign.size
        r.n_obs_labels += t_req.size
        t, p, s = predict_clip(clip, "expert", t_ign, cfg)
        r.cids += [clip.clip_id] * len(t)
        r.ts.append(t)
        r.ps.append(p)
        r.ss.append(s)
    return r


def _coverage_section(rep: Report, r: _Replay, sample: list[str]) -> None:
    """Labels, observations, label coverage and label rows the reader dropped."""
    rep.check(r.n_labels == len(sample), "clips with obstacle labels",
              f"{r.n_labels} of {len(sample)} (without labels NC and TTC are unavailable, "
              f"never 1)", warn=True)
    rep.check(not r.why_none, "clips with observations (egomotion covers t0..t0+3 s)",
              f"{len(sample) - sum(r.why_none.values())} of {len(sample)}"
              + ("; without: " + ", ".join(f"{why} ({n})"
                                           for why, n in r.why_none.most_common())
                 if r.why_none else ""), warn=bool(r.n_obs))
    rep.check(r.n_obs_labels == r.n_obs, "observations with label coverage of t0..t0+3.9 s",
              f"{r.n_obs_labels} of {r.n_obs}"
              + ("; clips short of it: " + ", ".join(f"{w} ({n})" for w, n in
                                                    r.why_none_labels.most_common())
                 if r.why_none_labels else ""), warn=True)
    rep.info(f"clips with a map: {r.n_map} of {len(sample)}"
             + ("" if r.n_map else " (the map terms DAC and DDC are unavailable without one; "
                "-o map=lanelet2_map.osm gives one)"))
    hit = {c: why for c, why in r.drops.items() if why}
    if hit:
        rep.check(False, "label rows dropped by the reader", f"in {len(hit)} of {len(r.drops)} "
                  f"clip(s), e.g. {min(hit)}: {hit[min(hit)]} (docs/adapters.md)", warn=True)


def _score_expert(rep: Report, args: argparse.Namespace, r: _Replay, t0: np.ndarray,
                  cfg) -> bool:
    """Score the expert replay on the user's data and report its figures; False when the
    scoring run failed."""
    from data_adapters.predictions import write_predictions
    from navsim_lite.run.pipeline import score

    with tempfile.TemporaryDirectory(prefix="navsim-lite-doctor-") as tmp:
        tmp = Path(tmp)
        write_predictions(tmp / "expert.parquet", r.cids, t0, np.concatenate(r.ps),
                          np.concatenate(r.ss), model="expert", speed_dt_s=cfg.speed_dt_s,
                          path_spacing_m=cfg.path_spacing_m)
        try:
            res = score(tmp / "expert.parquet", args.data, tmp / "out",
                        data_format=args.data_format, data_options=_options(args),
                        backend="process", workers=max(1, args.workers))
        except RunError as exc:
            rep.check(False, "expert replay scores", str(exc))
            return False
        _expert_figures(rep, res.summary)
    return True


def _expert_figures(rep: Report, s: dict) -> None:
    """Skips, unavailable reasons and the expert's figures against the ceiling."""
    rep.info(f"{s['n_observations']} expert observations, {s['n_scored']} scored")
    if s["skipped"]:
        rep.check(False, "observations skipped", ", ".join(
            f"{r} ({c})" for r, c in s["skipped"].items()), warn=True)
    for m, reasons in s["unavailable"].items():
        if reasons:
            rep.info(f"{m} unavailable: " + ", ".join(f"{r} ({c})"
                                                     for r, c in reasons.items()))
    for m, floor in CEILING.items():
        v = s[m]
        rep.check(v is not None and v >= floor, f"expert {m.upper()} near the ceiling",
                  "unavailable on every observation" if v is None else
                  f"{v:.2f} (expect >= {floor:.0f}; valid on {s['n_valid'][m]})", warn=True)
    ade = s["ade_speed"]
    rep.check(ade is not None and ade <= ADE_EXPERT_MAX_M, "expert ADE (speed) is ~0",
              "n/a" if ade is None else f"{ade:.3f} m (a large value means the time "
                                        f"stamps or poses are inconsistent)")


def found_self_detections(clip, cfg) -> list[tuple[str, str, int]] | None:
    """(track id, class, rows) of each self-detection track of the clip (None: not checked)."""
    from navsim_lite.protocol.selfdetect import self_detection_tracks

    ids = self_detection_tracks(clip, cfg)
    if not ids:
        return ids
    o = clip.obstacles
    out = []
    for tid in ids:
        rows = o.track_id.astype(str) == tid
        classes, counts = np.unique(o.label_class[rows].astype(str), return_counts=True)
        out.append((tid, str(classes[np.argmax(counts)]), int(rows.sum())))
    return out


def self_detection_section(rep: Report, found: dict, show: int = 10) -> None:
    """Tracks that the scorer removes as the ego's own box (docs/protocol.md, "Ego
    self-detections"), by clip."""
    print("ego self-detections (removed before scoring; docs/protocol.md)")
    checked = {c: v for c, v in found.items() if v is not None}
    hit = {c: v for c, v in checked.items() if v}
    n = sum(len(v) for v in hit.values())
    rep.check(True, "tracks on the ego's own box",
              f"{n} track(s) removed on {len(hit)} of {len(checked)} clip(s)"
              + (f"; {len(found) - len(checked)} clip(s) without vehicle geometry not "
                 f"checked (the scorer skips them)" if len(checked) < len(found) else ""))
    for c in sorted(hit)[:show]:
        rep.info(f"{c}: " + ", ".join(f"{t} ({cls}, {k} rows)" for t, cls, k in hit[c]))
    if len(hit) > show:
        rep.info(f"… and {len(hit) - show} more clip(s)")


def dict_expert(cids, t0, speed) -> dict:
    return {(c, int(t)): speed[i] for i, (c, t) in enumerate(zip(cids, t0))}


def check_preds(rep: Report, args, ds, sample: set, expert: dict) -> None:
    from data_adapters.predictions import read_predictions

    print(f"predictions {args.preds}")
    p = read_predictions(args.preds)
    known = set(ds.clip_ids)
    pc = [str(c) for c in p.clip_id]
    unknown = Counter(c for c in pc if c not in known)
    rep.check(not unknown, "prediction clip ids are in the dataset",
              f"{sum(unknown.values())} of {len(pc)} rows name unknown clips, e.g. "
              f"{', '.join(sorted(unknown)[:3])}" if unknown else f"{len(pc)} rows")
    if len(unknown) == len(set(pc)):
        rep.check(False, "predictions cover the data", "they cover none of it: wrong dataset, "
                                                      "or clip ids renamed?")
        return
    covered = len(set(pc) & known)
    rep.info(f"predictions cover {covered} of {len(known)} clip(s)")
    hit = len(expert.keys() & set(zip(pc, p.t0_us.tolist())))
    rep.check(hit == len(expert), "predictions cover the observations the data implies",
              f"{hit} of {len(expert)} on the checked clips"
              + (f" ({100.0 * hit / len(expert):.1f} %): without --observations, score "
                 f"averages over the predicted ones only" if hit < len(expert) else ""),
              warn=True)
    d, n_key = [], 0
    speed = p.speed  # all rows (doctor checks a sample-sized file)
    for i, (c, t) in enumerate(zip(pc, p.t0_us.tolist())):
        e = expert.get((c, int(t)))
        if e is None:
            continue
        n_key += 1  # the key matches whatever the waypoint count
        if e.shape == speed[i].shape:
            d.append(float(np.mean(np.hypot(*(speed[i] - e).T))))
    from data_adapters.errors import InputError
    from navsim_lite.checks.protocol_lock import resolve_protocol

    try:  # the same lock score applies
        resolve_protocol(p)
        lock_issue = ""
    except InputError as exc:
        lock_issue = f"{exc}; or convert them with import-preds"
    rep.check(not lock_issue, "predictions follow the paper's protocol (Ns = 30 at 0.1 s, "
              "Np = 30 at 1 m)", lock_issue, warn=True)
    in_sample = sum(1 for c in pc if c in sample)
    rep.check(n_key > 0 or in_sample == 0, "prediction t0s are observation times",
              f"{n_key} of {in_sample} rows on the checked clips match an expert observation "
              f"(clip_id, t0_us)", warn=True)
    _plausibility(rep, p, ds, sample)
    if d:
        med = float(np.median(d))
        rep.check(med < 20.0, "predictions look like ego-frame waypoints",
                  f"median distance to the expert's speed waypoints {med:.2f} m"
                  + (" — world-frame coordinates, or a different time base?" if med >= 20
                     else ""), warn=True)


def _plausibility(rep: Report, p, ds, sample: set) -> None:
    """The plausibility checks of ``score`` on the predictions of the checked clips."""
    from metrics.config import DEFAULT
    from navsim_lite.checks import plausibility as pl

    if p.num_speed != DEFAULT.num_speed or p.num_path != DEFAULT.num_path:
        return  # another protocol: the lock above says so
    cfg = DEFAULT.replace(speed_dt_s=p.speed_dt_s, path_spacing_m=p.path_spacing_m)
    cids = np.array([str(c) for c in p.clip_id], dtype=object)
    acc = None
    for clip in ds.iter_clips(clip_ids=sorted(set(cids.tolist()) & sample)):
        idx = np.flatnonzero(cids == clip.clip_id)
        idx = idx[np.argsort(p.t0_us[idx], kind="stable")]
        path, speed = p.waypoints(idx)
        flags = pl.observation_flags(clip, p.t0_us[idx], path, speed, cfg)
        acc = pl.count_flags(clip.clip_id, p.t0_us[idx], flags, acc)
    block = pl.merge_counts([acc])
    if not block:
        return
    rep.check(not block["warnings"] and not block["world_frame"],
              "predictions pass the plausibility checks (docs/protocol.md#10-plausibility-checks)",
              f"{block['n_checked']} observations checked" if not block["warnings"] else
              ("WORLD-FRAME coordinates? " if block["world_frame"] else "") +
              "; ".join(block["warnings"]))  # scores of such predictions mean nothing
