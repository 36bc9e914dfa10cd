"""The backend interface itself: one set-up per worker, dynamic completion order, bounded
in-flight tasks, clear errors; and the progress bar on a terminal."""

from __future__ import annotations

import io
import os
import sys
import time

import pytest

from navsim_lite.errors import RunError
from navsim_lite.run import backends
from navsim_lite.run.progress import Progress

_STATE: dict = {}


def _init(tag: str, release: str | None = None) -> None:
    _STATE["inits"] = _STATE.get("inits", 0) + 1
    _STATE["tag"] = tag
    _STATE["release"] = release


def _task(x: int) -> tuple[int, int, int, str]:
    if x == 0:  # a heavy first task: it ends once the caller has another task's result
        deadline = time.monotonic() + 60.0
        while not os.path.exists(_STATE["release"]) and time.monotonic() < deadline:
            time.sleep(0.01)
    return x, os.getpid(), _STATE["inits"], _STATE["tag"]


def test_serial_backend():
    with backends.get_backend("serial") as b:
        out = list(b.map_unordered(_task, iter(range(1, 5)), _init, ("s",)))
    assert [o[0] for o in out] == [1, 2, 3, 4]
    assert all(o[1] == os.getpid() and o[3] == "s" for o in out)


@pytest.mark.parametrize("method", ["default", "spawn"])
def test_process_backend_sets_up_once_per_worker_and_schedules_dynamically(method, tmp_path):
    """Task 0 holds its worker until the caller has received some other task's result (a file
    the caller creates; task 0 gives up after 60 s, and then arrives first): a backend that
    waited for task 0 before handing out or returning the rest fails."""
    consumed = []
    release = tmp_path / "release"

    def tasks():
        for x in range(12):
            consumed.append(x)
            yield x

    b = backends.get_backend("process", 2)
    assert b.method in ("forkserver", "spawn")
    if method == "spawn":  # the platforms without forkserver (Windows)
        b = backends.ProcessBackend(2, method="spawn")
    seen = []
    with b:
        for x, pid, inits, tag in b.map_unordered(_task, tasks(), _init, ("p", str(release))):
            seen.append(x)
            release.touch()
            assert inits == 1 and tag == "p" and pid != os.getpid()
            assert len(consumed) - len(seen) <= b.window  # tasks are read lazily
    assert sorted(seen) == list(range(12))
    assert seen[0] != 0  # completion order: the held task 0 did not block the rest


def test_ray_backend_without_ray(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RunError, match=r"navsim-lite\[ray\]"):
        backends.get_backend("ray")


def test_unknown_backend():
    with pytest.raises(RunError, match="choose from serial, process, ray"):
        backends.get_backend("dask")


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_shows_rate_and_eta(monkeypatch):
    err = _Tty()
    monkeypatch.setattr(sys, "stderr", err)
    with Progress() as bar:
        bar.start(100, initial=40)  # 40 reused by a resumed run
        for _ in range(6):
            bar.update(10)
    text = err.getvalue()
    assert "100/100" in text and "obs" in text and "<" in text  # count, unit, ETA


def test_progress_quiet_when_disabled_or_not_a_terminal(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with Progress() as bar:
        bar.start(10)
        bar.update(10)
    monkeypatch.setattr(sys, "stderr", _Tty())
    with Progress(enabled=False) as bar:
        bar.update(3)
    assert err.getvalue() == "" and sys.stderr.getvalue() == ""


def test_ray_runs_get_absolute_paths_and_file_options(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    got = backends.worker_paths("ray", "preds.parquet", "data", None)
    assert got == (str(tmp_path / "preds.parquet"), str(tmp_path / "data"), None)
    assert backends.worker_paths("process", "data") == ("data",)
    opts = backends.worker_options("ray", {"vehicle_info": "v.yaml", "preset": "autoware"})
    assert opts == {"vehicle_info": str(tmp_path / "v.yaml"), "preset": "autoware"}
