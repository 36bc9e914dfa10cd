"""``navsim-lite convert``: MCAP logs, a Physical AI AV copy or Argoverse 2 logs → canonical
dataset (or canonical → MCAP), clip by clip, so memory is bounded by the largest clip."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from data_adapters.canonical import write_dataset
from data_adapters.errors import InputError
from data_adapters.sources import FORMATS, parse_options
from navsim_lite.errors import RunError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "convert", help="convert MCAP logs, a Physical AI AV copy or Argoverse 2 logs to a "
                        "canonical dataset",
        description="Convert a clip source to the canonical Parquet dataset (default) or to one "
                    "MCAP file per clip (--to mcap). Streams clip by clip.")
    p.add_argument("src", metavar="SRC", help="source: .mcap file or folder, Physical AI AV "
                                               "root, Argoverse 2 dataset root / split / log "
                                               "folder, or canonical dataset directory")
    p.add_argument("--from", dest="src_format", default="auto",
                   choices=("auto", *FORMATS, "pai"), help="source format (default: detect)")
    p.add_argument("--to", dest="dst_format", default="canonical",
                   choices=("canonical", "mcap"), help="output format (default: canonical)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--clips", nargs="+", metavar="ID", help="convert only these clip ids")
    p.add_argument("--limit", type=int, metavar="N", help="convert only the first N clips")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                   help="reader option, repeatable (MCAP: preset=auto|navsim|nuscenes|foxglove|"
                        "autoware, pose_topic, state_topic, tf_topic, tf_static_topic, "
                        "obstacles_topic, world_frame, rig_frame, label_key, duplicate_ids, "
                        "vehicle, vehicle_info, clip_defaults, allow_truncated, skip_bad_files; "
                        "Physical AI AV: egomotion, labels, velocity_frame, split, splits, "
                        "clips, include_invalid, strict; Argoverse 2: vehicle=L,W,WB,LR; any "
                        "source: map=lanelet2_map.osm or log_map_archive_*.json, map_origin="
                        "LAT,LON, map_projector=map_projector_info.yaml). Values are JSON when "
                        "they parse; see docs/adapters.md.")
    p.add_argument("--skip-bad-files", action="store_true",
                   help="MCAP folders: leave out files that fail to read, listing each and "
                        "why (default: stop at the first bad file)")
    p.add_argument("--strict", action="store_true",
                   help="Argoverse 2: a log missing a file is an error (default: skipped, "
                        "with the reason); Physical AI AV: a label row that cannot be used is "
                        "an error (default: dropped and counted per clip)")
    p.add_argument("--mcap-encoding", choices=("json", "protobuf"), default="json",
                   help="--to mcap: message encoding (default json)")
    p.add_argument("--box-frame", choices=("world", "rig"), default="world",
                   help="--to mcap: frame of the obstacle cubes (default world, lossless)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.set_defaults(func=run)


def open_source(path: str, fmt: str, option_pairs: list[str] | None):
    """open_dataset with command-line reader options; bad options are one clear line."""
    from navsim_lite.run.pipeline import open_dataset as open_with_options

    return open_with_options(path, fmt, parse_options(option_pairs))


def _progress(it, total: int, desc: str):
    from tqdm import tqdm

    return tqdm(it, total=total, desc=desc, unit="clip", disable=not sys.stderr.isatty(),
                file=sys.stderr)


def print_source_report(src, command: str) -> None:
    """What an adapter assumed, skipped and dropped (Argoverse 2: vehicle default, skipped logs,
    duplicate egomotion stamps), on stderr; nothing for sources without a report."""
    report = getattr(src, "conversion_report", None)
    if report is None:
        return
    for line in report():
        print(f"navsim-lite {command}: {line}", file=sys.stderr)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Reader warnings (MCAP: a skipped file, split track ids) as one line each on stderr."""
    print(f"navsim-lite convert: warning: {message}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("always", UserWarning)
        warnings.showwarning = _one_line_warning
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    options = list(args.option or [])
    if args.strict:
        options.append("strict=true")
    if args.skip_bad_files:
        options.append("skip_bad_files=true")
    src = open_source(args.src, args.src_format, options)
    ids = list(src.clip_ids)
    if args.clips:
        unknown = sorted(set(args.clips) - set(ids))
        if unknown:
            raise InputError(f"unknown clip ids: {', '.join(unknown[:5])}", file=args.src,
                             field="--clips")
        wanted = set(args.clips)
        ids = [c for c in ids if c in wanted]
    if args.limit is not None:
        ids = ids[: max(args.limit, 0)]
    if not ids:
        raise RunError("no clips to convert")
    out = Path(args.out)
    clips = _progress(src.iter_clips(ids), len(ids), "convert")
    if args.dst_format == "canonical":
        if (out / "clips.parquet").exists() and not args.overwrite:
            raise RunError(f"{out} already holds a dataset (use --overwrite)")
        n = write_dataset(out, _uniform_attrs(clips))
    else:
        n = _write_mcap(clips, out, args)
    print_source_report(src, "convert")
    print(f"wrote {n} clip(s) as {args.dst_format} to {out}")
    return 0


def _uniform_attrs(clips):
    """The clips table's extra columns come from the first clip: later clips get None for a
    missing one, and extra ones are dropped with one warning (sources may mix attrs)."""
    keys = None
    warned = False
    for clip in clips:
        if keys is None:
            keys = list(clip.attrs)
        else:
            extra = sorted(set(clip.attrs) - set(keys))
            if extra and not warned:
                print(f"navsim-lite convert: warning: clip '{clip.clip_id}' has attributes "
                      f"{extra} that the first clip lacks; they are not kept", file=sys.stderr)
                warned = True
            clip.attrs = {k: clip.attrs.get(k) for k in keys}
        yield clip


def _write_mcap(clips, out: Path, args: argparse.Namespace) -> int:
    from data_adapters import mcap

    if args.mcap_encoding == "protobuf" and not mcap.protobuf_available()[1]:
        raise RunError("--mcap-encoding protobuf needs mcap-protobuf-support and "
                       "foxglove-schemas-protobuf (pip install both)")
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    written: dict[str, str] = {}
    warned = False
    for clip in clips:
        if clip.map is not None and not warned:
            warned = True
            print("navsim-lite convert: warning: MCAP files carry no map; convert to the "
                  "canonical layout to keep it (docs/adapters.md)", file=sys.stderr)
        name = mcap.file_name_for(clip.clip_id)  # unique and reversible; the id is inside
        dst = out / name
        if name in written:  # only two ids with one shortened name and hash could get here
            raise RunError(f"clips '{written[name]}' and '{clip.clip_id}' map to one file "
                           f"name {name}")
        written[name] = clip.clip_id
        if dst.exists() and not args.overwrite:
            raise RunError(f"{dst} exists (use --overwrite)")
        mcap.write_clip(clip, dst, encoding=args.mcap_encoding, box_frame=args.box_frame)
        n += 1
    return n
