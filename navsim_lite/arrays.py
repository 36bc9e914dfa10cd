"""Array helpers shared by the scoring path."""

from __future__ import annotations

import numpy as np


def joined(arrays: list[np.ndarray], dtype=np.float64) -> np.ndarray:
    """``np.concatenate(arrays, dtype=dtype)`` along axis 0, without a copy when the arrays
    are consecutive row ranges of one block of memory (C-contiguous, of ``dtype``: a part's
    waypoints sliced per clip and again per window, the canonical reader's egomotion columns
    sliced per clip): then a view spanning them, to be read only. It is as writeable as its
    pieces: a read-only array would be another type to the compiled kernels, compiled or
    loaded once more in every process."""
    if not arrays:
        return np.zeros(0, dtype=dtype)
    pieces = [a for a in arrays if a.shape[0]]  # (an empty slice's data pointer is arbitrary)
    if len(pieces) == 1 and pieces[0].dtype == dtype and pieces[0].flags.c_contiguous:
        return pieces[0]
    if len(pieces) > 1:
        first = pieces[0]
        owner = first.base  # the ndarray or buffer (e.g. Arrow's) the pieces are views of
        if owner is not None and all(
                a.base is owner and a.dtype == dtype and a.shape[1:] == first.shape[1:]
                and a.flags.c_contiguous for a in pieces):
            ptr = [a.__array_interface__["data"][0] for a in pieces]
            if all(p2 == p1 + a.nbytes for p1, p2, a in zip(ptr, ptr[1:], pieces)):
                # one stretch of the owner's memory, covered end to end by the pieces
                out = _span(owner, ptr[0], sum(a.shape[0] for a in pieces), first)
                if out is not None:
                    return out
    return np.concatenate(arrays, dtype=dtype)


def _span(owner, ptr: int, rows: int, like: np.ndarray) -> np.ndarray | None:
    """``rows`` rows shaped like ``like``'s, starting at address ``ptr`` inside ``owner``
    (None when the owner's memory is not one contiguous block holding them)."""
    try:
        mem = owner if isinstance(owner, np.ndarray) else np.frombuffer(owner, dtype=np.uint8)
    except (TypeError, ValueError):  # not a buffer
        return None
    if not mem.flags.c_contiguous:
        return None
    flat = mem.reshape(-1).view(np.uint8)  # (views: the owner is C-contiguous)
    off = ptr - flat.__array_interface__["data"][0]
    n = rows * like.strides[0]
    if off < 0 or off + n > flat.shape[0]:
        return None
    out = flat[off:off + n].view(like.dtype).reshape((rows, *like.shape[1:]))
    if not like.flags.writeable and out.flags.writeable:
        out.flags.writeable = False
    return out
