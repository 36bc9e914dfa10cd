"""A map given to any clip source with ``-o map=PATH`` (docs/adapters.md, "A map for any
source"): a Lanelet2 / Autoware ``.osm`` (with ``map_origin`` or ``map_projector`` where its
nodes have no ``local_x``/``local_y``) or an Argoverse 2 ``log_map_archive_*.json``. The map is
read once when the source is opened and given to every clip, replacing any map the source has;
a clip whose ego poses it does not come near is an error naming the map file."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from data_adapters.canonical import Clip, ClipMap
from data_adapters.canonical.map_geometry import check_map_frame, map_bounds
from data_adapters.errors import InputError
from data_adapters.hashing import update_with_file

MAP_OPTIONS = ("map", "map_origin", "map_projector")


def split_map_options(options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the reader's own options, the map options)."""
    return ({k: v for k, v in options.items() if k not in MAP_OPTIONS},
            {k: v for k, v in options.items() if k in MAP_OPTIONS})


def load_map(opts: dict[str, Any]) -> tuple[ClipMap | None, list[Path]]:
    """The map of ``map=`` (None when the file holds none) and the files read."""
    from data_adapters import projection

    if "map" not in opts:
        raise InputError(f"{' and '.join(sorted(opts))} given without map=PATH",
                         field="--option")
    for k in ("map", "map_projector"):
        if k in opts and not str(opts[k]).strip():
            raise InputError(f"{k}= is empty: give the file", field=k)
    path = Path(str(opts["map"]))
    if not path.is_file():
        raise InputError("map file does not exist", file=str(path), field="map")
    files = [path]
    if path.suffix == ".json":
        if len(opts) > 1:
            raise InputError("an Argoverse 2 map takes no map_origin or map_projector",
                             file=str(path), field="map")
        from data_adapters.av2_map import read_av2_map
        return read_av2_map(path), files
    if path.suffix != ".osm":
        raise InputError("map files are Lanelet2 .osm or Argoverse 2 .json", file=str(path),
                         field="map")
    from data_adapters.lanelet2 import read_lanelet2_map

    if "map_origin" in opts and "map_projector" in opts:
        raise InputError("give map_origin or map_projector, not both", field="map_origin")
    projector = None
    if "map_origin" in opts:
        projector = projection.origin_projector(*projection.parse_origin(opts["map_origin"]))
    elif "map_projector" in opts:
        files.append(Path(str(opts["map_projector"])))
        projector = projection.projector_from_yaml(files[-1])
    return read_lanelet2_map(path, projector), files


class WithMap:
    """A clip source (any reader) whose clips all carry one map. Everything but reading clips
    and the fingerprint is the wrapped reader's."""

    def __init__(self, inner, clip_map: ClipMap | None, files: list[Path],
                 options: dict[str, Any]) -> None:
        self.inner, self.map, self.map_files_read = inner, clip_map, files
        self.map_options = options
        self._bounds = None if clip_map is None else map_bounds(clip_map)

    def __getattr__(self, name: str):
        if name.startswith("__") or name == "inner":  # (copy and pickle probe before init)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def __len__(self) -> int:
        return len(self.inner)

    def iter_clips(self, clip_ids: Iterable[str] | None = None) -> Iterator[Clip]:
        for clip in self.inner.iter_clips(clip_ids):
            yield self._with_map(clip)

    def read_clip(self, clip_id: str) -> Clip:
        return self._with_map(self.inner.read_clip(clip_id))

    def _with_map(self, clip: Clip) -> Clip:
        if self.map is not None:
            check_map_frame(self.map, clip.ego.x, clip.ego.y, self._bounds)
        clip.map = self.map
        return clip

    def map_files(self) -> list[Path]:
        """The files of the map option (for pinning a run's inputs)."""
        return list(self.map_files_read)

    def fingerprint(self) -> str:
        """sha256 over the source's fingerprint, the map options and the map files."""
        h = hashlib.sha256(self.inner.fingerprint().encode())
        h.update(repr(sorted((k, str(v)) for k, v in self.map_options.items())).encode())
        for f in self.map_files_read:
            update_with_file(h, f)
        return h.hexdigest()

    def conversion_report(self) -> list[str]:
        inner = getattr(self.inner, "conversion_report", None)
        lines = list(inner()) if inner is not None else []
        m = self.map
        lines.append(f"map: {self.map_files_read[0]} for every clip: " + (
            "no map (the file holds no element)" if m is None else
            f"{len(m.areas)} drivable area(s), {len(m.lanes)} lane(s)"))
        return lines
