"""Blender side of test_addon.py::test_addon_reliability (issue 13, "Work is never lost"): the
add-on enabled, disabled and re-enabled twice, its operators still running; every vmdm.* operator
called on the wrong object (none, a mesh, a camera, a non-SMPL armature), with a missing model
and with a corrupt one (garbage bytes, a truncated copy of the bundled model) reports an error
and changes nothing, without a traceback; Reload Model with a corrupt model (also a copy with
bytes flipped in its weights, which only a whole read finds) reports an error naming the file,
and a good model then reloads and generates; a failed or cancelled generation leaves the scene as it
was (objects, actions, active object, selection, frame range); one undo after a bake restores it;
the FBX take is named after the action (written here, read back with assimp by the pytest side).

Usage: blender -b --python addon_reliability.py -- MODEL TMPDIR OUT.json
"""
import os
import sys

import bpy  # first: bpy as a Python module puts Blender's own modules (addon_utils) on sys.path
import addon_utils

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import _support  # noqa: E402
from _support import call_traced, cancelling, diff, fcurves, results, select, undo_step, write_results  # noqa: E402

model, tmp, out_path = sys.argv[sys.argv.index("--") + 1:][:3]
bpy.ops.wm.read_factory_settings(use_empty=True)
ADDON = "vmdm_blender"
OPERATORS = ("VMDM_OT_create_smpl_rig", "VMDM_OT_generate_motion", "VMDM_OT_export_fbx", "VMDM_OT_inbetween_keys")


def registered():
    """(operators there, Scene.vmdm there, addon_utils' (default, loaded))."""
    return (all(hasattr(bpy.types, c) for c in OPERATORS), hasattr(bpy.types.Scene, "vmdm"),
            tuple(addon_utils.check(ADDON)))


# --- enable, disable, re-enable twice (as Preferences > Add-ons does) -------------------------------
cycle = []
for i in range(3):
    mod = addon_utils.enable(ADDON, default_set=True, handle_error=None)
    cycle.append(("enable", mod is not None, *registered()))
    if i < 2:
        addon_utils.disable(ADDON, default_set=True, handle_error=None)
        cycle.append(("disable", True, *registered()))
results["enable_disable_twice"] = dict(
    ok=all(on and ops and prop and loaded == (True, True) for step, on, ops, prop, loaded in cycle if step == "enable")
    and all(not ops and not prop and loaded == (False, False) for step, _, ops, prop, loaded in cycle if step == "disable")
    and len(cycle) == 5, cycle=[list(map(str, c)) for c in cycle])

from vmdm_blender import bake, operators, rig as rigmod  # noqa: E402  (the enabled add-on's modules)

status = sorted(bpy.ops.vmdm.create_smpl_rig())[0]
rig = rigmod.find_smpl_rig(bpy.context)
results["operator_runs_after_reenable"] = dict(ok=status == "FINISHED" and rig is not None and rigmod.is_smpl_rig(rig),
                                               status=status)
RIG = rig.name


def settings():
    return bpy.context.scene.vmdm  # fetched again after an undo (which rebuilds the data)


def snapshot():
    """What an operator may change: objects, actions (with their key counts and fake users), each
    object's action, the active object, the selection, the scene's range, frame and rate."""
    scene = bpy.context.scene
    active = bpy.context.view_layer.objects.active
    return dict(
        objects=sorted(bpy.data.objects.keys()),
        data=sorted(bpy.data.armatures.keys()) + sorted(bpy.data.meshes.keys()),
        actions={a.name: [sum(len(fc.keyframe_points) for fc in fcurves(a)), a.use_fake_user] for a in bpy.data.actions},
        object_actions={o.name: o.animation_data.action.name if o.animation_data and o.animation_data.action else None
                        for o in bpy.data.objects},
        active=active.name if active else None,
        selected=sorted(o.name for o in bpy.context.selected_objects),
        scene=[scene.frame_start, scene.frame_end, scene.frame_current, scene.render.fps, scene.render.fps_base])


def expect_error(key, name, fragment, **kw):
    """The operator reports an ERROR naming ``fragment``, prints no traceback, changes nothing."""
    _support.expect_error(key, name, fragment, snapshot=snapshot, **kw)


# --- a scene with the wrong objects -------------------------------------------------------------
bpy.ops.mesh.primitive_cube_add()
cube = bpy.context.active_object
bpy.ops.object.camera_add()
camera = bpy.context.active_object
bpy.ops.object.armature_add()
other = bpy.context.active_object
other.name = "OtherRig"
cdata = bpy.data.curves.new("Path", "CURVE")
cdata.dimensions = "3D"
spline = cdata.splines.new("POLY")
spline.points.add(1)
spline.points[1].co = (2.0, 0.0, 0.0, 1.0)
curve = bpy.data.objects.new("Path", cdata)
bpy.context.scene.collection.objects.link(curve)
scene = bpy.context.scene
scene.frame_start, scene.frame_end, scene.frame_current = 5, 17, 7
scene.render.fps = 24  # a bake would set 30: the snapshots would see it

s = settings()
s.model_path = model
s.steps, s.seed, s.num = 2, 0, 1
s.label_0 = "walk"  # actions get named walk_seedN

garbage = os.path.join(tmp, "garbage.pt")
with open(garbage, "wb") as f:
    f.write(os.urandom(4096))
truncated = os.path.join(tmp, "truncated.pt")
with open(model, "rb") as f:
    data = f.read()
with open(truncated, "wb") as f:
    f.write(data[:len(data) // 2])
flipped = os.path.join(tmp, "flipped.pt")  # 16 bytes of the weights inverted: the meta data reads, the checksum fails
with open(flipped, "wb") as f:
    at = 2 * len(data) // 3
    f.write(data[:at] + bytes(b ^ 0xFF for b in data[at:at + 16]) + data[at + 16:])
blocked = os.path.join(tmp, "a_file")  # a file where a folder should be: nothing can be written under it
open(blocked, "w").close()
bad_bvh = os.path.join(tmp, "garbage.bvh")
with open(bad_bvh, "wb") as f:
    f.write(b"HIERARCHY\nROOT \x00\xff\xfe garbage {{{ 1e999\n" + os.urandom(512))

WRONG = {"none": None, "mesh": cube, "camera": camera, "armature": other}
for what, obj in WRONG.items():
    select(obj)
    expect_error(f"add_mannequin_{what}", "add_mannequin", "select an SMPL rig")
    expect_error(f"inbetween_{what}", "inbetween_keys", "select the SMPL rig whose poses you keyed")
    expect_error(f"regenerate_{what}", "regenerate_upper_body", "select the SMPL rig whose action is to be edited")
    expect_error(f"follow_path_{what}", "follow_path", "select a Curve object")
    if what == "armature":  # an armature to retarget onto, but no SMPL rig to retarget from
        expect_error(f"retarget_{what}", "retarget_to_rig", "select the SMPL rig too")
    else:
        expect_error(f"retarget_{what}", "retarget_to_rig", "select your armature")
        expect_error(f"export_fbx_{what}", "export_fbx", "select the armature to export",
                     filepath=os.path.join(tmp, f"wrong_{what}.fbx"))
    expect_error(f"import_missing_file_{what}", "import_bvh_retargeted", "no such file",
                 filepath=os.path.join(tmp, "missing.bvh"))
    expect_error(f"import_corrupt_file_{what}", "import_bvh_retargeted", "Import BVH", filepath=bad_bvh)
select(bpy.data.objects[RIG])
expect_error("export_fbx_unwritable", "export_fbx", "a_file", filepath=os.path.join(blocked, "x.fbx"))
expect_error("export_blend_unwritable", "export_blend", "a_file", filepath=os.path.join(blocked, "x.blend"))

# --- missing and corrupt models, for every operator that reads one ---------------------------------
SAMPLERS = ("generate_motion", "inbetween_keys", "follow_path", "regenerate_upper_body")
for label, path, fragment in [("missing", os.path.join(tmp, "no_such_model.pt"), "No model file at"),
                              ("garbage", garbage, "not a vMDM model"),
                              ("truncated", truncated, "not a vMDM model")]:
    settings().model_path = path
    for what, obj in [("rig", bpy.data.objects[RIG]), ("camera", camera)]:
        select(obj, curve)
        for name in SAMPLERS:
            expect_error(f"{name}_{label}_model_{what}", name, fragment)
    expect_error(f"reload_then_generate_{label}_model", "generate_motion", os.path.basename(path))
    # Reload Model reads the file whole: an error that names it, no traceback, nothing changed
    expect_error(f"reload_model_{label}", "reload_model", os.path.basename(path))
settings().model_path = flipped  # only a whole read finds this one: the panel's meta data reads fine
expect_error("reload_model_flipped", "reload_model", os.path.basename(flipped))
results["reload_model_flipped"]["ok"] &= "checksum" in results["reload_model_flipped"]["message"]

# --- after a corrupt model the add-on is still usable: a good one reloads and generates ------------
settings().model_path = model
status, msg, tb = call_traced("reload_model")
results["reload_good_model_after_corrupt"] = dict(ok=status == "FINISHED" and not tb, status=status, message=msg)
select(bpy.data.objects[RIG])
CAMERA = camera.name
status, msg, before, made, after = undo_step("generate_motion", snapshot)  # and undone: the scene as it was
new_actions = sorted(set(made["actions"]) - set(before["actions"]))
results["generate_after_corrupt_reload"] = dict(ok=status == "FINISHED" and len(new_actions) == 1
                                                and made["object_actions"][RIG] == new_actions[0] and not diff(before, after),
                                                status=status, message=msg, new_actions=new_actions,
                                                changed_after_undo=diff(before, after))
camera = bpy.data.objects[CAMERA]  # the undo rebuilt the data: fetch again

# --- a failed or cancelled generation leaves the scene as it was ---------------------------------
rig = bpy.data.objects[RIG]
select(camera)  # Generate would make a new rig (with its mannequin and the ground)
before = snapshot()


def failing_generate(**kw):
    raise RuntimeError("simulated sampling failure")


from vmdm_blender import api  # noqa: E402

real_generate = api.generate
api.generate = failing_generate
try:
    status, msg, tb = call_traced("generate_motion")
finally:
    api.generate = real_generate
results["generate_fails_in_sampling"] = dict(
    ok=status == "ERROR" and "simulated sampling failure" in msg and not tb and not diff(before, snapshot()),
    status=status, message=msg, changed=diff(before, snapshot()))

with cancelling() as reports:
    status, msg, tb = call_traced("generate_motion")
seen = [done for done, _ in reports]
results["generate_cancelled"] = dict(ok=status == "CANCELLED" and bool(seen) and not tb and not diff(before, snapshot()),
                                     status=status, progress=seen, changed=diff(before, snapshot()))

# baking fails halfway: a new rig made, the first of two motions baked, then an error
real_bake = bake.bake
calls = []


def bake_then_fail(motion, obj, *a, **kw):
    calls.append(obj.name)
    if len(calls) == 2:
        raise RuntimeError("simulated bake failure")
    return real_bake(motion, obj, *a, **kw)


for what, active in [("new_rig", camera), ("existing_rig", rig)]:
    if what == "existing_rig":  # the rig plays an action: it must keep playing it, keys and all
        act = bpy.data.actions.new("Keyed")
        rig.animation_data_create().action = act
        pb = rig.pose.bones["pelvis"]
        pb.keyframe_insert("location", frame=5, group="pelvis")
    select(active)
    settings().num = 2
    before = snapshot()
    calls.clear()
    bake.bake = bake_then_fail
    try:
        status, msg, tb = call_traced("generate_motion")
    finally:
        bake.bake = real_bake
        settings().num = 1
    changed = diff(before, snapshot())
    results[f"generate_fails_while_baking_{what}"] = dict(
        ok=status == "ERROR" and "simulated bake failure" in msg and len(calls) == 2 and not tb and not changed,
        status=status, message=msg, bakes=calls, changed=changed)

# --- undo after a bake restores the scene ------------------------------------------------------------
for what, active in [("new_rig", "Camera"), ("existing_rig", RIG)]:
    select(bpy.data.objects[active])
    status, msg, before, made, after = undo_step("generate_motion", snapshot)
    bpy.ops.ed.redo()  # the bake was its own undo step: redo brings it back, exactly
    redone = snapshot()
    bpy.ops.ed.undo()
    new_actions = sorted(set(made["actions"]) - set(before["actions"]))
    results[f"undo_generate_{what}"] = dict(
        ok=status == "FINISHED" and len(new_actions) == 1 and made["scene"][:2] != before["scene"][:2]
        and (made["objects"] != before["objects"]) == (what == "new_rig") and not diff(before, after)
        and not diff(made, redone) and not diff(before, snapshot()),
        status=status, message=msg, new_actions=new_actions, changed_after_undo=diff(before, after),
        redo_differs=diff(made, redone))
results["undo_in_bl_options"] = dict(ok=all("UNDO" in getattr(operators, c).bl_options for c in (
    "VMDM_OT_generate_motion", "VMDM_OT_inbetween_keys", "VMDM_OT_follow_path", "VMDM_OT_regenerate_upper_body",
    "VMDM_OT_import_bvh_retargeted", "VMDM_OT_create_smpl_rig", "VMDM_OT_add_mannequin", "VMDM_OT_retarget_to_rig")))

# --- the FBX take is named after the action ------------------------------------------------------
rig = bpy.data.objects[RIG]
select(rig)
status, msg, tb = call_traced("generate_motion")
baked = rig.animation_data.action.name
settings().seed = 5
status2, _, _ = call_traced("generate_motion")  # a second variation: it must not become a second take
assigned = rig.animation_data.action.name
fbx = os.path.join(tmp, "take.fbx")
status3, _, _ = call_traced("export_fbx", filepath=fbx)
results["fbx_written"] = dict(ok=status == status2 == status3 == "FINISHED" and baked != assigned and os.path.isfile(fbx)
                              and bpy.context.scene.name == "Scene", scene_after=bpy.context.scene.name)
taken = bpy.data.scenes.new(assigned)  # another scene has the action's name: both names come back
fbx2 = os.path.join(tmp, "take_other_scene.fbx")
status4, _, _ = call_traced("export_fbx", filepath=fbx2)
results["fbx_scene_names_restored"] = dict(ok=status4 == "FINISHED" and taken.name == assigned
                                           and bpy.context.scene.name == "Scene" and os.path.isfile(fbx2),
                                           names=sorted(bpy.data.scenes.keys()))
results["fbx"] = dict(ok=True, files=[fbx, fbx2], action=assigned, other_action=baked)

write_results(out_path)
