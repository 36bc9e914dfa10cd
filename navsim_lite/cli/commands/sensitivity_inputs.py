"""What ``navsim-lite sensitivity`` needs of a finished run to rescore it: the inputs its
``summary.json`` names, checked against their recorded fingerprints."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from data_adapters.sources import parse_options
from metrics.config import ProtocolConfig
from navsim_lite.errors import RunError
from navsim_lite.run.files.outputs import config_from_dict
from navsim_lite.run.files.parts import file_sha256


@dataclass(frozen=True)
class RecordedRun:
    """A finished run and the inputs it was scored from (paths as recorded: relative ones are
    relative to the directory the run was scored from)."""

    path: Path
    preds: str
    preds_sha256: str
    data: str
    fingerprint: str
    data_format: str
    data_options: dict | None
    observations: str | None
    observations_sha256: str | None
    missing: str
    engine: str
    config: ProtocolConfig


def _score_flags(command: list | None) -> argparse.Namespace | None:
    """The recorded ``score`` command's arguments (its reader settings), parsed with the
    ``score`` command's own parser; None when the run was written by another command."""
    if not command or "score" not in command[:3]:
        return None
    from navsim_lite.cli.commands import score

    parser = argparse.ArgumentParser(add_help=False)
    score.add_parser(parser.add_subparsers(dest="command"))
    rest = [str(c) for c in command[command.index("score"):]]
    try:
        return parser.parse_known_args(rest)[0]
    except SystemExit:
        return None


def _summary(run_dir: Path) -> dict:
    p = run_dir / "summary.json"
    if not p.is_file():
        raise RunError(f"{run_dir}: no summary.json (not a finished `navsim-lite score` run)")
    try:
        s = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise RunError(f"{p}: cannot read it ({exc})") from None
    if not isinstance(s, dict) or not isinstance(s.get("inputs"), dict):
        raise RunError(f"{p}: no inputs recorded (written by another tool?)")
    return s


def _part(s: dict, key: str, path: Path, kind: type | tuple = dict):
    """``s[key]`` when it is of ``kind`` (None when absent or null); RunError naming the
    summary and the key otherwise (a hand-edited or foreign summary.json)."""
    v = s.get(key)
    if v is not None and not isinstance(v, kind):
        raise RunError(f"{path}: '{key}' is a {type(v).__name__}, not what navsim-lite score "
                       f"writes (edited by hand or written by another tool?)")
    return v


def recorded_run(run_dir: str | Path) -> RecordedRun:
    """The run in ``run_dir`` and its inputs, from its summary.json. RunError naming the
    summary where a recorded field has the wrong type, the engine is unknown or the protocol
    settings do not give the recorded protocol hash."""
    from navsim_lite.engines import ENGINES

    d = Path(run_dir)
    s = _summary(d)
    where = d / "summary.json"
    ins = s["inputs"]
    preds, data = _part(ins, "preds", where) or {}, _part(ins, "data", where) or {}
    if not preds.get("path") or not data.get("path"):
        raise RunError(f"{where}: its inputs do not name the predictions and the data")
    flags = _score_flags(_part(s, "command", where, list))
    obs = _part(s, "observations", where) or {}
    engine = s.get("engine") or "fast"
    if engine not in ENGINES:
        raise RunError(f"{where}: engine {engine!r} is not one of {', '.join(ENGINES)}")
    config = config_from_dict(_part(s, "protocol", where) or {})
    if config.hash() != s.get("protocol_hash"):
        raise RunError(f"{where}: its protocol settings give the protocol hash "
                       f"{config.hash()[:12]}, but it records {str(s.get('protocol_hash'))[:12]}"
                       f" (protocol settings missing or edited): rescore the run itself first")
    return RecordedRun(
        d, str(preds["path"]), str(preds.get("sha256")), str(data["path"]),
        str(data.get("fingerprint")), getattr(flags, "data_format", None) or "auto",
        parse_options(getattr(flags, "option", None)), obs.get("path"), obs.get("sha256"),
        (_part(s, "coverage", where) or {}).get("missing") or "error", engine, config)


def _changed(run: RecordedRun, what: str, path: str, recorded: str, now: str | None) -> str:
    now_text = "it is not there" if now is None else f"sha256 {now[:12]} now"
    return (f"run {run.path}: its {what} {path} changed since it was scored (recorded "
            f"{recorded[:12]}, {now_text}); a variant must rescore exactly the run's inputs: "
            f"rescore the run itself first (paths are relative to the directory it was scored "
            f"from)")


def check_inputs(run: RecordedRun, fingerprints: dict) -> None:
    """Refuse (RunError) when the predictions, the data or the observation list differ from
    what the run recorded. ``fingerprints`` caches the datasets' fingerprints by source."""
    from navsim_lite.run.worker import open_dataset

    sha = file_sha256(run.preds) if Path(run.preds).is_file() else None
    if sha != run.preds_sha256:
        raise RunError(_changed(run, "predictions file", run.preds, run.preds_sha256, sha))
    if run.observations is not None:
        o = file_sha256(run.observations) if Path(run.observations).is_file() else None
        if o != run.observations_sha256:
            raise RunError(_changed(run, "observation list", run.observations,
                                    str(run.observations_sha256), o))
    key = (run.data, run.data_format, json.dumps(run.data_options, sort_keys=True))
    if key not in fingerprints:
        if not Path(run.data).exists():
            raise RunError(_changed(run, "data", run.data, run.fingerprint, None))
        fingerprints[key] = open_dataset(run.data, run.data_format,
                                         run.data_options).fingerprint()
    if fingerprints[key] != run.fingerprint:
        raise RunError(_changed(run, "data", run.data, run.fingerprint, fingerprints[key]))


def finished_under(target: Path, run: RecordedRun, config: ProtocolConfig) -> bool:
    """``target`` holds a finished run of ``run``'s inputs under ``config`` (reused)."""
    p = target / "summary.json"
    if not p.is_file():
        return False
    try:
        s = json.loads(p.read_text())
        ins = s["inputs"]
        return (s.get("protocol_hash") == config.hash() and s.get("engine") == run.engine
                and ins["preds"]["sha256"] == run.preds_sha256
                and ins["data"]["fingerprint"] == run.fingerprint
                and (s.get("observations") or {}).get("sha256") == run.observations_sha256)
    except (OSError, ValueError, KeyError, TypeError):
        return False
