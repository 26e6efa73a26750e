"""Root motion for game engines: an SMPL rig's action as an engine expects it, for FBX export.

Conventions (``MODES``):

* ``NONE`` "As Generated": the pelvis carries the travel (what the add-on bakes);
* ``IN_PLACE``: the root trajectory is taken off the pelvis, so the motion plays on the spot; the
  trajectory is kept as custom properties of the armature object, animated in the same action:
  ``vmdm_root_x``, ``vmdm_root_y`` (Blender axes, the rig's units) and ``vmdm_root_yaw``
  (radians about +Z, 0 = facing -Y), plus ``vmdm_root_travel`` (the net x, y, yaw) on the object
  and the action (written into the FBX as properties of the armature node);
* ``ROOT_BONE``: a bone ``root`` at the floor (the parent of ``pelvis``, rest at the origin with
  the armature's axes) carries the trajectory, location (x, y, 0) and the facing yaw about +Z; the
  pelvis moves relative to it (Unreal's root motion, Unity's Generic "Root node" / a Humanoid
  avatar's root).

The trajectory is ``vmdm.root.root_trajectory``: the pelvis's floor position (filtered over
``smooth_position`` seconds, default 0: right under the pelvis, so the hips keep a constant
horizontal offset of zero from the root and the root carries all the travel) and its facing
(filtered over ``smooth`` seconds, default 0.25 s, so the root does not swing with the hips at each
step); the filters wrap around for cyclic actions, whose last key repeats the first.

Engines (``ENGINES``, FBX axes and units):

* ``DEFAULT``: vMDM's own FBX (export.FBX_SETTINGS: Y up, the character facing +Z, Blender's
  default unit handling: an armature node scaled 100 over centimetre units);
* ``UNREAL``: Z up, the character facing -Y of the file (Unreal's +Y, as its mannequin's skeletal
  mesh), centimetres in the data itself (the rig is rebuilt ×100, UnitScaleFactor 1, no scaled
  node);
* ``UNITY``: Y up, facing +Z, metres (UnitScaleFactor 100, no scaled node).

The engine rig is a temporary armature (a copy of the SMPL rig's bones, scaled to the engine's
units, with the root bone for ``ROOT_BONE``) that plays a new action computed from the one the SMPL
rig plays (``bake.read_motion``, which evaluates F-curve modifiers, so loops come out whole);
:func:`remove_engine_rig` deletes it with its data after the export.
"""
import bpy
import numpy as np
from mathutils import Matrix

from . import bake, compat, runtime

MODES = [
    ("NONE", "As Generated", "The pelvis carries the travel (the motion as baked)"),
    ("IN_PLACE", "In Place", "The root stays at the origin; the travel is stored as animated custom properties "
                             "(vmdm_root_x, vmdm_root_y, vmdm_root_yaw) of the armature"),
    ("ROOT_BONE", "Root Bone", "A 'root' bone at the floor carries the travel and facing, the hips move relative "
                               "to it (Unreal root motion, Unity root node)"),
]
ENGINES = [
    ("DEFAULT", "vMDM", "Y up, facing +Z, Blender's default units (an armature node scaled 100, centimetres)"),
    ("UNREAL", "Unreal", "Z up, facing +Y in Unreal, centimetres in the bones and tracks"),
    ("UNITY", "Unity", "Y up, facing +Z, metres"),
]
# (units per metre of the engine rig, FBX exporter settings over export.FBX_SETTINGS)
ENGINE_FBX = {
    "DEFAULT": (1.0, {}),
    "UNREAL": (100.0, dict(axis_up="Z", axis_forward="Y", apply_unit_scale=False,
                           apply_scale_options="FBX_SCALE_ALL", global_scale=0.01)),
    "UNITY": (1.0, dict(axis_up="Y", axis_forward="-Z", apply_unit_scale=True,
                        apply_scale_options="FBX_SCALE_ALL", global_scale=1.0)),
}
ROOT_BONE = "root"
TRAVEL_PROPS = ("vmdm_root_x", "vmdm_root_y", "vmdm_root_yaw")
ENGINE_RIG_TAG = "vmdm_engine_rig"
DEFAULT_SMOOTH_S = 0.25


def check(mode, engine="DEFAULT"):
    if mode not in {m[0] for m in MODES}:
        raise ValueError(f"unknown root motion '{mode}' (choose {', '.join(m[0] for m in MODES)})")
    if engine not in ENGINE_FBX:
        raise ValueError(f"unknown engine '{engine}' (choose {', '.join(ENGINE_FBX)})")


def source_motion(rig):
    """(Blender frames, poses, trans (vMDM axes, metres), cyclic) of the action the SMPL rig plays,
    over the action's frame range."""
    action = rig.animation_data.action if rig.animation_data else None
    if action is None:
        raise ValueError(f"'{rig.name}' plays no action (generate or import a motion first)")
    start, end = action.frame_range
    frames = list(range(int(round(start)), int(round(end)) + 1))
    if len(frames) < 2:
        raise ValueError(f"the action '{action.name}' is a single frame")
    poses, trans = bake.read_motion(rig, frames)
    return frames, poses, trans, bool(action.get("vmdm_loop"))


def _yaw_quaternions(yaw):
    """(F,) angles about Blender's +Z -> (F, 4) wxyz."""
    q = np.zeros((len(yaw), 4))
    q[:, 0], q[:, 3] = np.cos(yaw / 2), np.sin(yaw / 2)
    return q


def _write_channel(channels, data_path, group, frames, values):
    """One new F-curve per column of ``values`` (F, n) at ``data_path`` indices 0..n-1."""
    values = np.asarray(values, dtype=np.float64).reshape(len(frames), -1)
    for i in range(values.shape[1]):
        bake.write_keys(compat.new_fcurve(channels, data_path, i, group), frames, values[:, i])


def _build_armature(rig, name, scale, root_bone, collection):
    """A new armature object with ``rig``'s bones scaled by ``scale``, and a ``root`` bone at the
    origin (the pelvis's parent) with ``root_bone``; at the identity transform in ``collection``."""
    view_layer = bpy.context.view_layer
    active, selected = view_layer.objects.active, list(bpy.context.selected_objects)
    arm = rig.data.copy()
    arm.name = name
    obj = bpy.data.objects.new(name, arm)
    obj[ENGINE_RIG_TAG] = rig.name
    collection.objects.link(obj)
    try:
        if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        for o in selected:
            o.select_set(False)
        obj.select_set(True)
        view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        ebs = arm.edit_bones
        if scale != 1.0:  # all ends read first: a connected child's head is its parent's tail
            ends = [(eb, eb.head * scale, eb.tail * scale) for eb in ebs]
            for eb, head, tail in ends:
                eb.head, eb.tail = head, tail
        if root_bone:
            root = ebs.new(ROOT_BONE)
            root.head, root.tail, root.roll = (0.0, 0.0, 0.0), (0.0, 0.25 * scale, 0.0), 0.0
            pelvis = ebs[bake.smpl_bones(rig)[0]]
            pelvis.use_connect = False
            pelvis.parent = root
        bpy.ops.object.mode_set(mode="OBJECT")
    finally:
        obj.select_set(False)
        for o in selected:
            o.select_set(True)
        view_layer.objects.active = active
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def _copy_meshes(rig, obj, meshes, scale):
    """Copies of ``meshes`` (children of ``rig``) on ``obj``: same vertex groups, the armature
    modifiers pointing at ``obj``, the vertices scaled to the engine's units."""
    for child in meshes:
        mesh = child.data.copy()
        if scale != 1.0:
            mesh.transform(Matrix.Scale(scale, 4))
        copy = child.copy()
        copy.data = mesh
        copy.animation_data_clear()
        for coll in obj.users_collection:
            coll.objects.link(copy)
        copy.parent = obj
        copy.matrix_parent_inverse = Matrix.Identity(4)
        copy.matrix_basis = Matrix.Identity(4)
        for mod in copy.modifiers:
            if mod.type == "ARMATURE" and mod.object == rig:
                mod.object = obj
        copy[ENGINE_RIG_TAG] = child.name
        if "vmdm_mannequin" in copy:  # the body of the engine rig now
            copy["vmdm_mannequin"] = obj.name


def engine_rig(rig, mode="ROOT_BONE", engine="DEFAULT", smooth=DEFAULT_SMOOTH_S, smooth_position=0.0, meshes=(),
               name=None, collection=None):
    """A new armature that plays ``rig``'s action (an SMPL rig) in the root-motion convention
    ``mode`` and the units of ``engine``, with copies of ``meshes`` (children of ``rig``) skinned
    to it; the root's facing filtered over ``smooth`` seconds, its floor position over
    ``smooth_position``.  Returns (object, action); the action is named after ``rig``'s and carries
    ``vmdm_root_motion``, ``vmdm_engine`` and ``vmdm_root_travel``."""
    runtime.get_vmdm()  # puts vmdm on sys.path
    from vmdm import axes
    from vmdm.root import root_trajectory, to_root_frame

    check(mode, engine)
    bake.smpl_bones(rig)
    frames, poses, trans, cyclic = source_motion(rig)
    source_action = rig.animation_data.action
    scale = ENGINE_FBX[engine][0]
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    floor, yaw = root_trajectory(poses, trans, sigma=max(0.0, smooth_position) * fps, yaw_sigma=max(0.0, smooth) * fps,
                                 cyclic=cyclic)
    if mode == "ROOT_BONE":
        poses, trans = to_root_frame(poses, trans, floor, yaw)
    elif mode == "IN_PLACE":
        trans = np.array(trans)
        trans[:, 0] -= floor[:, 0]
        trans[:, 2] -= floor[:, 1]
    floor_b = axes.points_to_blender(np.column_stack([floor[:, 0], np.zeros(len(floor)), floor[:, 1]])) * scale

    collection = collection or (rig.users_collection[0] if rig.users_collection else bpy.context.scene.collection)
    obj = _build_armature(rig, name or f"{rig.name}_{engine.lower()}", scale, mode == "ROOT_BONE", collection)
    _copy_meshes(rig, obj, meshes, scale)
    names = bake.smpl_bones(obj)
    quats, loc = bake.pose_channels(obj, poses, np.asarray(trans) * scale)
    action = bpy.data.actions.new(source_action.name)
    key = np.asarray(frames, dtype=np.float64)
    bake.key_bones(obj, action, {n: quats[:, j] for j, n in enumerate(names)}, (names[0], loc), key)
    channels = compat.fcurves_for(action, obj)
    travel = [float(floor_b[-1, 0] - floor_b[0, 0]), float(floor_b[-1, 1] - floor_b[0, 1]), float(yaw[-1] - yaw[0])]
    if mode == "ROOT_BONE":
        pb = obj.pose.bones[ROOT_BONE]
        _write_channel(channels, pb.path_from_id("rotation_quaternion"), ROOT_BONE, key, _yaw_quaternions(yaw))
        _write_channel(channels, pb.path_from_id("location"), ROOT_BONE, key, floor_b)
    elif mode == "IN_PLACE":
        for prop, values in zip(TRAVEL_PROPS, (floor_b[:, 0], floor_b[:, 1], yaw)):
            obj[prop] = float(values[0])
            _write_channel(channels, f'["{prop}"]', "Root Motion", key, values)
    for holder in (obj, action):
        holder["vmdm_root_motion"] = mode
        holder["vmdm_engine"] = engine
        holder["vmdm_root_travel"] = travel
    for k in ("vmdm_labels", "vmdm_fps", "vmdm_seed", "vmdm_row", "vmdm_loop", "vmdm_travel"):
        if k in source_action:
            action[k] = source_action[k]
    if source_action.use_frame_range:
        action.use_frame_range = True
        action.frame_start, action.frame_end = source_action.frame_start, source_action.frame_end
    return obj, action


def remove_engine_rig(obj):
    """Deletes an engine rig made by :func:`engine_rig`: its mesh copies, action and data."""
    action = obj.animation_data.action if obj.animation_data else None
    for child in list(obj.children):
        if ENGINE_RIG_TAG in child:
            mesh = child.data
            bpy.data.objects.remove(child, do_unlink=True)
            if mesh is not None and mesh.users == 0:
                bpy.data.meshes.remove(mesh)
    arm = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    if arm.users == 0:
        bpy.data.armatures.remove(arm)
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)
