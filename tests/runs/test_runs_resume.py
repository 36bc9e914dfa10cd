"""Results travel as part files: a run killed with SIGKILL mid-way resumes and gives the same
bytes as an uninterrupted run; an exception in one part is reported with its clip, keeps the
other parts and exits non-zero, and the rerun resumes; merge refuses mismatched parts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pytest

from data_adapters.canonical import CanonicalDataset
from navsim_lite.cli import main
from navsim_lite.run.files.parts import read_part_file
from navsim_lite.tools.baselines import write_baseline
from navsim_lite.tools.synthetic import SCENARIOS, write_synthetic_dataset

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    data = root / "data"
    write_synthetic_dataset(data, scenarios=SCENARIOS, repeats=2, duration_s=8.0)
    preds = root / "expert.parquet"
    write_baseline(CanonicalDataset(data), "expert", preds)
    ref, fast = root / "ref", root / "fast"
    assert main(["score", str(preds), "--data", str(data), "--out", str(ref), "--quiet",
                 "--backend", "serial", "--engine", "reference"]) == 0
    assert main(["score", str(preds), "--data", str(data), "--out", str(fast), "--quiet",
                 "--backend", "serial"]) == 0
    return {"root": root, "data": data, "preds": preds, "ref": ref, "fast": fast}


def _stable(d: Path) -> dict:
    s = json.loads((d / "summary.json").read_text())
    s.pop("timings_s")
    s.pop("command")
    return s


def _same(a: Path, b: Path) -> None:
    for f in ("scores.parquet", "failures.parquet"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert _stable(a) == _stable(b)


def _done_parts(out: Path) -> list[Path]:
    return sorted(out.glob("parts/*/*.scores.arrow"))


def _cmd(env, out, *extra):
    return [sys.executable, "-m", "navsim_lite.cli", "score", str(env["preds"]), "--data",
            str(env["data"]), "--out", str(out), "--quiet", "--engine", "reference",
            "--part-size", "1", *extra]


@pytest.mark.integration
def test_kill_9_mid_run_then_resume_gives_same_bytes(env, tmp_path):
    out = tmp_path / "out"
    pyenv = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(REPO), os.environ.get("PYTHONPATH", "")])}
    # its own session, so SIGKILL reaches the coordinator and its pool workers alike
    proc = subprocess.Popen(_cmd(env, out, "--backend", "process", "--workers", "2"),
                            env=pyenv, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while len(_done_parts(out)) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    n_total = len(SCENARIOS) * 2
    n_done = len(_done_parts(out))
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    print(f"killed with {n_done} of {n_total} parts done")
    assert 2 <= n_done < n_total
    assert not (out / "scores.parquet").exists() and not (out / "summary.json").exists()

    r = subprocess.run(_cmd(env, out, "--backend", "serial"), env=pyenv, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "resumed: reused" in r.stderr
    reused = int(r.stderr.split("reused ")[1].split()[0])
    assert reused >= n_done - 2  # parts being written at the kill may be redone, never trusted
    _same(env["ref"], out)
    assert main(["verify", str(out)]) == 0


def test_exception_in_one_part(env, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    bad = "stopped_lead_001"
    monkeypatch.setenv("NAVSIM_LITE_FAIL_CLIP", bad)
    argv = ["score", str(env["preds"]), "--data", str(env["data"]), "--out", str(out),
            "--quiet", "--part-size", "1"]
    rc = main([*argv, "--backend", "process", "--workers", "2"])
    err = capsys.readouterr().err
    assert rc != 0
    assert f"clip '{bad}'" in err and "1 of 22 part(s) failed" in err and "resume" in err
    assert len(err.strip().splitlines()) == 1
    assert not (out / "scores.parquet").exists()
    done = _done_parts(out)
    assert len(done) == 21  # every other part kept its results
    monkeypatch.delenv("NAVSIM_LITE_FAIL_CLIP")
    assert main([*argv, "--backend", "serial"]) == 0
    assert "reused 21 of 22" in capsys.readouterr().err
    _same(env["fast"], out)


def test_rerun_of_a_finished_run_reuses_everything(env, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["score", str(env["preds"]), "--data", str(env["data"]), "--out", str(out),
            "--quiet", "--backend", "serial", "--part-size", "30"]
    assert main(argv) == 0
    first = (out / "scores.parquet").read_bytes()
    capsys.readouterr()
    assert main(argv) == 0
    assert "reused" in capsys.readouterr().err
    assert (out / "scores.parquet").read_bytes() == first


def test_changed_settings_do_not_reuse_parts(env, tmp_path, capsys):
    out = tmp_path / "out"
    base = ["score", str(env["preds"]), "--data", str(env["data"]), "--out", str(out),
            "--quiet", "--backend", "serial"]
    assert main(base) == 0
    # another run key in the same --out is refused (docs/runs.md) unless --overwrite, which
    # replaces the other run's parts instead of reusing them
    assert main([*base, "--ep-start", "origin"]) == 2
    assert "holds parts of another run" in capsys.readouterr().err
    assert main([*base, "--ep-start", "origin", "--overwrite"]) == 0
    assert "reused" not in capsys.readouterr().err
    assert len(list(out.glob("parts/*"))) == 1  # the other run key's folder is gone
    s = json.loads((out / "summary.json").read_text())
    assert s["protocol"]["ep_start"] == "origin"


def test_tampered_part_is_redone(env, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["score", str(env["preds"]), "--data", str(env["data"]), "--out", str(out),
            "--quiet", "--backend", "serial", "--part-size", "30"]
    assert main(argv) == 0
    first = (out / "scores.parquet").read_bytes()
    f = next(p for p in sorted(out.glob("parts/*/*.failures.arrow"))
             if read_part_file(p).num_rows)
    t = read_part_file(f)  # a row fewer: a readable part file that no longer matches its
    sink = pa.BufferOutputStream()  # checksum
    with pa.ipc.new_file(sink, t.schema) as w:
        w.write_table(t.slice(0, t.num_rows - 1))
    f.write_bytes(sink.getvalue().to_pybytes())
    capsys.readouterr()
    assert main(argv) == 0
    n = len(_done_parts(out))
    assert f"reused {n - 1} of {n}" in capsys.readouterr().err
    assert (out / "scores.parquet").read_bytes() == first


# --------------------------------------------------------------------------------------------
# merge refuses what does not belong together


def _shard(env, out, i, n, *extra):
    assert main(["score", str(env["preds"]), "--data", str(env["data"]), "--out", str(out),
                 "--quiet", "--backend", "serial", "--shard", f"{i}/{n}", *extra]) == 0


def _merge_error(capsys, *dirs, out) -> str:
    rc = main(["merge", *map(str, dirs), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert not (out / "scores.parquet").exists()
    return err


def test_merge_refuses_mismatched_settings(env, tmp_path, capsys):
    _shard(env, tmp_path / "a", 0, 2)
    _shard(env, tmp_path / "b", 1, 2, "--ep-start", "origin")
    err = _merge_error(capsys, tmp_path / "a", tmp_path / "b", out=tmp_path / "m")
    assert "different runs" in err and "protocol_hash" in err


def test_merge_refuses_other_predictions(env, tmp_path, capsys):
    other = tmp_path / "cv.parquet"
    write_baseline(CanonicalDataset(env["data"]), "constant_velocity", other)
    _shard(env, tmp_path / "a", 0, 2)
    assert main(["score", str(other), "--data", str(env["data"]), "--out",
                 str(tmp_path / "b"), "--quiet", "--backend", "serial", "--shard", "1/2"]) == 0
    err = _merge_error(capsys, tmp_path / "a", tmp_path / "b", out=tmp_path / "m")
    assert "preds_sha256" in err


def test_merge_refuses_incomplete_or_duplicate_shards(env, tmp_path, capsys):
    _shard(env, tmp_path / "a", 0, 3)
    _shard(env, tmp_path / "b", 2, 3)
    err = _merge_error(capsys, tmp_path / "a", tmp_path / "b", out=tmp_path / "m")
    assert "shard(s) 1/3 missing" in err
    _shard(env, tmp_path / "c", 0, 2)
    err = _merge_error(capsys, tmp_path / "a", tmp_path / "c", out=tmp_path / "m")
    assert "shard counts differ" in err


def test_merge_refuses_a_tampered_part(env, tmp_path, capsys):
    for i in range(2):
        _shard(env, tmp_path / f"s{i}", i, 2)
    f = sorted((tmp_path / "s1").glob("parts/*/*.failures.arrow"))[0]
    f.write_bytes(f.read_bytes() + b"x")
    err = _merge_error(capsys, tmp_path / "s0", tmp_path / "s1", out=tmp_path / "m")
    assert str(f.name.replace(".failures", ".scores")) in err and "does not match" in err


def test_merge_of_an_unfinished_shard(env, tmp_path, capsys):
    d = tmp_path / "empty"
    d.mkdir()
    err = _merge_error(capsys, d, out=tmp_path / "m")
    assert "no shard manifest" in err


def test_failed_rerun_leaves_no_stale_outputs(env, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    argv = ["score", str(env["preds"]), "--data", str(env["data"]), "--out", str(out),
            "--quiet", "--backend", "serial"]
    assert main(argv) == 0
    monkeypatch.setenv("NAVSIM_LITE_FAIL_CLIP", "straight_000")
    assert main([*argv, "--ep-start", "origin", "--overwrite"]) == 2
    assert "clip 'straight_000'" in capsys.readouterr().err
    for f in ("summary.json", "scores.parquet", "failures.parquet"):
        assert not (out / f).exists(), f


@pytest.mark.integration
def test_ctrl_c_prints_no_worker_traceback_and_resumes(env, tmp_path):
    """Ctrl-C reaches the whole process group: only the coordinator reports it (one line, no
    worker's KeyboardInterrupt traceback), and a rerun resumes to the same bytes."""
    pyenv = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(REPO), os.environ.get("PYTHONPATH", "")])}
    for attempt in range(3):  # on a loaded machine the run may finish before the signal
        out = tmp_path / f"out{attempt}"
        proc = subprocess.Popen(_cmd(env, out, "--backend", "process", "--workers", "2"),
                                env=pyenv, start_new_session=True, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while not _done_parts(out) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        try:
            os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        except ProcessLookupError:
            pass  # the whole group has already exited
        err = proc.communicate(timeout=120)[1]
        if proc.returncode != 0:
            break
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "interrupted" in err and "rerun the same command to resume" in err, err
    r = subprocess.run(_cmd(env, out, "--backend", "serial"), env=pyenv, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "resumed: reused" in r.stderr, r.stderr
    _same(env["ref"], out)
