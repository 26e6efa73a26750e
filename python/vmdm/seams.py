"""Seam measures: how much a motion's velocity and acceleration jump at a frame.

One measure for every seam the project makes (the windows of long motions, ``bench/control_quality.py``;
the wrap of a loop, :meth:`vmdm.Model.generate_loop`), judged against the same quantities at every
frame of real clips (:func:`jump_p95`).  Per frame t of positions p (F, J, 3):

* velocity jump     |p[t+1] - 2 p[t] + p[t-1]|                  (metres per frame^2)
* acceleration jump |p[t+2] - 3 p[t+1] + 3 p[t] - p[t-1]|       (metres per frame^3)

each averaged over the joints; at a seam, t is the first frame after it.
"""
import numpy as np


def jumps(p):
    """(F, J, 3) positions -> per-frame velocity and acceleration jumps, each (F,), NaN where undefined."""
    p = np.asarray(p, dtype=np.float64)
    F = p.shape[0]
    v = np.full(F, np.nan)
    a = np.full(F, np.nan)
    if F >= 3:
        v[1:-1] = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1).mean(-1)
    if F >= 4:
        a[1:-2] = np.linalg.norm(p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3], axis=-1).mean(-1)
    return v, a


def jump_p95(position_sets, q=95.0):
    """(velocity, acceleration) jump at the ``q``-th percentile over every frame of every motion in
    ``position_sets`` (an iterable of (F, J, 3) arrays, e.g. real clips' positions)."""
    vs, accs = [], []
    for p in position_sets:
        v, a = jumps(p)
        vs.append(v[~np.isnan(v)])
        accs.append(a[~np.isnan(a)])
    return float(np.percentile(np.concatenate(vs), q)), float(np.percentile(np.concatenate(accs), q))


def cycle_positions(positions, travel=(0.0, 0.0, 0.0), cycles=2):
    """``cycles`` repetitions of a loop's positions (F, J, 3), cycle k moved by k * ``travel`` (the
    loop's displacement per cycle, metres, Y up): what a looping player shows."""
    positions = np.asarray(positions, dtype=np.float64)
    t = np.asarray(travel, dtype=np.float64)
    return np.concatenate([positions + k * t for k in range(cycles)], axis=0)


def loop_seam_jumps(positions, travel=(0.0, 0.0, 0.0)):
    """The jumps at a loop's wrap (its last frame followed by its first, moved by ``travel``):
    {"velocity": v, "acceleration": a} at the first frame after the wrap, as at a window seam."""
    F = len(positions)
    v, a = jumps(cycle_positions(positions, travel))
    return {"velocity": float(v[F]), "acceleration": float(a[F])}
