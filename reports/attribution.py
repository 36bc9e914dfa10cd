"""Dataset attribution: the credit and licence line a data source asks for wherever figures or
tables derived from it are shown (docs/reports.md, "Dataset attribution").

A run's source is what its ``summary.json`` records: ``inputs.data.reader.format`` (written when
``score`` read the source's own files) or, for a canonical dataset (a converted copy),
``inputs.data.reader.sources`` (its clips table's ``source`` values); and, where the report is
given the canonical dataset (``--data``), the clips table's ``source`` column for the run's
clips (:func:`read_sources`).
Synthetic data and sources without terms get no line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyarrow.dataset as pads

from data_adapters.canonical import CanonicalDataset
from reports.loading import Run


@dataclass(frozen=True)
class Attribution:
    credit: str  # the attribution the licence asks for, as the licensor words it
    holder: str  # the copyright line
    licence: str  # the licence's short name
    terms: str  # what it allows, in a few words
    url: str  # the licence's text

    @property
    def short(self) -> str:
        """One sentence for a table caption."""
        return f"Data: {self.credit}, {self.licence}."

    @property
    def line(self) -> str:
        """The full line: credit, copyright, licence and its terms, the licence's address."""
        return (f"Data: {self.credit}, {self.holder}, licensed under {self.licence} "
                f"({self.terms}): {self.url}")


# the source names of data_adapters (summary.json ``inputs.data.reader.format`` and the clips
# table's ``source`` column)
ATTRIBUTIONS: dict[str, Attribution] = {
    "av2": Attribution("Argoverse 2 (Argo AI)", "© Argo AI, LLC", "CC BY-NC-SA 4.0",
                       "attribution, non-commercial use only, share-alike",
                       "https://creativecommons.org/licenses/by-nc-sa/4.0/"),
}


def read_sources(data: str | Path) -> dict[str, str]:
    """``{clip_id: source}`` from a canonical dataset's clips table."""
    files = [str(f) for f in CanonicalDataset(data).files["clips"]]
    tbl = pads.dataset(files, format="parquet").to_table(columns=["clip_id", "source"])
    return dict(zip((str(c) for c in tbl.column("clip_id").to_pylist()),
                    (str(v) for v in tbl.column("source").to_pylist())))


def data_sources(run: Run, clip_sources: dict[str, str] | None = None) -> set[str]:
    """The data sources ``run`` was scored on, as far as its summary (and ``clip_sources``,
    :func:`read_sources` of its dataset) tell."""
    reader = ((run.summary.get("inputs") or {}).get("data") or {}).get("reader") or {}
    if not isinstance(reader, dict):
        reader = {}
    out = {str(reader["format"])} if reader.get("format") else set()
    if isinstance(reader.get("sources"), list):  # a canonical dataset: its clips' sources
        out |= {str(v) for v in reader["sources"]}
    if clip_sources:
        out |= {clip_sources[c] for c in set(run.column("clip_id").tolist())
                if c in clip_sources}
    return out


def attributions(runs: list[Run], clip_sources: dict[str, str] | None = None
                 ) -> list[tuple[Attribution, list[str]]]:
    """Each attribution the runs need, with the names of the runs that need it (in the order
    of :data:`ATTRIBUTIONS`); empty for synthetic data."""
    needs = [(r.name, data_sources(r, clip_sources)) for r in runs]
    return [(a, [name for name, src in needs if key in src])
            for key, a in ATTRIBUTIONS.items() if any(key in src for _, src in needs)]
