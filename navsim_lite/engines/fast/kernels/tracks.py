"""The flat arrays of ``engines/fast/flat.py``: a clip's obstacle rows gathered into track order,
per track its largest half-diagonal and the world-frame bounding boxes of its time buckets (the
broad phase of :mod:`.contacts`), and those of blocks of egomotion rows (EP's projection in
:mod:`.progress`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def track_layout(codes, t, cls, n_names, n_cls, order, starts, cnt, label, intervals):
    """A clip's rows in track order for rows sorted by time: a stable counting sort by the
    track code (the ``np.lexsort((t, codes))`` order). Fills ``order`` (n), per track its
    first sorted row, row count and class (``label``: the most frequent code in ``cls``,
    ties to the smallest, i.e. alphabetically first) and the same-track time intervals;
    returns (number of tracks, number of intervals)."""
    n = codes.shape[0]
    pos = np.zeros(n_names + 1, dtype=np.int64)
    for i in range(n):
        pos[codes[i] + 1] += 1
    for k in range(n_names):
        pos[k + 1] += pos[k]
    fill = pos[:n_names].copy()
    for i in range(n):
        order[fill[codes[i]]] = i
        fill[codes[i]] += 1
    hist = np.zeros(n_cls, dtype=np.int64)
    n_tr = 0
    n_iv = 0
    for k in range(n_names):
        a, b = pos[k], pos[k + 1]
        if a == b:
            continue
        starts[n_tr], cnt[n_tr] = a, b - a
        best = cls[order[a]]
        mixed = False
        for j in range(a + 1, b):
            if cls[order[j]] != best:
                mixed = True
            intervals[n_iv] = t[order[j]] - t[order[j - 1]]
            n_iv += 1
        if mixed:
            for j in range(a, b):
                hist[cls[order[j]]] += 1
            top = -1
            for c in range(n_cls):
                if hist[c] > top:
                    top, best = hist[c], c
            for j in range(a, b):
                hist[cls[order[j]]] = 0
        label[n_tr] = best
        n_tr += 1
    return n_tr, n_iv


@njit(cache=True, error_model="numpy")
def _take(order, r0, src, dst):
    """``dst[r0 + i] = src[order[i]]`` for every i."""
    for i in range(order.shape[0]):
        dst[r0 + i] = src[order[i]]


@njit(cache=True, error_model="numpy")
def gather(order, r0, t, x, y, yaw, length, width, vx, vy, has_v, T, X, Y, YAW, LEN, WID, VX,
           VY):
    """Row ``order[i]`` of the clip's columns into flat row ``r0 + i`` (``VX``/``VY`` NaN
    when the clip has no recorded velocity, ``has_v`` False). Column by column: one source
    column at a time stays in cache, where eight read row by row missed it on real logs
    (tracks interleaved in time order: ~2× slower there, alike elsewhere)."""
    _take(order, r0, t, T)
    _take(order, r0, x, X)
    _take(order, r0, y, Y)
    _take(order, r0, yaw, YAW)
    _take(order, r0, length, LEN)
    _take(order, r0, width, WID)
    if has_v:
        _take(order, r0, vx, VX)
        _take(order, r0, vy, VY)
    else:
        VX[r0:r0 + order.shape[0]] = math.nan
        VY[r0:r0 + order.shape[0]] = math.nan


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
def extents(LEN, WID, start, cnt, r_track):
    """Per track n: ``r_track[n]`` = half its longest box diagonal."""
    for n in range(start.shape[0]):
        a0, a1 = start[n], start[n] + cnt[n]
        sq = LEN[a0] * LEN[a0] + WID[a0] * WID[a0]
        for g in range(a0 + 1, a1):
            sq = _hi(sq, LEN[g] * LEN[g] + WID[g] * WID[g])
        r_track[n] = 0.5 * math.sqrt(sq)


@njit(cache=True, error_model="numpy")
def bucket_counts(T, start, cnt, width, b_first, n_buckets):
    """Per track n: its first time bucket ``b_first[n]`` = ⌊t_first / width⌋ and the number of
    buckets up to its last observation's."""
    for n in range(start.shape[0]):
        b_first[n] = T[start[n]] // width
        n_buckets[n] = T[start[n] + cnt[n] - 1] // width - b_first[n] + 1


@njit(cache=True, error_model="numpy")
def bucket_boxes(T, X, Y, start, cnt, width, b_first, slot, BX0, BX1, BY0, BY1):
    """World-frame bounding box of each time bucket b of each track (slot ``slot[n]`` + b −
    ``b_first[n]``): its rows from the last at or before the bucket's start to the first at
    or after its end, so it holds every centre interpolated inside [b·width, (b+1)·width)."""
    for n in range(start.shape[0]):
        a0, a1 = start[n], start[n] + cnt[n]
        g = a0
        k = slot[n]
        b = b_first[n]
        while True:
            lo_t, hi_t = b * width, (b + 1) * width
            while g + 1 < a1 and T[g + 1] <= lo_t:
                g += 1
            x0, x1, y0, y1 = X[g], X[g], Y[g], Y[g]
            h = g
            while h + 1 < a1 and T[h] < hi_t:
                h += 1
                x0, x1 = _lo(x0, X[h]), _hi(x1, X[h])
                y0, y1 = _lo(y0, Y[h]), _hi(y1, Y[h])
            BX0[k], BX1[k], BY0[k], BY1[k] = x0, x1, y0, y1
            k += 1
            if hi_t > T[a1 - 1]:
                break
            b += 1
