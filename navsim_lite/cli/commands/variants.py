"""``navsim-lite variants``: the named protocol variants (docs/protocol.md#13-protocol-variants)."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("variants", help="list the named protocol variants",
                       description="List the named protocol variants: one-at-a-time changes "
                                   "to the paper's protocol, applied with score --variant NAME "
                                   "or compared with navsim-lite sensitivity "
                                   "(docs/protocol.md#13-protocol-variants).")
    p.set_defaults(func=run)


def _setting(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return ",".join(f"{v:g}" for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def run(args: argparse.Namespace) -> int:
    from metrics.variants import VARIANTS, missing_settings

    rows = []
    for v in VARIANTS:
        changes = ", ".join(f"{k}={_setting(val)}" for k, val in v.changes.items())
        note = " (not in this build: needs " + ", ".join(missing_settings(v)) + ")" \
            if missing_settings(v) else ""
        rows.append((v.name, f"{v.description}{note}", changes, v.docs))
    width = max(len(r[0]) for r in rows)
    for name, what, changes, docs in rows:
        print(f"{name:<{width}}  {what}")
        print(f"{'':<{width}}  sets {changes}; {docs}")
    return 0
