"""Pinning a run's inputs (docs/runs.md, "Inputs are pinned").

The coordinator hashes the predictions file and the dataset once, at the start; the waypoints
and the clips are read again later (by the coordinator and by every worker). So that no part is
ever scored from a file other than the one that was hashed, each input file's identity — size,
modification time (ns) and inode — is recorded *before* it is hashed and checked again after
hashing, before every later read of the predictions, after every part's clip reads, and
before the outputs are assembled. A file that changed is an :class:`InputError` naming it;
nothing is scored from it. Each part records the digest of the identities it read.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from data_adapters.errors import InputError


def input_files(data, data_path: str | os.PathLike,
                exclude: str | os.PathLike | None = None) -> list[Path]:
    """The files a dataset reads: its own list where the reader has one
    (``input_files()``), else every file under ``data_path`` except hidden ones (names
    starting with ``.``, e.g. a download cache) and those under ``exclude`` (a run's own
    ``--out`` inside the data folder)."""
    files = getattr(data, "input_files", None)
    extra = [Path(f) for f in getattr(data, "map_files", list)()]  # a map given with -o map=
    if callable(files):
        return [Path(f) for f in files()] + extra
    p = Path(data_path)
    if p.is_file():
        return [p] + extra
    skip = None if exclude is None else os.path.realpath(exclude)
    out = []
    for dirpath, dirnames, filenames in os.walk(p):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and (
            skip is None or os.path.realpath(os.path.join(dirpath, d)) != skip))
        out += [Path(dirpath) / f for f in sorted(filenames) if not f.startswith(".")]
    return out + extra


def identity(path: str | os.PathLike) -> list[int]:
    """[size, mtime_ns, inode] of a file (raises InputError when it is gone)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError("input file disappeared during the run", file=str(path)) from None
    return [st.st_size, st.st_mtime_ns, st.st_ino]


def snapshot(files) -> dict[str, list[int]]:
    return {str(f): identity(f) for f in files}


def check_snapshot(snap: dict[str, list[int]], when: str) -> None:
    """Raise :class:`InputError` naming the first file whose identity differs from ``snap``."""
    for f, want in snap.items():
        got = identity(f)
        if got != want:
            what = "size" if got[0] != want[0] else (
                "modification time" if got[1] != want[1] else "inode (replaced)")
            raise InputError(f"input file changed {when} ({what} differs from when it was "
                             f"hashed); nothing was scored from the changed file: rerun once "
                             f"the inputs are final", file=f)


def digest(snap: dict[str, list[int]]) -> str:
    return hashlib.sha256(json.dumps(snap, sort_keys=True).encode()).hexdigest()
