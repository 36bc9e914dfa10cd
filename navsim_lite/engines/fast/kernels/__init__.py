"""Compiled kernels of the fast engine (numba ``@njit(cache=True)``), split by concern:

- :mod:`.rollout`: the whole rollout (pure pursuit, PID + kinematic-bicycle substeps);
- :mod:`.boxes`: obstacle boxes interpolated at the times the metrics need, in the ego frame;
- :mod:`.tracks`: a clip's obstacle rows in track order, with the broad phase's bounding boxes;
- :mod:`.broad_phase`: the ego's sweep and the tracks that can reach it;
  :mod:`.contacts`: SAT contacts, NC and the TTC projections;
- :mod:`.comfort`: Savitzky–Golay kinematics and the four comfort checks;
- :mod:`.ego`: the ego at t0, the recorded future (expert waypoints, ADE/FDE);
  :mod:`.path`: the path ground truth; :mod:`.progress`: EP's projection onto the recorded path;
- :mod:`.map_grid`: the per-map index (grids, slabs, fine cells) and point in polygon;
  :mod:`.map_terms`: DAC and DDC over it;
- :mod:`.checks`: the run's checks (plausibility flags, the self-detection distance test), on
  the ego of :mod:`.ego`.

Each kernel is a plain loop over observations, and inside it the protocol step by step for ONE
observation, with the reference's floating-point operations in the reference's order (no
fastmath, ``error_model="numpy"``), so decisions and facts are bit-identical to
``engines/reference.py``. Trigonometric functions are the C library's on both sides (the
reference calls ``math`` where numpy's vectorised versions would differ in the last bit).

The loops over observations are plain loops (several share scratch arrays from one observation
to the next), compiled without ``parallel=True``: runs scale out with worker processes of one
thread each (docs/runs.md), and threads inside a worker would only compete with them; the
benchmark's per-core figures measure exactly that.

The compiled code is cached (``cache=True``) in a folder keyed by the source: numba checks only
the file that defines a function, not the helpers it calls from other files (``contacts.py``
calls ``boxes.py``), so a cache keyed file by file would keep running an edited helper's old
code. Here the key is a hash of every Python file of the package that mentions numba (wherever
it lies, found by its text), with the numba and Python versions; compiled code goes to
``<base>/kernels-<hash[:16]>/``, where the base is ``NUMBA_CACHE_DIR`` when the user sets it,
else ``$XDG_CACHE_HOME/navsim-lite/numba`` (default ``~/.cache/navsim-lite/numba``).
``NUMBA_CACHE_DIR`` and ``numba.config.CACHE_DIR`` are set to that folder before any kernel
module is imported (numba's ``UserProvidedCacheLocator`` reads ``config.CACHE_DIR`` when a
``cache=True`` function is defined; with it set numba never uses the in-tree ``__pycache__``
locator). Worker processes inherit the variable and derive the same folder from its base.
Folders of older sources are left in place (several checkouts or installs may share one base,
each using its own folder); deleting the base reclaims them (about 4 MB each).
"""

from __future__ import annotations

import hashlib
import os
import re
import sys
import tempfile
from pathlib import Path

_MENTIONS_NUMBA = re.compile(rb"\b(numba|njit)\b")
_HASH_FOLDER = re.compile(r"kernels-[0-9a-f]{16}")


def user_cache_dir() -> Path:
    """The per-user base of the kernel cache (XDG_CACHE_HOME aware)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "navsim-lite" / "numba"


def source_hash(package_dir: Path) -> str:
    """sha256 (hex) over the numba and Python versions and, in path order, the relative path
    and bytes of every ``.py`` file under ``package_dir`` whose text mentions numba or njit."""
    import numba

    h = hashlib.sha256(f"numba {numba.__version__}\npython {sys.version}\n".encode())
    for path in sorted(package_dir.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        data = path.read_bytes()
        if _MENTIONS_NUMBA.search(data):
            h.update(path.relative_to(package_dir).as_posix().encode() + b"\0")
            h.update(hashlib.sha256(data).digest())
    return h.hexdigest()


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def cache_dir(package_dir: Path) -> Path:
    """The kernel cache folder for the package's sources: ``<base>/kernels-<hash[:16]>``. A
    ``NUMBA_CACHE_DIR`` that is such a folder already (inherited from the parent process)
    names its base; an unwritable base falls back to the system's temporary directory (where
    numba would otherwise fall back to the source-keyed in-tree cache)."""
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        base = Path(user)
        if _HASH_FOLDER.fullmatch(base.name):
            base = base.parent
    else:
        base = user_cache_dir()
    path = base / f"kernels-{source_hash(package_dir)[:16]}"
    if not _writable(path):
        path = Path(tempfile.gettempdir()) / f"navsim-lite-numba-{os.getuid()}" / path.name
    return path


def _choose_cache_dir() -> None:
    from numba.core import config

    package_dir = Path(sys.modules[__name__.partition(".")[0]].__file__).resolve().parent
    path = str(cache_dir(package_dir))
    # both, so numba's config reload (on a change of any NUMBA_ variable) keeps the folder
    os.environ["NUMBA_CACHE_DIR"] = path
    config.CACHE_DIR = path


_choose_cache_dir()
