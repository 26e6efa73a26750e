"""Loops: motions whose last frame flows into their first (``Model.generate_loop``).

A sampled motion is made periodic in its root and then inpainted over its wrap:

1. **sample** a motion of the loop's length (``Model.sample``, or ``generate_long`` beyond the
   window);
2. **take out the facing change**: the net turn per cycle (a straight-line fit of the pelvis yaw,
   times the length) is removed linearly over time (frame t turned by -turn t/F about its own
   root), so the loop ends facing the way it started (a cyclic action can repeat an offset, not a
   turn);
3. **roll** the frames by about half the length (to the smoothest frame near the middle,
   :func:`plan`): the wrap (last frame -> first) is now in the middle, and the new ends are frames
   that followed each other in the sample, so the new wrap is seamless.
   ``travelling=True``: the frames after the old wrap are the next cycle's, moved by the travel per
   cycle D (a straight-line fit of the pelvis's floor path, times the length), so the model sees
   one continuous walk on both sides, the root travels D per cycle and cycle k plays moved by k D;
   ``travelling=False``: D is taken out linearly over time instead (frame t moved by -D t/F), so
   the loop returns to its own spot (for in-place labels such as a wave or a dance);
4. **inpaint** a gap of frames around the middle (``Model.inbetween`` with every other frame a key,
   i.e. kept exactly): the model regenerates the frames where the old end met the old start, and
   :func:`join_gap` cross-fades each end of the gap into the kept frames' own velocity.

The loop is turned about the vertical so that its mean facing is +Z and moved so that frame 0's
pelvis is at x = z = 0 (the canonical frame of a sample).  The seam is judged with
``vmdm.seams.loop_seam_jumps`` (the measure of long motions' window seams).
"""
import numpy as np

from . import _core


def _yaw(poses):
    """(F,) facing angle about +Y of the root rotation (0: facing +Z), unwrapped over time."""
    R = _core.axis_angle_to_matrix(np.ascontiguousarray(poses[:, 0]))
    f = R[:, :, 2]  # the rotated +Z axis
    return np.unwrap(np.arctan2(f[:, 0], f[:, 2]))


def _rot_y(a):
    """(F,) angles -> (F, 3, 3) rotations about +Y."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 1, 1], R[..., 2, 0], R[..., 2, 2] = c, s, 1.0, -s, c
    return R


def turn(poses, trans, angles, centres):
    """Each frame turned about the vertical through its centre (F, 2) floor point (x, z) by its angle
    (F,): the root rotation and position change, the rest of the pose does not."""
    poses = np.array(poses, dtype=np.float64)
    trans = np.array(trans, dtype=np.float64)
    Ry = _rot_y(np.asarray(angles, dtype=np.float64))
    R0 = _core.axis_angle_to_matrix(np.ascontiguousarray(poses[:, 0]))
    poses[:, 0] = _core.matrix_to_axis_angle(np.ascontiguousarray(Ry @ R0))
    c = np.zeros_like(trans)
    c[:, [0, 2]] = centres
    trans = np.einsum("fij,fj->fi", Ry, trans - c) + c
    return poses, trans


def trend(poses, trans):
    """(travel per cycle (2,) floor x, z; facing change per cycle, radians) of a motion meant to
    repeat: straight-line fits over its F frames, times F (frame F is the next cycle's frame 0)."""
    F = len(trans)
    t = np.arange(F, dtype=np.float64)
    slope_x = np.polyfit(t, trans[:, 0], 1)[0]
    slope_z = np.polyfit(t, trans[:, 2], 1)[0]
    slope_yaw = np.polyfit(t, _yaw(poses), 1)[0]
    return np.array([slope_x, slope_z]) * F, float(slope_yaw * F)


def detrend(poses, trans, travel, yaw_change):
    """Frame t moved by -travel t/F on the floor and turned by -yaw_change t/F about its root."""
    F = len(trans)
    w = np.arange(F, dtype=np.float64) / F
    poses, trans = turn(poses, trans, -yaw_change * w, trans[:, [0, 2]])
    trans[:, 0] -= travel[0] * w
    trans[:, 2] -= travel[1] * w
    return poses, trans


def _roughness(positions):
    """(F,) how much the motion jerks at each frame: its velocity and acceleration jumps
    (vmdm.seams), each over its median; inf where undefined."""
    from .seams import jumps

    v, a = jumps(positions)
    r = v / max(np.nanmedian(v), 1e-9) + a / max(np.nanmedian(a), 1e-9)
    return np.where(np.isnan(r), np.inf, r)


def plan(positions, gap, search=None):
    """Where to cut a sampled motion (F frames) into a loop: (h, gap frames in the rolled order).

    The loop starts at sample frame h (the rolled frame 0), so its wrap joins sample frames h-1
    and h; h is the smoothest frame within F/8 of the middle.  The gap (about ``gap`` frames)
    surrounds the old wrap, which lies at rolled frame F - h; each of its ends moves by up to
    ``search`` frames (default gap/4) to where the kept frames beside it are smoothest, since
    the sample's own jerks there would otherwise count against the join."""
    F = len(positions)
    rough = _roughness(positions)
    reach = max(1, F // 8)
    h = int(F // 2 - reach + np.argmin(rough[F // 2 - reach:F // 2 + reach + 1]))
    search = max(1, gap // 4) if search is None else int(search)
    mid = F - h
    at = lambda r: rough[(r + h) % F]  # roughness of the sample frame shown at rolled frame r
    lo0, hi0 = mid - gap // 2, mid - gap // 2 + gap - 1
    los = [lo for lo in range(lo0 - search, lo0 + search + 1) if 2 <= lo <= mid - 3]
    his = [hi for hi in range(hi0 - search, hi0 + search + 1) if mid + 2 <= hi <= F - 4]
    if not los or not his:
        raise ValueError(f"a loop of {F} frames has no room for a gap of {gap} frames")
    lo = min(los, key=lambda r: at(r - 1) + at(r - 2))
    hi = min(his, key=lambda r: at(r + 1) + at(r + 2))
    return h, np.arange(lo, hi + 1)


def prepare(motion, travelling, h):
    """Steps 2 and 3: (rolled poses, rolled trans, travel per cycle (2,)) of a sampled motion,
    rolled to start at frame ``h``.
    Travelling, the frames that come after the old wrap are the next cycle's: moved by the travel,
    so the model sees one continuous walk on both sides of the gap; in place, the travel is taken
    out linearly instead, so the loop comes back to its spot."""
    F = motion.num_frames
    travel, yaw_change = trend(motion.poses, motion.trans)
    if travelling:
        poses, trans = detrend(motion.poses, motion.trans, np.zeros(2), yaw_change)
    else:
        poses, trans = detrend(motion.poses, motion.trans, travel, yaw_change)
        travel = np.zeros(2)
    roll = np.roll(np.arange(F), -h)
    poses, trans = poses[roll], trans[roll]
    trans[F - h:, 0] += travel[0]
    trans[F - h:, 2] += travel[1]
    return poses, trans, travel


def finish(poses, trans, travel):
    """The canonical placement: (poses, trans, travel per cycle (3,), Y up) with the mean facing
    turned to +Z and frame 0's pelvis at x = z = 0 (the travel turns with it)."""
    F = len(trans)
    yaw = _yaw(poses)
    a = -float(np.arctan2(np.sin(yaw).mean(), np.cos(yaw).mean()))
    origin = np.array(trans[0, [0, 2]], dtype=np.float64)
    poses, trans = turn(poses, trans, np.full(F, a), np.tile(origin, (F, 1)))
    trans[:, 0] -= origin[0]
    trans[:, 2] -= origin[1]
    t3 = _rot_y(np.array(a)) @ np.array([travel[0], 0.0, travel[1]])
    return poses, trans, t3


FADE_FRAMES = 8  # generated frames next to a kept one that take up its mismatch (join_gap)


def join_gap(poses, trans, first, last, fade=FADE_FRAMES):
    """Joins the inpainted frames ``first`` .. ``last`` to the kept frames either side of them.

    The inpainting keeps its known frames exactly and fades the model's disagreement with them
    into the frames that follow (control.h), but the generated motion still leaves and reaches
    the kept frames with another velocity (a kink: a velocity jump at the edge).  Each edge is
    cross-faded here: over the ``fade`` generated frames next to it, from the kept motion's
    straight-line continuation (6D rotations and root position, at the velocity of the two kept
    frames beside the edge) into the generated motion, with a smoothstep weight.
    Returns (poses, trans)."""
    F = len(trans)
    first, last = int(first), int(last)
    fade = min(int(fade), (last - first + 1) // 2)
    if fade < 1 or first < 2 or last > F - 3:
        return poses, trans
    r6 = np.array(_core.axis_angle_to_rotation_6d(np.ascontiguousarray(poses)), dtype=np.float64)  # (F, J, 6)
    trans = np.array(trans, dtype=np.float64)
    x = np.arange(1, fade + 1) / (fade + 1)
    w = x * x * (3 - 2 * x)  # the generated motion's weight, rising away from the kept frames
    for edge, step in ((first, 1), (last, -1)):
        kept, beyond = edge - step, edge - 2 * step
        t = edge + step * np.arange(fade)
        k = np.arange(1, fade + 1)  # frames from the last kept one
        for a in (r6, trans):
            extra = a[kept][None] + k.reshape((-1,) + (1,) * (a.ndim - 1)) * (a[kept] - a[beyond])[None]
            ww = w.reshape((-1,) + (1,) * (a.ndim - 1))
            a[t] = ww * a[t] + (1 - ww) * extra
    changed = np.concatenate([first + np.arange(fade), last - np.arange(fade)])
    poses = np.array(poses, dtype=np.float64)
    poses[changed] = _core.rotation_6d_to_axis_angle(np.ascontiguousarray(r6[changed]))
    return poses, trans
