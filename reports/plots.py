"""The report's charts (matplotlib, Agg backend, PNG bytes): the violation percentages of the
binary metrics and, per continuous metric, its histogram and empirical CDF with every run
overlaid; and the encoding of a PNG as an ``<img>`` with a data URI (one self-contained file).
"""

from __future__ import annotations

import base64
import html
import io
import math
import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from metrics.entries import BY_NAME, FAILURE_METRICS  # noqa: E402
from reports.loading import MAP_COLUMNS, Run, metric  # noqa: E402
from reports.tables import NA  # noqa: E402

CONTINUOUS = ("pdms", "ep", "ade_speed", "fde_speed", "ade_path", "fde_path")
BINARY = tuple(k for k in FAILURE_METRICS if k not in MAP_COLUMNS)
# with a map: PDMS+map's distribution and DAC's violations (DDC takes 0.5 too: not binary)
MAP_CONTINUOUS = ("pdms_map",)
MAP_BINARY = ("dac",)
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2")


def _png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def fig_png(fig) -> bytes:
    """PNG bytes of ``fig``, which is closed."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    return buf.getvalue()


def png_img(data: bytes, alt: str, cls: str = "plot") -> str:
    return f'<img class="{cls}" alt="{html.escape(alt)}" src="{_png_uri(data)}">'


def legend_below(fig, handles: list, labels: list[str], fontsize: float = 10) -> None:
    """The legend under every axes of ``fig`` (a constrained-layout figure), never over data:
    as many columns (at most 4) as the figure's width holds for the longest label; the figure
    grows by the legend's rows so the axes keep their height."""
    if not handles:
        return
    fits = fig.get_figwidth() * 72.0 / (0.55 * fontsize)  # characters across the figure
    ncol = max(1, min(len(labels), 4, int(fits // (max(len(t) for t in labels) + 5))))
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol, fontsize=fontsize,
               frameon=False)
    rows = -(-len(labels) // ncol)
    fig.set_figheight(fig.get_figheight() + rows * fontsize * 1.45 / 72.0)


def fit_title(fig, text: str, fontsize: float) -> None:
    """``text`` as the title of ``fig`` (a constrained-layout figure), wrapped at spaces and
    hyphens (else anywhere) until it is no wider than the figure: a long clip id is never
    cut."""
    title = fig.suptitle(text, fontsize=fontsize)
    renderer = fig.canvas.get_renderer()
    room = 0.96 * fig.get_figwidth() * fig.dpi
    width = title.get_window_extent(renderer).width
    chars = len(text)
    while width > room and chars > 8:
        chars = max(8, min(chars - 1, int(chars * room / width)))
        title.set_text("\n".join(textwrap.wrap(text, chars, break_long_words=True,
                                               break_on_hyphens=True)))
        width = title.get_window_extent(renderer).width


def distribution_figure(runs: list[Run], key: str):
    """Histogram and empirical CDF (% of the run's valid observations at or below a value) of
    one metric's per-observation values on the report scale, all runs overlaid."""
    m = metric(key)
    fig, (ah, ac) = plt.subplots(1, 2, figsize=(9.0, 3.0), dpi=110, layout="constrained")
    finite = [v[np.isfinite(v)] for v in (r.values(key) for r in runs)]
    pooled = np.concatenate(finite) if finite else np.zeros(0)
    if pooled.size:
        lo, hi = float(pooled.min()), float(pooled.max())
        if hi <= lo:
            hi = lo + 1.0
        bins = np.linspace(lo, hi, 31)
        for i, (r, v) in enumerate(zip(runs, finite)):
            c = COLORS[i % len(COLORS)]
            if v.size:
                ah.hist(v, bins=bins, histtype="step", lw=1.4, color=c,
                        label=f"{r.name} (n={v.size})")
                xs = np.sort(v)
                ac.step(xs, 100.0 * np.arange(1, xs.size + 1) / xs.size, where="post", color=c,
                        lw=1.4)
        legend_below(fig, *ah.get_legend_handles_labels())
    else:
        ah.text(0.5, 0.5, "no valid observation", ha="center", transform=ah.transAxes)
    ah.set_title(f"{m.label} ({m.unit}) histogram", fontsize=12)
    ac.set_title(f"{m.label} ({m.unit}) empirical CDF", fontsize=12)
    ah.set_ylabel("observations", fontsize=10)
    ac.set_ylabel("% of observations ≤ x", fontsize=10)
    ac.set_ylim(0, 102)
    for a in (ah, ac):
        a.tick_params(labelsize=10)
        a.grid(True, lw=0.3, alpha=0.5)
    return fig


def distribution_png(runs: list[Run], key: str) -> bytes:
    """PNG of :func:`distribution_figure`."""
    return fig_png(distribution_figure(runs, key))


def violations_figure(runs: list[Run]):
    """Bar chart of the binary metrics' violation percentages (NC-V, TTC-V, 100 − Comfort, and
    100 − DAC where a run had a map), each bar labelled with its value (and, for up to three
    runs, its valid count)."""
    fig, ax = plt.subplots(figsize=(9.0, 3.0), dpi=110, layout="constrained")
    width = 0.8 / max(len(runs), 1)
    keys = BINARY + (MAP_BINARY if any(r.has_map for r in runs) else ())
    labels = [f"{BY_NAME[k].label}-V" for k in keys]
    crowded = len(runs) > 3
    for i, r in enumerate(runs):
        vals, ns = [], []
        for key in keys:
            v, n = r.aggregate(key)
            vals.append(math.nan if v is None else 100.0 - v)
            ns.append(n)
        xs = np.arange(len(labels)) + (i - (len(runs) - 1) / 2) * width
        ax.bar(xs, vals, width=width, color=COLORS[i % len(COLORS)], label=r.name)
        for x, v, n in zip(xs, vals, ns):
            text = NA if not math.isfinite(v) else f"{v:.2f}" if crowded else f"{v:.2f}\nn={n}"
            ax.text(x, 0 if not math.isfinite(v) else v, text, ha="center", va="bottom",
                    fontsize=8 if crowded else 9, rotation=90 if crowded else 0)
    ax.set_xticks(np.arange(len(labels)), labels)
    ax.set_ylabel("% of valid observations", fontsize=11)
    ax.set_title("Violation percentages (binary metrics)", fontsize=12)
    ax.tick_params(labelsize=10)
    ax.margins(y=0.35 if crowded else 0.25)
    legend_below(fig, *ax.get_legend_handles_labels())
    return fig


def violations_png(runs: list[Run]) -> bytes:
    """PNG of :func:`violations_figure`."""
    return fig_png(violations_figure(runs))
