"""``navsim-lite`` command line. Each sub-command lives in ``navsim_lite.cli.commands.<name>`` and
exposes ``add_parser(subparsers)``, which registers the command and sets ``func(args) -> int``."""

from __future__ import annotations

import argparse
import importlib
import sys

from navsim_lite import __version__
from navsim_lite.errors import USER_ERRORS
from navsim_lite.run.allocator import keep_freed_memory

# Order shown in --help.
COMMANDS = ("score", "demo", "convert", "observations", "baseline", "import_preds", "report",
            "compare", "merge", "verify", "doctor", "variants", "sensitivity")


# Arguments that name a file or folder: never the empty string.
PATH_ARGS = ("out", "data", "preds", "observations")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="navsim-lite",
        description="Open-loop, non-reactive NAVSIM-style scoring of driving planners.")
    parser.add_argument("--version", action="version", version=f"navsim-lite {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"navsim_lite.cli.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"navsim_lite.cli.commands.{name}":
                continue  # command not part of this build
            raise
        mod.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    keep_freed_memory()  # a scoring process: freed memory is reused, not faulted in again
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv if argv is None else ["navsim-lite", *argv])
    empty = [f"--{a}" for a in PATH_ARGS if getattr(args, a, None) == ""]
    if empty:  # "" would mean the current directory
        print(f"navsim-lite {args.command}: error: {empty[0]} is empty: give a path",
              file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # `navsim-lite score ... | head`: the reader has gone, quietly
        _silence_stdout()
        return 0
    except USER_ERRORS as exc:
        print(f"navsim-lite {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:  # read-only or full disk, a file where a folder belongs, ...
        print(f"navsim-lite {args.command}: error: {one_line(os_error_text(exc))}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"navsim-lite {args.command}: interrupted{_resume_hint(args)}", file=sys.stderr)
        return 130


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that flushing it at exit raises nothing more."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass  # no stdout file descriptor: nothing will be flushed to it


def _resume_hint(args: argparse.Namespace) -> str:
    """After Ctrl-C: where the finished work is and how to continue (docs/runs.md)."""
    if args.command == "score":
        return (f"; finished parts are kept under {args.out}/parts — rerun the same command "
                f"to resume from them")
    return ""


def one_line(text: str) -> str:
    """``text`` with control characters (newline, NUL, ...) escaped, so an error is always one
    line whatever a clip id or file name holds."""
    return "".join(c if c.isprintable() or c == " " else
                   c.encode("unicode_escape").decode("ascii") for c in text)


def os_error_text(exc: OSError) -> str:
    """``<file>: <what went wrong>`` for an operating-system error (no traceback)."""
    what = exc.strerror or str(exc) or type(exc).__name__
    files = [f for f in (exc.filename, getattr(exc, "filename2", None)) if f is not None]
    return f"{' -> '.join(str(f) for f in files)}: {what}" if files else what


if __name__ == "__main__":
    sys.exit(main())
