"""Root motion: the floor trajectory a game engine moves its character by, and the motion relative to it.

A game engine plays a motion *in place* and moves the character (its capsule) itself, either from a
stored curve or from a ``root`` bone at the floor whose track carries the travel and the facing
(Unreal, Unity Humanoid).  :func:`root_trajectory` is that root: the pelvis's floor position (x, z)
and facing yaw about +Y (0: facing +Z), optionally smoothed with the project's Gaussian filter
(``vmdm.gaussian_smooth``) so the root does not sway or swing with each step; :func:`to_root_frame` gives
the motion relative to it (the pelvis's offset from the root, turned into the root's facing).

Both work on vMDM axes (metres, Y up).  The Blender add-on's FBX export uses them
(addon/vmdm_blender/root_motion.py).
"""
import numpy as np

from . import _core
from .loop import _yaw, turn


def _padded_smooth(x, sigma, cyclic):
    """``x`` (F, D) Gaussian-filtered along frames; the ends are padded so the filter does not
    bend them: by the neighbouring cycle for a ``cyclic`` series (whose last row is the first
    moved by one cycle), else by point reflection (which keeps a straight-line trend straight)."""
    F = len(x)
    pad = min(int(np.ceil(4 * sigma)) + 1, F - 2)
    if pad < 1:
        return x
    if cyclic:
        n = F - 1
        pad = min(pad, n - 1)
        off = x[n] - x[0]
        ext = np.concatenate([x[n - pad:n] - off, x, x[1:1 + pad] + off])
    else:
        ext = np.concatenate([2 * x[0] - x[pad:0:-1], x, 2 * x[-1] - x[-2:-pad - 2:-1]])
    out = _core.gaussian_smooth(np.ascontiguousarray(ext), float(sigma), 0)
    return np.asarray(out)[pad:pad + F]


def root_trajectory(poses, trans, sigma=0.0, yaw_sigma=None, cyclic=False):
    """(floor (F, 2) x, z; yaw (F,) radians about +Y, unwrapped) of the root under the pelvis.

    ``sigma``: Gaussian filter of the floor position in frames (0: right under the pelvis, which
    then keeps a constant horizontal offset of 0 from the root); ``yaw_sigma`` that of the facing
    (None: ``sigma``), so the root need not swing with the hips at each step.  ``cyclic``: the
    motion is a loop whose last frame repeats the first one cycle on (a cyclic action's closing
    key), so the filter wraps around instead of reflecting at the ends."""
    poses = np.asarray(poses, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    floor = trans[:, [0, 2]].copy()
    yaw = _yaw(poses)[:, None]
    yaw_sigma = sigma if yaw_sigma is None else yaw_sigma
    if sigma > 0 and len(floor) >= 4:
        floor = _padded_smooth(floor, sigma, cyclic)
    if yaw_sigma > 0 and len(yaw) >= 4:
        yaw = _padded_smooth(yaw, yaw_sigma, cyclic)
    return floor, yaw[:, 0].copy()


def to_root_frame(poses, trans, floor, yaw):
    """The motion relative to a root at ``floor`` (F, 2) facing ``yaw`` (F,): each frame turned by
    -yaw about its root and moved so that the root is at the origin.  Returns (poses, trans)."""
    poses, trans = turn(poses, trans, -np.asarray(yaw, dtype=np.float64), floor)
    trans[:, 0] -= floor[:, 0]
    trans[:, 2] -= floor[:, 1]
    return poses, trans
