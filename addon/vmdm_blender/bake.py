"""Motion -> Blender Action on an SMPL armature.

A pose bone's rotation is relative to the bone's rest orientation B (``bone.matrix_local`` 3x3,
armature space).  vMDM's local rotation R (Y up) becomes C R C^T in Blender axes (C = axes.YUP_TO_BLENDER),
and Blender composes  world_delta(bone) = world_delta(parent) B^-1 ... so the pose-bone quaternion is
B^-1 (C R C^T) B, and the root's location is B^-1 (C trans - head_rest).  This holds for any rolls,
which is what tests/blender/fk_reference.py proves against Blender's evaluation.

Keys go in with ``keyframe_points.add`` + ``foreach_set`` (one call per curve, not per key), all
LINEAR: the motion is already sampled at every frame, Bezier handles would only overshoot.
A new Action is made for every motion; existing actions and keys are never touched.

Reading goes the other way (:func:`read_motion`, for in-betweening keyed poses and partial-body
edits): the active action's F-curves are evaluated at the frames asked for, and each pose bone's
rotation becomes R = C^T (B q B^-1) C, the root location trans = C^T (B loc + head_rest) — exactly
the inverse of the bake, so reading a baked action gives the motion back.
"""
import json
import re

import bpy
import numpy as np

from . import compat, rig as rigmod, runtime

_LINEAR = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value


def write_keys(fcurve, frames, values):
    """Replaces nothing: ``fcurve`` is new.  frames, values: (n,) arrays."""
    n = len(frames)
    kp = fcurve.keyframe_points
    kp.add(n)
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = frames
    co[:, 1] = values
    kp.foreach_set("co", co.ravel())
    kp.foreach_set("interpolation", np.full(n, _LINEAR, dtype=np.int32))
    fcurve.update()  # handles and sorting, once per curve


def key_bones(obj, action, bone_quats, root=None, frames=None):
    """Writes rotation_quaternion keys for {bone name: (n, 4) wxyz}, and location keys (n, 3) for
    ``root`` = (bone name, locations).  ``action`` gets assigned to ``obj``."""
    channels = compat.fcurves_for(action, obj)
    for name, q in bone_quats.items():
        pb = obj.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        path = pb.path_from_id("rotation_quaternion")
        for i in range(4):
            write_keys(compat.new_fcurve(channels, path, i, name), frames, q[:, i])
    if root is not None:
        name, loc = root
        path = obj.pose.bones[name].path_from_id("location")
        for i in range(3):
            write_keys(compat.new_fcurve(channels, path, i, name), frames, loc[:, i])


def set_scene_fps(scene, fps):
    """Scene rate = ``fps`` exactly: Blender's rate is fps / fps_base with an integer fps."""
    base = max(1, round(fps))
    scene.render.fps = base
    scene.render.fps_base = base / fps


def action_name(labels=None, seed=None, prefix="", row=0):
    """'walk_tired_seed3' from labels and seed; variation (row) 2 of that seed is
    'walk_tired_seed3_v2' (Blender adds .001 if the name is taken)."""
    parts = [prefix] if prefix else []
    parts += [str(v) for v in (labels or {}).values() if v not in (None, "", "none")]
    if not parts:
        parts = ["vmdm"]  # unconditioned
    if seed is not None:
        parts.append(f"seed{seed}")
        if row:
            parts.append(f"v{row}")
    name = "_".join(parts)
    return re.sub(r"[^\w.\-]+", "-", name)[:60]


def keep_previous_action(obj):
    """An action that only ``obj`` uses would be dropped on save once replaced: give it a fake user
    (its keys stay as they are)."""
    anim = obj.animation_data
    prev = anim.action if anim else None
    if prev is not None and prev.users <= 1 and not prev.use_fake_user:
        prev.use_fake_user = True


def smpl_bones(obj):
    """The SMPL bone names of ``obj`` in SMPL order; raises ValueError for another armature."""
    names, _, _ = rigmod.smpl_skeleton()
    missing = [n for n in names if n not in obj.data.bones] if obj.type == "ARMATURE" else names
    if missing:
        raise ValueError(f"'{obj.name}' is not an SMPL armature (missing bones: {', '.join(missing[:5])}...)")
    return names


def pose_channels(obj, poses, trans):
    """The pose-bone channels that play an SMPL motion on the SMPL armature ``obj``: (quaternions
    (F, 24, 4) wxyz in SMPL order, signs continuous over time; the pelvis location (F, 3)), for
    poses (F, 24, 3) axis-angle and trans (F, 3) in the armature's units (Y up)."""
    geo = runtime.geometry()  # vmdm's conversions, or npgeom's with the engine out of process
    axes = geo.axes

    names = smpl_bones(obj)
    poses = np.asarray(poses, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (len(names), 3):
        raise ValueError(f"motion poses have shape {poses.shape}, expected (frames, {len(names)}, 3)")
    bones = [obj.data.bones[n] for n in names]
    B = np.array([np.array(b.matrix_local.to_3x3()) for b in bones])  # (24, 3, 3) rest orientations
    R = axes.rotations_to_blender(geo.axis_angle_to_matrix(poses))  # (F, 24, 3, 3)
    Q = np.swapaxes(B, -1, -2)[None] @ R @ B[None]
    quats = geo.quaternion_continuity(geo.matrix_to_quaternion(Q), time_dim=0)  # no sign flips between keys
    root_head = np.array(bones[0].head_local)
    loc = (axes.points_to_blender(trans) - root_head) @ B[0]  # B^T v for row vectors
    return quats, loc


def close_loop(quats, loc, travel_loc):
    """A loop's closing key (frame F + 1 plays frame 1 of the next cycle): the first key again,
    its quaternions in the hemisphere of the last key's (no flip between the two), its location
    moved by one cycle's ``travel_loc``.  Returns the extended (quats, loc)."""
    q0 = quats[0] * np.where(np.sum(quats[0] * quats[-1], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return np.concatenate([quats, q0[None]]), np.concatenate([loc, (loc[0] + travel_loc)[None]])


def make_cyclic(channels, offset_paths=()):
    """Cycles modifiers on every F-curve in ``channels`` (repeating before and after); the curves
    whose data path is in ``offset_paths`` repeat with offset (each cycle continues from where the
    last ended: the travel of a travelling loop)."""
    for fc in channels.fcurves:
        mod = fc.modifiers.new("CYCLES")
        mode = "REPEAT_OFFSET" if fc.data_path in offset_paths else "REPEAT"
        mod.mode_before = mod.mode_after = mode


def bake(motion, obj, name=None, frame_start=1, scene=None, seed=None):
    """Bakes ``motion`` (a vmdm.Motion, SMPL-24) onto the SMPL armature ``obj`` as a new Action,
    assigns it, sets the scene's fps and frame range, and returns the Action.

    A loop (``motion.loop``, from ``Model.generate_loop``) becomes a cyclic action: one more key
    at frame F + 1 (the first pose, one cycle's ``motion.travel`` on) and a Cycles modifier on
    every F-curve (the pelvis location repeating with offset when the loop travels), so it plays
    on for ever; the scene's range is its F frames, the action's manual frame range the F + 1
    keys (what an engine expects of a looping clip: the last key is the first one again)."""
    axes = runtime.geometry().axes

    names = smpl_bones(obj)
    scene = scene or bpy.context.scene
    seed = getattr(motion, "seed", None) if seed is None else seed
    row = int(getattr(motion, "row", 0) or 0)
    quats, loc = pose_channels(obj, motion.poses, motion.trans)
    F = quats.shape[0]
    loop = bool(getattr(motion, "loop", False))
    travel = np.asarray(getattr(motion, "travel", np.zeros(3)), dtype=np.float64) if loop else np.zeros(3)
    if loop:
        B0 = np.array(obj.data.bones[names[0]].matrix_local.to_3x3())
        quats, loc = close_loop(quats, loc, axes.points_to_blender(travel) @ B0)

    frames = frame_start + np.arange(quats.shape[0], dtype=np.float64)
    keep_previous_action(obj)
    action = bpy.data.actions.new(name or action_name(motion.labels, seed, row=row))
    action.use_fake_user = True  # variations that are not assigned stay in the file
    key_bones(obj, action, {n: quats[:, j] for j, n in enumerate(names)}, (names[0], loc), frames)
    if loop:
        moving = np.abs(travel).max() > 1e-9
        make_cyclic(compat.fcurves_for(action, obj),
                    {obj.pose.bones[names[0]].path_from_id("location")} if moving else ())
        action.use_frame_range = True
        action.frame_start, action.frame_end = frames[0], frames[-1]
        action.use_cyclic = True
        action["vmdm_loop"] = "travelling" if moving else "in_place"
        action["vmdm_travel"] = [float(v) for v in travel]  # per cycle, metres, vMDM axes (Y up)

    action["vmdm_labels"] = json.dumps(dict(motion.labels or {}))
    action["vmdm_fps"] = float(motion.fps)
    if seed is not None:
        action["vmdm_seed"] = int(seed)
        action["vmdm_row"] = row  # the motion is remade alone by seed and row (first_row)
    if getattr(motion, "source", ""):
        action["vmdm_source"] = str(motion.source)
    set_scene_fps(scene, float(motion.fps))
    scene.frame_start = frame_start
    scene.frame_end = frame_start + F - 1
    return action


# --- Action -> motion (the inverse of bake) -----------------------------------------------------

_ROTATION_CHANNELS = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}


def _bone_curves(obj):
    """{(bone name, property, index): F-curve} of the action ``obj`` plays."""
    out = {}
    for fc in compat.action_fcurves(obj):
        m = re.fullmatch(r'pose\.bones\["(.+)"\]\.(\w+)', fc.data_path)
        if m is not None:
            out[(m.group(1).replace('\\"', '"'), m.group(2), fc.array_index)] = fc
    return out


def keyed_frames(obj):
    """The frames (sorted ints) at which the action ``obj`` plays keys any SMPL bone's rotation or
    the root's location; sub-frame keys count at the nearest frame."""
    names = set(rigmod.smpl_skeleton()[0])
    frames = set()
    for (bone, prop, _), fc in _bone_curves(obj).items():
        if bone in names and (prop.startswith("rotation") or prop == "location"):
            n = len(fc.keyframe_points)
            co = np.empty(2 * n, dtype=np.float64)
            fc.keyframe_points.foreach_get("co", co)
            frames.update(int(round(f)) for f in co[0::2])
    return sorted(frames)


def _channel(curves, pb, prop, size, frames):
    """(len(frames), size): the F-curve values at ``frames``, or the bone's own value where the
    channel is not animated."""
    static = getattr(pb, prop)
    out = np.empty((len(frames), size), dtype=np.float64)
    for i in range(size):
        fc = curves.get((pb.name, prop, i))
        out[:, i] = [fc.evaluate(f) for f in frames] if fc is not None else static[i]
    return out


def _rotation_matrices(curves, pb, frames):
    """(F, 3, 3) rotations of the pose bone (relative to its rest) over ``frames``, in any rotation mode."""
    geo = runtime.geometry()
    mode = pb.rotation_mode
    if mode == "QUATERNION":
        q = _channel(curves, pb, "rotation_quaternion", 4, frames)
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        q = np.where(norm > 1e-12, q / np.maximum(norm, 1e-12), [1.0, 0.0, 0.0, 0.0])
        return geo.quaternion_to_matrix(q)
    if mode == "AXIS_ANGLE":
        aa = _channel(curves, pb, "rotation_axis_angle", 4, frames)
        axis = aa[:, 1:]
        norm = np.linalg.norm(axis, axis=1, keepdims=True)
        return geo.axis_angle_to_matrix(np.where(norm > 1e-12, axis / np.maximum(norm, 1e-12), 0.0) * aa[:, :1])
    from mathutils import Euler

    e = _channel(curves, pb, "rotation_euler", 3, frames)
    return np.array([np.array(Euler(v, mode).to_matrix()) for v in e])


def read_motion(obj, frames):
    """(poses (F, 24, 3) local axis-angle, trans (F, 3) pelvis position, metres, Y up): the SMPL
    motion that the action ``obj`` plays shows at ``frames`` (Blender frame numbers).  Channels
    without F-curves hold the bone's current value; bone locations other than the root's, bone
    scales, constraints and NLA strips are not part of an SMPL motion and are ignored."""
    geo = runtime.geometry()
    axes = geo.axes

    names = smpl_bones(obj)
    frames = [float(f) for f in frames]
    curves = _bone_curves(obj)
    bones = [obj.data.bones[n] for n in names]
    B = np.array([np.array(b.matrix_local.to_3x3()) for b in bones])  # (24, 3, 3)
    Q = np.stack([_rotation_matrices(curves, obj.pose.bones[n], frames) for n in names], axis=1)  # (F, 24, 3, 3)
    R_blender = B[None] @ Q @ np.swapaxes(B, -1, -2)[None]
    C = axes.YUP_TO_BLENDER
    R = C.T @ R_blender @ C
    poses = geo.matrix_to_axis_angle(np.ascontiguousarray(R))
    loc = _channel(curves, obj.pose.bones[names[0]], "location", 3, frames)
    trans = axes.points_from_blender(loc @ B[0].T + np.array(bones[0].head_local))
    return np.asarray(poses, dtype=np.float64), trans
