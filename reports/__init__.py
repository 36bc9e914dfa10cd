"""Tables, plots and HTML pages built from score outputs (reads results only; never re-scores).

- :mod:`reports.loading` — open result directories (:func:`load_runs`), per-metric values.
- :mod:`reports.tables` — the paper's main and five-score tables; :mod:`reports.table_formats`
  renders them (text, md, latex, html).
- :mod:`reports.slicing` — breakdowns by a scores column, a clips column or a speed bin.
- :mod:`reports.compare` — paired comparison; :mod:`reports.bootstrap` its clip-level
  bootstrap; :mod:`reports.compare_render` its views.
- :mod:`reports.gates` — ``--fail-under`` / ``--fail-over`` checks.
- :mod:`reports.gallery`, :mod:`reports.bev` — worst failures, explained, as BEV PNGs.
- :mod:`reports.html` — :func:`reports.html.write_html_report`, the static report, built from
  :mod:`reports.provenance`, :mod:`reports.plots`, :mod:`reports.clip_table` and
  :mod:`reports.gallery_html`.
- :mod:`reports.browser` — headless-Chromium page check and screenshot (tests, docs).

- :func:`reports.load_run` — a result directory as pandas DataFrames (scores, failures) and
  the summary dict.

See docs/reports.md.
"""


def load_run(path, name=None):
    """A result directory as DataFrames: see :func:`reports.frames.load_run`."""
    from reports.frames import load_run as _load

    return _load(path, name)
