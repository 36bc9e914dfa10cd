"""``navsim-lite sensitivity RUN_DIR... --variants NAME... --out DIR``: rescore finished runs
under named protocol variants and report whether their ranking survives
(docs/protocol.md#13-protocol-variants; the analysis: ``reports.sensitivity``)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from navsim_lite.cli.commands.common import int_in, seed, write_output
from navsim_lite.cli.commands.report import add_slice_options, check_slice_coverage
from navsim_lite.cli.commands.sensitivity_inputs import (
    RecordedRun,
    check_inputs,
    finished_under,
    recorded_run,
)
from navsim_lite.errors import RunError
from navsim_lite.run.backends import BACKENDS

_SUFFIX_FORMAT = {".html": "html", ".htm": "html", ".md": "md"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sensitivity", help="rescore runs under protocol variants: is the ranking robust?",
        description="Rescore finished runs (their recorded predictions, data and observation "
                    "list, checked against the recorded fingerprints) under each named "
                    "protocol variant into OUT/<variant>/<run>, then report per variant each "
                    "run's PDMS and sub-scores, the ranking, Kendall's tau-b against the base "
                    "protocol, the pairs that flip and, for each, a paired bootstrap saying "
                    "which order is significant (docs/protocol.md#13-protocol-variants). "
                    "Finished variant runs are reused on a rerun.")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="result directories of navsim-lite score, all under one protocol")
    p.add_argument("--variants", nargs="+", metavar="NAME", default=None,
                   help="variants to apply one at a time (names or comma-separated lists; "
                        "default: every variant navsim-lite variants lists as available)")
    p.add_argument("--out", required=True, metavar="DIR", help="where the variant runs go")
    p.add_argument("--format", choices=("text", "md", "html"), default=None,
                   help="report format (default: from --report's suffix, else text)")
    p.add_argument("--report", metavar="PATH",
                   help="write the report here (default: stdout; html: OUT/sensitivity.html, "
                        "the HTML report of the base runs with 'Is this ranking robust?')")
    add_slice_options(p, "also per slice:")
    p.add_argument("--resamples", type=int_in(1, 1_000_000), default=2000,
                   help="bootstrap resamples (default 2000)")
    p.add_argument("--seed", type=seed, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--backend", choices=BACKENDS, default="serial",
                   help="where each variant run is scored (default: this process; small runs "
                        "are faster without a pool)")
    p.add_argument("--workers", type=int_in(1, 4096), default=None,
                   help="worker processes / Ray actors of the process or Ray backend")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def variant_names(given: list[str] | None) -> list[str]:
    """The variants asked for (comma-separated lists split), checked; every available one
    when none is given."""
    from metrics import variants

    if given is None:
        return [v.name for v in variants.available()]
    names = [n.strip() for g in given for n in g.split(",") if n.strip()]
    if not names:
        raise RunError("--variants: no variant named (navsim-lite variants lists them)")
    for n in names:
        try:
            variants.get(n)
        except ValueError as exc:
            raise RunError(f"--variants: {exc}") from None
    if len(set(names)) != len(names):
        raise RunError("--variants: a variant is named twice")
    return names


def _run_names(runs: list[RecordedRun]) -> list[str]:
    """Each run's folder under OUT/<variant>/: its directory name (made unique)."""
    names = [r.path.resolve().name for r in runs]
    return [n if names.count(n) == 1 else f"{n}-{i}" for i, n in enumerate(names)]


def rescore(runs: list[RecordedRun], names: list[str], out: Path, args,
            log) -> dict[str, list[Path]]:
    """Each run under each variant (its own settings plus the variant's), reusing finished
    ones; returns the variant run folders by variant, in the order of ``runs``."""
    from metrics import variants
    from navsim_lite.run.pipeline import score

    fingerprints: dict = {}
    for r in runs:
        check_inputs(r, fingerprints)
    folders = _run_names(runs)
    done: dict[str, list[Path]] = {}
    for name in names:
        done[name] = []
        for r, folder in zip(runs, folders):
            cfg = variants.apply(r.config, [name])
            target = out / name / folder
            done[name].append(target)
            if finished_under(target, r, cfg):
                log(f"{name}/{folder}: reused")
                continue
            t = time.perf_counter()
            res = score(r.preds, r.data, target, engine=r.engine, base_config=cfg,
                        data_format=r.data_format, data_options=r.data_options,
                        command=args.argv, backend=args.backend, workers=args.workers,
                        observations=r.observations, missing=r.missing, overwrite=True)
            log(f"{name}/{folder}: {res.stats['observations']} observations scored "
                f"({time.perf_counter() - t:.1f} s)")
    return done


def _check_one_protocol(runs: list[RecordedRun]) -> None:
    hashes = {r.config.hash() for r in runs}
    if len(hashes) > 1:
        raise RunError("the runs were scored under different protocols (their protocol "
                       "hashes differ): a ranking compares runs under one protocol")


def _new_to_the_runs(names: list[str], run: RecordedRun, args) -> list[str]:
    """The variants that change the runs' protocol: one the runs were already scored under
    would rescore them unchanged and report a ranking that "survives" it. Named with
    --variants, that is an error; of the default list, it is left out with a note."""
    from metrics import variants

    already = [n for n in names if n in variants.matching(run.config)]
    if already and args.variants is not None:
        raise RunError(f"--variants: the runs were scored under variant '{already[0]}' "
                       f"already (their protocol has its settings): rescoring under it "
                       f"changes nothing")
    if already and not args.quiet:
        print(f"navsim-lite sensitivity: left out {', '.join(already)}: the runs were scored "
              f"under it already", file=sys.stderr)
    names = [n for n in names if n not in already]
    if not names:
        raise RunError("no protocol variant is available in this build that the runs were "
                       "not scored under already")
    return names


def run(args: argparse.Namespace) -> int:
    from reports.loading import load_run, load_runs
    from reports.sensitivity import analyse
    from reports.sensitivity_render import render
    from reports.slicing import Slicer, parse_edges, read_clip_attrs

    names = variant_names(args.variants)
    fmt = args.format or (_SUFFIX_FORMAT.get(Path(args.report).suffix.lower(), "text")
                          if args.report else "text")
    runs = [recorded_run(d) for d in args.runs]
    _check_one_protocol(runs)
    names = _new_to_the_runs(names, runs[0], args)
    clip_attrs = read_clip_attrs(args.data) if args.data else None
    edges = parse_edges(args.speed_bins)
    slicer = Slicer(args.by, clip_attrs, edges) if args.by else None
    base = load_runs(args.runs)
    if slicer is not None and clip_attrs and args.by in clip_attrs:
        check_slice_coverage(base, args.by, clip_attrs[args.by], args.data, "sensitivity")
    out = Path(args.out)

    def log(msg: str) -> None:
        if not args.quiet:
            print(f"navsim-lite sensitivity: {msg}", file=sys.stderr)

    done = rescore(runs, names, out, args, log)
    res = analyse(base, {n: [load_run(p) for p in done[n]] for n in names}, slicer,
                  args.resamples, args.seed)
    write_output(out / "sensitivity.json", json.dumps(res.to_dict(), indent=1) + "\n")
    if fmt == "html":
        _write_html(base, res, args.report or out / "sensitivity.html", args, clip_attrs, edges)
        return 0
    text = render(res, fmt)
    if args.report:
        write_output(args.report, text, "--report")
        print(f"wrote {args.report}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def _write_html(base, res, target, args, clip_attrs, edges) -> None:
    """The HTML report of the base runs with the section "Is this ranking robust?"."""
    try:
        from reports.html import write_html_report
    except ModuleNotFoundError as exc:
        if exc.name != "matplotlib":
            raise
        raise RunError("--format html needs matplotlib: pip install 'navsim-lite[reports]'; "
                       "text and md work without it") from None
    from reports.sensitivity_render import TITLE, render_html_section

    try:
        path = write_html_report(base, target, by=args.by, clip_attrs=clip_attrs,
                                 speed_edges=edges, sections=[("robust", TITLE,
                                                               render_html_section(res))])
    except OSError as exc:
        raise RunError(f"--report {target}: cannot write it ({exc.strerror or exc})") from None
    print(f"wrote {path}", file=sys.stderr)
