"""Open any supported clip source with one reading interface.

``open_dataset(path, fmt="auto", **options)`` returns an object with ``clip_ids`` (sorted list of
str), ``iter_clips(clip_ids=None)`` (canonical :class:`~data_adapters.canonical.Clip` objects in
clip_id order, one at a time), ``read_clip(clip_id)``, ``fingerprint()`` (hex sha256 of the
inputs and reading options) and ``len()``: a :class:`CanonicalDataset`, a
:class:`~data_adapters.mcap.McapDataset` or a
:class:`~data_adapters.pai.dataset.PhysicalAIAVDataset`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from data_adapters.canonical import CanonicalDataset
from data_adapters.errors import InputError, lfs_pointer_error

FORMATS = ("canonical", "mcap", "physical-ai-av", "av2")
_DB3 = ("sqlite3 rosbag2 (.db3): convert it to MCAP with `ros2 bag convert -i BAG -o out.yaml` "
        "(out.yaml: storage_id: mcap), then read the MCAP")
_ALIASES = {"pai": "physical-ai-av", "physical_ai_av": "physical-ai-av", "parquet": "canonical",
            "argoverse2": "av2"}


def detect_format(path: str | os.PathLike) -> str:
    """``canonical`` (a directory with clips.parquet or clips/), ``mcap`` (a .mcap file, also
    whole-file compressed ``.mcap.zstd`` / ``.mcap.lz4``, a rosbag2 directory, or a directory
    holding such files), ``physical-ai-av`` (a directory with clip_index.parquet)."""
    from data_adapters.mcap.container import is_mcap_name  # the MCAP reader's own file-name rule
    p = Path(path)
    if p.is_file():
        lfs = lfs_pointer_error(str(p))
        if lfs is not None:
            raise lfs
        if is_mcap_name(p.name):
            return "mcap"
        if p.suffix == ".db3":
            raise InputError(_DB3, file=str(p))
        raise InputError("cannot tell the data format of this file (expected a .mcap file or "
                         "a dataset directory)", file=str(p))
    if not p.is_dir():
        raise InputError("data path does not exist", file=str(p))
    if (p / "clips.parquet").exists() or (p / "clips").is_dir():
        return "canonical"
    if (p / "clip_index.parquet").is_file():
        return "physical-ai-av"
    from data_adapters.av2 import looks_like_av2  # Argoverse 2: <root>/<split>/<log>/*.feather

    if looks_like_av2(p):
        return "av2"
    if any(is_mcap_name(f.name) for f in p.rglob("*.mcap*")):
        return "mcap"
    if next(p.glob("*.db3"), None) is not None or next(p.glob("*/*.db3"), None) is not None:
        raise InputError(_DB3, file=str(p))
    loose = next((f for pat in ("*.egomotion*.parquet", "*/*.egomotion*.parquet",
                                "*.obstacle.offline.parquet", "*/*.obstacle.offline.parquet")
                  for f in p.glob(pat)), None)
    if loose is not None:
        raise InputError("this looks like per-clip Physical AI AV files (e.g. "
                         f"{loose.name}; unpacked clips or NVIDIA's NCore per-clip layout), "
                         "which are not read: point at the root of the repository copy, with "
                         "clip_index.parquet and the chunk zips (docs/adapters.md)", file=str(p))
    raise InputError("cannot tell the data format of this directory: no clips.parquet "
                     "(canonical), clip_index.parquet (Physical AI AV), *.mcap files or "
                     "Argoverse 2 logs (<split>/<log_id>/city_SE3_egovehicle.feather)",
                     file=str(p))


def open_dataset(path: str | os.PathLike, fmt: str = "auto", **options: Any):
    """Open ``path`` as a clip source. ``fmt``: ``auto`` (see :func:`detect_format`),
    ``canonical``, ``mcap`` or ``physical-ai-av`` (alias ``pai``). ``options`` go to the
    format's reader (see McapDataset / PhysicalAIAVDataset); options of another format, or any
    option for a canonical dataset, raise TypeError. The map options of any format (``map``,
    ``map_origin``, ``map_projector``; :mod:`data_adapters.map_option`) give every clip the
    map of that file."""
    from data_adapters.map_option import WithMap, load_map, split_map_options

    options, map_opts = split_map_options(options)
    if map_opts:
        clip_map, files = load_map(map_opts)
        return WithMap(_open(path, fmt, options), clip_map, files, map_opts)
    return _open(path, fmt, options)


def _open(path: str | os.PathLike, fmt: str, options: dict[str, Any]):
    options = {k: parse_bool(k, v) if k in BOOL_OPTIONS else v for k, v in options.items()}
    name = _ALIASES.get(fmt, fmt)
    if name == "auto":
        name = detect_format(path)
    if name == "canonical":
        if options:
            raise TypeError(f"a canonical dataset takes no reading options: {sorted(options)}")
        return CanonicalDataset(path)
    if name == "mcap":
        from data_adapters.mcap import McapDataset
        return McapDataset(path, **options)
    if name == "physical-ai-av":
        from data_adapters.pai.dataset import PhysicalAIAVDataset
        return PhysicalAIAVDataset(path, **options)
    if name == "av2":
        from data_adapters.av2 import AV2Dataset
        return AV2Dataset(path, **options)
    raise ValueError(f"unknown data format {fmt!r} (choose auto, {', '.join(FORMATS)})")


# Reader options that are booleans (any reader); parsed strictly by :func:`parse_bool`.
BOOL_OPTIONS = ("allow_truncated", "labels", "strict", "skip_bad_files", "include_invalid")
_TRUE = ("true", "1", "yes")
_FALSE = ("false", "0", "no")


def parse_bool(key: str, value: Any) -> bool:
    """A boolean option: ``True``/``False``, 1/0, or (any case) true/false, 1/0, yes/no; anything
    else is an :class:`InputError` (``"False"`` must never turn an option on)."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
        return value.strip().lower() in _TRUE
    raise InputError(f"reader option {key}={value!r} is not a boolean (use true/false, 1/0 or "
                     f"yes/no)", field="--option")


def parse_options(pairs: list[str] | None) -> dict[str, Any]:
    """``["key=value", ...]`` from the command line → reader options. Values are read as JSON
    when they parse (numbers, true/false, objects such as ``vehicle={"length": 4.8, ...}``),
    else kept as strings. A key given twice is an InputError."""
    import json

    out: dict[str, Any] = {}
    for item in pairs or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"reader option '{item}' is not KEY=VALUE", field="--option")
        try:
            val = json.loads(raw)
        except ValueError:
            val = raw
        key = key.strip()
        if key in out:  # the last would win without a word
            raise InputError(f"reader option '{key}' is given twice", field="--option")
        out[key] = parse_bool(key, raw if isinstance(val, str) else val) \
            if key in BOOL_OPTIONS else val
    return out
