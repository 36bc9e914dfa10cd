"""The flat arrays of ``engines/flat.py``: a clip's obstacle rows gathered into track order,
per track its largest half-diagonal, and world-frame bounding boxes of blocks of rows (of each
track, for the broad phase of :mod:`.contacts`; of the egomotion, for EP's projection in
:mod:`.ego`)."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, error_model="numpy")
def gather(order, r0, t, x, y, yaw, length, width, vx, vy, has_v, T, X, Y, YAW, LEN, WID, VX,
           VY):
    """Row ``order[i]`` of the clip's columns into flat row ``r0 + i`` (``VX``/``VY`` NaN
    when the clip has no recorded velocity, ``has_v`` False)."""
    for i in range(order.shape[0]):
        g = order[i]
        k = r0 + i
        T[k], X[k], Y[k], YAW[k] = t[g], x[g], y[g], yaw[g]
        LEN[k], WID[k] = length[g], width[g]
        if has_v:
            VX[k], VY[k] = vx[g], vy[g]
        else:
            VX[k], VY[k] = math.nan, math.nan


@njit(cache=True, error_model="numpy")
def _lo(a, b):
    """``np.minimum``: NaN wins."""
    return b if b < a or math.isnan(b) else a


@njit(cache=True, error_model="numpy")
def _hi(a, b):
    """``np.maximum``: NaN wins."""
    return b if b > a or math.isnan(b) else a


@njit(cache=True, error_model="numpy")
def row_blocks(X, Y, a0, a1, block, b, BX0, BX1, BY0, BY1):
    """Bounding boxes of rows a0 .. a1 − 1 in blocks of ``block`` rows, each with the next
    block's first row (so a block covers every point between its rows and the next), into
    slots b, b + 1, ...; returns the next free slot."""
    for g0 in range(a0, a1, block):
        g1 = min(g0 + block + 1, a1)
        x0, x1, y0, y1 = X[g0], X[g0], Y[g0], Y[g0]
        for g in range(g0 + 1, g1):
            x0, x1 = _lo(x0, X[g]), _hi(x1, X[g])
            y0, y1 = _lo(y0, Y[g]), _hi(y1, Y[g])
        BX0[b], BX1[b], BY0[b], BY1[b] = x0, x1, y0, y1
        b += 1
    return b


@njit(cache=True, error_model="numpy")
def extents(X, Y, LEN, WID, start, cnt, block, blk_start, r_track, BX0, BX1, BY0, BY1):
    """Per track n: ``r_track[n]`` = half the longest box diagonal, and the :func:`row_blocks`
    of its rows from slot ``blk_start[n]``."""
    for n in range(start.shape[0]):
        a0, a1 = start[n], start[n] + cnt[n]
        sq = LEN[a0] * LEN[a0] + WID[a0] * WID[a0]
        for g in range(a0 + 1, a1):
            sq = _hi(sq, LEN[g] * LEN[g] + WID[g] * WID[g])
        r_track[n] = 0.5 * math.sqrt(sq)
        row_blocks(X, Y, a0, a1, block, blk_start[n], BX0, BX1, BY0, BY1)
