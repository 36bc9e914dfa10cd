"""Array helpers shared by the scoring path."""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import as_strided


def joined(arrays: list[np.ndarray], dtype=np.float64) -> np.ndarray:
    """``np.concatenate(arrays, dtype=dtype)`` along axis 0, without a copy when the arrays
    are consecutive row ranges of one C-contiguous array of ``dtype`` (a part's waypoints,
    sliced per clip and again per window): then a read-only view spanning them."""
    pieces = [a for a in arrays if a.shape[0]]  # (an empty slice's data pointer is arbitrary)
    if len(pieces) == 1 and pieces[0].dtype == dtype:
        return pieces[0]
    if len(pieces) > 1:
        first = pieces[0]
        owner, trail = first.base, first.shape[1:]
        if owner is not None and all(
                a.base is owner and a.dtype == dtype and a.shape[1:] == trail
                and a.flags.c_contiguous for a in pieces):
            ptr = [a.__array_interface__["data"][0] for a in pieces]
            if all(p2 == p1 + a.nbytes for p1, p2, a in zip(ptr, ptr[1:], pieces)):
                # one stretch of the owner's memory, covered end to end by the pieces
                return as_strided(first, shape=(sum(a.shape[0] for a in pieces), *trail),
                                  writeable=False)
    return np.concatenate(arrays, dtype=dtype)
