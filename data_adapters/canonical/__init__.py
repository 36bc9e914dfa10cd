"""The canonical clip form and its Parquet dataset (docs/adapters.md#0-the-canonical-dataset):
the in-memory types and table schemas (``types``), the reader (``reader``: :class:`CanonicalDataset`,
built on ``files``, ``index``, ``rows``, ``checks`` and ``part``) and the writer (``writer``).

Units: metres, radians, m/s; time stamps are int64 microseconds on the clip clock (may be
negative). Poses and boxes are in the clip's world frame: ego poses are the rear-axle point, boxes
are centred on the box centre.
"""

from data_adapters.canonical.reader import UNSCORED, CanonicalDataset
from data_adapters.canonical.types import (
    SCHEMA_VERSION,
    SCHEMA_VERSION_KEY,
    Clip,
    ClipMap,
    CodedStrings,
    EgoPoses,
    MapArea,
    MapLane,
    Obstacles,
    VehicleGeometry,
    string_codes,
    track_codes,
    vehicle_from_row,
)
from data_adapters.canonical.writer import write_dataset

__all__ = ["CanonicalDataset", "Clip", "ClipMap", "CodedStrings", "EgoPoses", "MapArea", "MapLane",
           "Obstacles", "SCHEMA_VERSION",
           "SCHEMA_VERSION_KEY", "UNSCORED", "VehicleGeometry", "string_codes", "track_codes",
           "vehicle_from_row", "write_dataset"]
