"""``observations`` and ``baseline`` share one observation rule with the same defaults
(docs/protocol.md §7): with no options, a baseline predicts exactly the listed observations."""

from __future__ import annotations

import pyarrow.parquet as pq

from navsim_lite.cli import main
from navsim_lite.tools.synthetic import write_synthetic_dataset


def _keys(path) -> set[tuple[str, int]]:
    t = pq.read_table(path, columns=["clip_id", "t0_us"]).to_pydict()
    return set(zip(t["clip_id"], t["t0_us"]))


def test_observations_and_baseline_list_the_same_observations_by_default(tmp_path):
    """``no_labels`` has no labels and ``straight``'s end within 3.9 s of the last sample:
    a rule that differs in its label default differs on both."""
    data = tmp_path / "data"
    write_synthetic_dataset(data, scenarios=("straight", "no_labels"), duration_s=8.0)
    assert main(["observations", str(data), "--out", str(tmp_path / "obs.parquet")]) == 0
    assert main(["baseline", "expert", "--data", str(data),
                 "--out", str(tmp_path / "expert.parquet")]) == 0
    listed = _keys(tmp_path / "obs.parquet")
    assert listed
    assert _keys(tmp_path / "expert.parquet") == listed


def test_label_options_have_the_same_defaults_in_both_commands():
    import argparse

    from navsim_lite.cli.commands import baseline, observations

    defaults = []
    for mod in (observations, baseline):
        parser = argparse.ArgumentParser()
        mod.add_parser(parser.add_subparsers())
        args = parser.parse_args([mod.__name__.rsplit(".", 1)[1], *(
            ["expert", "--data", "d", "--out", "o"] if mod is baseline else ["d", "--out", "o"])])
        defaults.append((args.labels, args.label_margin_s))
    assert defaults[0] == defaults[1]
