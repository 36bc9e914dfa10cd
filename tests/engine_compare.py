"""The engine comparison shared by the differential tests: the reference engine is the oracle
and the fast engine must give the same table (SPEC: identical NC/TTC/C decisions and facts;
EP, ADE/FDE, PDMS within 1e-9) and the same failure rows."""

from __future__ import annotations

import numpy as np

from metrics import DEFAULT
from navsim_lite.engines import get_engine

TOL_COLUMNS = {"ep", "pdms", "ade_speed", "fde_speed", "ade_path", "fde_path", "ep_progress_m",
               "ep_reference_length_m"}


def compare(clip, t0, path, speed, config=DEFAULT):
    """Score one clip with both engines and assert every column and failure row agree; returns
    the reference table."""
    ref = get_engine("reference", config)
    fast = get_engine("fast", config)
    a, fa = ref.score_clip(clip, t0, path, speed, "m")
    b, fb = fast.score_clip(clip, t0, path, speed, "m")
    assert a.schema == b.schema
    for name in a.schema.names:
        x, y = a.column(name).to_pylist(), b.column(name).to_pylist()
        for i, (u, v) in enumerate(zip(x, y)):
            if name in TOL_COLUMNS and u is not None and v is not None:
                assert abs(u - v) <= 1e-9, (clip.clip_id, name, i, u, v)
            else:
                assert u == v, (clip.clip_id, name, i, u, v)
    assert len(fa) == len(fb)
    for ra, rb in zip(fa, fb):
        for k in ra:
            u, v = ra[k], rb[k]
            if isinstance(u, list) and u and isinstance(u[0], float):
                np.testing.assert_allclose(u, v, rtol=0, atol=1e-9, err_msg=k)
            elif isinstance(u, float):
                assert abs(u - v) <= 1e-9, k
            else:
                assert u == v, k
    return a
