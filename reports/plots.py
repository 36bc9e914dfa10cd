"""The report's charts (matplotlib, Agg backend, PNG bytes): the violation percentages of the
binary metrics and, per continuous metric, its histogram and empirical CDF with every run
overlaid; and the encoding of a PNG as an ``<img>`` with a data URI (one self-contained file).
"""

from __future__ import annotations

import base64
import html
import io
import math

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


def _fig_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def png_img(data: bytes, alt: str, cls: str = "plot") -> str:
    return f'<img class="{cls}" alt="{html.escape(alt)}" src="{_png_uri(data)}">'


def distribution_png(runs: list[Run], key: str) -> bytes:
    """Histogram and empirical CDF of one metric's per-observation values, all runs overlaid."""
    m = metric(key)
    fig, (ah, ac) = plt.subplots(1, 2, figsize=(9.0, 3.2), dpi=110)
    allv = [r.values(key) for r in runs]
    finite = [v[np.isfinite(v)] for v in allv]
    pooled = np.concatenate(finite) if finite else np.zeros(0)
    unit = "0-100" if m.unit == "0-100" else m.unit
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
                ac.step(xs, np.arange(1, xs.size + 1) / xs.size, where="post", color=c, lw=1.4)
        ah.legend(fontsize=10)
    else:
        ah.text(0.5, 0.5, "no valid observation", ha="center", transform=ah.transAxes)
    ah.set_title(f"{m.label} ({unit}) histogram", fontsize=12)
    ac.set_title(f"{m.label} ({unit}) empirical CDF", fontsize=12)
    ac.set_ylim(0, 1.02)
    for a in (ah, ac):
        a.tick_params(labelsize=10)
        a.grid(True, lw=0.3, alpha=0.5)
    fig.tight_layout()
    return _fig_png(fig)


def violations_png(runs: list[Run]) -> bytes:
    """Bar chart of the binary metrics' violation percentages (NC-V, TTC-V, 100 − Comfort, and
    100 − DAC where a run had a map)."""
    fig, ax = plt.subplots(figsize=(9.0, 3.1), dpi=110)
    width = 0.8 / max(len(runs), 1)
    keys = BINARY + (MAP_BINARY if any(r.has_map for r in runs) else ())
    labels = [f"{BY_NAME[k].label}-V" for k in keys]
    for i, r in enumerate(runs):
        vals, ns = [], []
        for key in keys:
            v, n = r.aggregate(key)
            vals.append(math.nan if v is None else 100.0 - v)
            ns.append(n)
        xs = np.arange(len(labels)) + (i - (len(runs) - 1) / 2) * width
        ax.bar(xs, vals, width=width, color=COLORS[i % len(COLORS)], label=r.name)
        for x, v, n in zip(xs, vals, ns):
            ax.text(x, 0 if not math.isfinite(v) else v, NA if not math.isfinite(v) else
                    f"{v:.2f}\nn={n}", ha="center", va="bottom", fontsize=9)
    ax.set_xticks(np.arange(len(labels)), labels)
    ax.set_ylabel("% of valid observations", fontsize=11)
    ax.set_title("Violation percentages (binary metrics)", fontsize=12)
    ax.tick_params(labelsize=10)
    ax.legend(fontsize=10)
    ax.margins(y=0.25)
    fig.tight_layout()
    return _fig_png(fig)

