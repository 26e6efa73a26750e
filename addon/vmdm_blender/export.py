"""FBX and .blend output, written atomically (a temporary file beside the target, then rename).

FBX settings are chosen to survive other tools (Unity, Unreal, Maya, MotionBuilder):
* ``add_leaf_bones=False``: no extra "_end" bones that would not match the rig on re-import;
* ``bake_anim_use_nla_strips=False``, ``bake_anim_use_all_actions=False``: exactly one take, the
  armature's current action over the scene's frame range (the generated variations that are not
  assigned are not written as extra takes);
* ``bake_anim_simplify_factor=0``: every frame is keyed, nothing is "simplified" away;
* axes: ``axis_up='Y'``, ``axis_forward='-Z'`` (the exporter's default).  Blender's (x, y, z) is
  written as (x, z, -y); composed with vMDM -> Blender (x, y, z) -> (x, -z, y), the file holds
  vMDM's own axes: Y up, the character facing +Z, its left at +X.  Units: Blender's metres with the
  exporter's default unit handling (``apply_scale_options='FBX_SCALE_NONE'``, UnitScaleFactor from
  the scene), so other tools read the rig at its real size.

The rig's mannequin (mannequin.py) goes into an FBX only when asked (``mannequin=True``: a mesh
skinned to the armature, one cluster per bone); other meshes parented to the rig always go.  A
.blend copy keeps the mannequins unless ``mannequin=False``.
"""
import os

import bpy

FBX_SETTINGS = dict(
    use_selection=True,
    object_types={"ARMATURE", "MESH"},
    add_leaf_bones=False,
    bake_anim=True,
    bake_anim_use_nla_strips=False,
    bake_anim_use_all_actions=False,
    bake_anim_force_startend_keying=True,
    bake_anim_step=1.0,
    bake_anim_simplify_factor=0.0,
    axis_forward="-Z",
    axis_up="Y",
    primary_bone_axis="Y",
    secondary_bone_axis="X",
    use_armature_deform_only=False,
    armature_nodetype="NULL",
    apply_scale_options="FBX_SCALE_NONE",
    path_mode="AUTO",
)


def _temp_path(path):
    d, base = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(base)
    return os.path.join(d, f".{stem}.tmp-{os.getpid()}{ext}")


def export_fbx(path, rig, frame_range=None, mannequin=False, **overrides):
    """Writes ``rig`` (with its child meshes, its mannequin only with ``mannequin``) and its
    current action to ``path``.

    frame_range: (first, last); default the assigned action's range.  ``overrides`` change
    FBX_SETTINGS (e.g. ``global_scale``).  Returns the path."""
    from .mannequin import is_mannequin

    if rig is None or rig.type != "ARMATURE":
        raise ValueError("export needs an armature")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    scene = bpy.context.scene
    view_layer = bpy.context.view_layer
    action = rig.animation_data.action if rig.animation_data else None
    if frame_range is None and action is not None:
        frame_range = tuple(int(round(x)) for x in action.frame_range)
    kept = ([o for o in bpy.context.selected_objects], view_layer.objects.active, scene.frame_start, scene.frame_end)
    tmp = _temp_path(path)
    try:
        for o in kept[0]:
            o.select_set(False)
        for o in [rig] + [c for c in rig.children if c.type == "MESH" and (mannequin or not is_mannequin(c))]:
            o.select_set(True)
        view_layer.objects.active = rig
        if frame_range is not None:
            scene.frame_start, scene.frame_end = frame_range
        settings = dict(FBX_SETTINGS, **overrides)
        result = bpy.ops.export_scene.fbx(filepath=tmp, **settings)
        if "FINISHED" not in result:
            raise RuntimeError(f"FBX export of '{rig.name}' failed")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
        for o in bpy.context.selected_objects:
            o.select_set(False)
        for o in kept[0]:
            o.select_set(True)
        view_layer.objects.active = kept[1]
        scene.frame_start, scene.frame_end = kept[2], kept[3]
    return path


def save_blend(path, compress=True, mannequin=True):
    """Saves a copy of the current file to ``path`` (the open file keeps its own name); without
    ``mannequin``, the copy leaves out the rigs' mannequins (they stay in the open file)."""
    from .mannequin import is_mannequin

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = _temp_path(path)
    # Objects in no collection are not written: unlink the mannequins for the save, then put them back.
    unlinked = [] if mannequin else [(o, list(o.users_collection)) for o in bpy.data.objects if is_mannequin(o)]
    try:
        for obj, collections in unlinked:
            for c in collections:
                c.objects.unlink(obj)
        result = bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, compress=compress, check_existing=False)
        if "FINISHED" not in result:
            raise RuntimeError(f"could not save {path}")
        os.replace(tmp, path)
    finally:
        for obj, collections in unlinked:
            for c in collections:
                c.objects.link(obj)
        if os.path.exists(tmp):
            os.remove(tmp)
    return path
