"""Array helpers shared by the scoring path."""

from __future__ import annotations

import numpy as np


def joined(arrays: list[np.ndarray], dtype=np.float64) -> np.ndarray:
    """``np.concatenate(arrays, dtype=dtype)`` along axis 0, without a copy when the arrays
    are consecutive row ranges of one C-contiguous array of ``dtype`` (a part's waypoints,
    sliced per clip and again per window): then a view spanning them, to be read only (it is
    left writeable like its pieces: a read-only array would be another type to the compiled
    kernels, compiled or loaded once more in every process)."""
    pieces = [a for a in arrays if a.shape[0]]  # (an empty slice's data pointer is arbitrary)
    if len(pieces) == 1 and pieces[0].dtype == dtype:
        return pieces[0]
    if len(pieces) > 1:
        first = pieces[0]
        owner = first.base
        if isinstance(owner, np.ndarray) and owner.dtype == dtype and owner.ndim == first.ndim \
                and owner.shape[1:] == first.shape[1:] and owner.flags.c_contiguous and all(
                    a.base is owner and a.flags.c_contiguous for a in pieces):
            ptr = [a.__array_interface__["data"][0] for a in pieces]
            row = owner.strides[0]
            start, rem = divmod(ptr[0] - owner.__array_interface__["data"][0], row)
            if rem == 0 and all(p2 == p1 + a.nbytes for p1, p2, a in zip(ptr, ptr[1:], pieces)):
                # one stretch of the owner's rows, covered end to end by the pieces
                return owner[start:start + sum(a.shape[0] for a in pieces)]
    return np.concatenate(arrays, dtype=dtype)
