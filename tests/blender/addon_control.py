"""Blender side of test_addon.py::test_control_operators: the panel's length and label schedule,
and the three control operators (bpy.ops.vmdm.inbetween_keys, follow_path, regenerate_upper_body)
called as the panel calls them, with the bundled model and few DDIM steps: what each makes,
measured as Blender evaluates the rig; their user errors; cancel (nothing changes) and undo (one
step restores the previous action).  Headless Blender runs the operators in place (no modal loop),
so cancel is exercised by cancelling the job's token from its progress report, as Esc does.

Runs with either engine: in Blender's Python, or as a separate process with VMDM_ENGINE=process
(test_addon.py runs both).

Usage: blender -b --python addon_control.py -- MODEL OUT.json
"""
import json
import math
import os
import sys

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import vmdm_blender  # noqa: E402
from _support import (call, cancelling, draw_panels, expect_error, fcurves, results, select, undo_step,  # noqa: E402
                      write_results)
from vmdm_blender import api, bake, operators, rig as rigmod, runtime  # noqa: E402

model, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()

import vmdm  # noqa: E402  (the add-on put it on sys.path)
from vmdm import axes  # noqa: E402

NAMES = rigmod.smpl_skeleton()[0]
LEGS = vmdm._core.joints_from_names("legs")
ARMS = vmdm._core.joints_from_names("arms")


def settings():
    return bpy.context.scene.vmdm  # fetched again after an undo (which rebuilds the data)


def heads(rig, frame):
    """(24, 3) world positions of the rig's joints (bone heads) at ``frame``, as Blender evaluates them."""
    bpy.context.scene.frame_set(frame)
    mw = rig.matrix_world
    return np.array([tuple(mw @ rig.pose.bones[n].head) for n in NAMES])


def track(rig, frames):
    return np.stack([heads(rig, f) for f in frames])


def snapshot(rig_name):
    """What an operator may change: the actions and their keys, the rig's action, the scene's range and rate."""
    scene = bpy.context.scene
    rig = bpy.data.objects.get(rig_name)
    return dict(actions={a.name: [tuple(k.co) for fc in fcurves(a) for k in fc.keyframe_points] for a in bpy.data.actions},
                rig_action=rig.animation_data.action.name if rig and rig.animation_data and rig.animation_data.action else None,
                scene=[scene.frame_start, scene.frame_end, scene.render.fps, scene.render.fps_base, scene.frame_current],
                objects=sorted(bpy.data.objects.keys()))


def cancel_after_first_window(key, name, rig_name):
    """The operator with its job cancelled at its first progress report (after the first of its
    windows), as Esc cancels the modal run: CANCELLED, and nothing in the scene changed."""
    before = snapshot(rig_name)
    with cancelling() as seen:
        status, msg = call(name)
    results[key] = dict(ok=status == "CANCELLED" and seen and seen[0][1] >= 2 and snapshot(rig_name) == before,
                        status=status, progress=seen, message=msg)


def undo_restores(key, name, rig_name):
    """One undo step after the operator (run as a button click runs it: with undo) gives the rig
    its previous action back and removes the new one."""
    status, msg, before, made, after = undo_step(name, lambda: snapshot(rig_name))
    new_actions = sorted(set(made["actions"]) - set(before["actions"]))
    results[key] = dict(ok=status == "FINISHED" and len(new_actions) == 1 and made["rig_action"] == new_actions[0]
                        and after["actions"] == before["actions"] and after["rig_action"] == before["rig_action"],
                        status=status, message=msg, new=new_actions, rig_action_after_undo=after["rig_action"])


s = settings()
s.model_path = model
s.steps, s.seed = 10, 0
vocab = vmdm.load_model(model).labels
contents = vocab["content"]
assert "walk" in contents and "run" in contents, contents
other = next(c for c in ("raise-up-both-hands", "wave-both-hands", "bow") if c in contents)
results["undo_in_bl_options"] = dict(ok=all("UNDO" in getattr(operators, c).bl_options for c in (
    "VMDM_OT_inbetween_keys", "VMDM_OT_follow_path", "VMDM_OT_regenerate_upper_body")))

# --- the panel: length in seconds and a label schedule (seconds) --------------------------------
# With the engine out of process (VMDM_ENGINE=process) the schedule's order and range are checked
# by `vmdm sample --schedule`, which speaks in frames: PROCESS_FRAGMENTS are its words.
OUT_OF_PROCESS = runtime.out_of_process()
results["engine_mode"] = dict(ok=True, message=runtime.engine_mode())
PROCESS_FRAGMENTS = {"schedule_not_at_0": "must start at frame 0", "schedule_past_end": "past the motion's end (90 frames)",
                     "schedule_same_frame": "frames must increase (frame 0 follows frame 0)"}
s.label_0 = "walk"
s.length = 3.0
for key, schedule, fragment in [
        ("schedule_not_at_0", "1:content=walk", "must start at 0 s"),
        ("schedule_syntax", "0content=walk", "expected SECONDS:field=value"),
        ("schedule_not_field_value", "0:walk", "is not field=value"),
        ("schedule_unknown_value", "0:content=swim", "'swim' is not a content"),
        ("schedule_unknown_field", "0:mood=happy", "no label field 'mood'"),
        ("schedule_past_end", "0:content=walk,4:content=run", "past the motion's end (3 s)"),
        ("schedule_not_increasing", "0:content=walk,2:content=run,1:content=walk", "must increase"),
        # read by the core's parser (vmdm.parse_label_schedule), as `vmdm sample --schedule`
        ("schedule_same_frame", "0:content=walk,0.01:content=run", "times must increase, at least one frame apart")]:
    s.schedule = schedule
    expect_error(key, "generate_motion", PROCESS_FRAGMENTS.get(key, fragment) if OUT_OF_PROCESS else fragment)
results["schedule_errors_made_nothing"] = dict(ok=not bpy.data.actions and not bpy.data.objects)

s.schedule = "0:content=walk,1.6:content=run"
status, msg = call("generate_motion")
rig = rigmod.find_smpl_rig(bpy.context)
walk_run = rig.animation_data.action if rig else None
scene = bpy.context.scene
results["generate_long_with_schedule"] = dict(
    ok=status == "FINISHED" and walk_run is not None and tuple(walk_run.frame_range) == (1.0, 90.0)
    and (scene.frame_start, scene.frame_end) == (1, 90) and json.loads(walk_run["vmdm_labels"]) == {"content": "walk"},
    status=status, message=msg, frame_range=list(walk_run.frame_range) if walk_run else None)
source_track = track(rig, range(1, 91))
speed = np.linalg.norm(np.diff(source_track[:, 0, :2], axis=0), axis=1) * 30  # pelvis, m/s on the floor
results["generate_long_moves"] = dict(ok=bool(speed.mean() > 0.3),
                                      walk_speed=float(speed[:40].mean()), run_speed=float(speed[-30:].mean()))
RIG, WALK_RUN = rig.name, walk_run.name

# --- reading an action back is the exact inverse of the bake ------------------------------------
poses, trans = bake.read_motion(rig, range(1, 91))
back = vmdm.Motion(poses=poses, trans=trans).positions  # FK, vMDM axes, armature space
blender_now = axes.points_from_blender(source_track)     # the rig stands at the origin
results["read_motion_inverts_bake"] = dict(ok=float(np.abs(back - blender_now).max()) < 1e-4,
                                           max_error_m=float(np.abs(back - blender_now).max()))

# --- in-between keyed poses -----------------------------------------------------------------------
s.length, s.schedule = 0.0, ""
keyed = rigmod.create_smpl_rig(name="Keyed", mannequin=False, ground=False)
keyed.location = (0.0, 3.0, 0.0)  # keys, joints and results are compared in the world
KEYED = keyed.name
select(keyed)
expect_error("inbetween_no_action", "inbetween_keys", "plays no action")
KEYS = [(10, 1), (45, 41), (85, 81)]  # (frame of the source motion, frame keyed on the rig)


def key_pose(src_frame, frame):
    """Pose the rig as the source rig is at ``src_frame`` and key it, as an animator does (pose, I)."""
    bpy.context.scene.frame_set(src_frame)
    for n in NAMES:
        pb, src = keyed.pose.bones[n], rig.pose.bones[n]
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = src.rotation_quaternion
        pb.keyframe_insert("rotation_quaternion", frame=frame, group=n)
    keyed.pose.bones["pelvis"].location = rig.pose.bones["pelvis"].location
    keyed.pose.bones["pelvis"].keyframe_insert("location", frame=frame, group="pelvis")


key_pose(*KEYS[0])
expect_error("inbetween_one_key", "inbetween_keys", "at least two poses")
for src_frame, frame in KEYS[1:]:
    key_pose(src_frame, frame)
keyed_action = keyed.animation_data.action.name
key_frames = [f for _, f in KEYS]
keyed_world = track(keyed, key_frames)
results["keys_are_the_source_poses"] = dict(  # the keyed rig shows the source's poses, moved by 3 m
    ok=float(np.abs(keyed_world - source_track[[f - 1 for f, _ in KEYS]] - [0, 3, 0]).max()) < 1e-4)

select(None)
expect_error("inbetween_nothing_selected", "inbetween_keys", "select the SMPL rig whose poses you keyed")
select(keyed)
bpy.context.scene.render.fps = 24
expect_error("inbetween_scene_fps", "inbetween_keys", "set the scene's frame rate to 30")
bpy.context.scene.render.fps = 30
cancel_after_first_window("inbetween_cancel", "inbetween_keys", KEYED)
undo_restores("inbetween_undo", "inbetween_keys", KEYED)

keyed = bpy.data.objects[KEYED]
select(keyed)
bpy.ops.object.mode_set(mode="POSE")  # where an animator keys poses: the operator leaves it so
status, msg = call("inbetween_keys")
results["inbetween_stays_in_pose_mode"] = dict(ok=keyed.mode == "POSE")
bpy.ops.object.mode_set(mode="OBJECT")
action = keyed.animation_data.action
err = np.linalg.norm(track(keyed, key_frames) - keyed_world, axis=-1)  # (keys, joints), metres
filled = track(keyed, range(1, 82))
step = np.linalg.norm(np.diff(filled, axis=0), axis=-1)  # joint travel per frame
counts = {len(fc.keyframe_points) for fc in fcurves(action)}
results["inbetween"] = dict(
    ok=status == "FINISHED" and action.name != keyed_action and keyed_action in bpy.data.actions
    and tuple(action.frame_range) == (1.0, 81.0) and counts == {81} and len(fcurves(action)) == 24 * 4 + 3
    and float(err.mean(axis=1).max()) <= 0.02 and float(err.max()) <= 0.02 and float(step.max()) < 0.25,
    status=status, message=msg, action=action.name, keys_per_curve=sorted(counts),
    key_error_mean_m=[float(e) for e in err.mean(axis=1)], key_error_max_m=float(err.max()),
    max_joint_step_m=float(step.max()), pelvis_travel_m=float(np.linalg.norm(filled[-1, 0] - filled[0, 0])))
kept = bpy.data.actions[keyed_action]
results["inbetween_keeps_keyed_action"] = dict(
    ok=sorted({int(k.co[0]) for fc in fcurves(kept) for k in fc.keyframe_points}) == key_frames)
# From a script: the function the operator uses, with the same settings, makes the same action.
op_keys = [tuple(k.co) for fc in fcurves(action) for k in fc.keyframe_points]
OP_ACTION = action.name
keyed.animation_data.action = kept
scripted = api.inbetween_keys(keyed, model, {"content": "walk"}, steps=10, seed=0)
results["inbetween_api_is_the_operator"] = dict(
    ok=scripted.name not in (OP_ACTION, keyed_action) and keyed.animation_data.action == scripted
    and np.allclose([tuple(k.co) for fc in fcurves(scripted) for k in fc.keyframe_points], op_keys, atol=1e-6),
    action=scripted.name)

# --- follow path ----------------------------------------------------------------------------------
walker = rigmod.create_smpl_rig(name="Walker", mannequin=False, ground=False)
walker.location, walker.rotation_euler = (0.5, -1.0, 0.0), (0.0, 0.0, math.radians(40))  # any placement
WALKER = walker.name
cdata = bpy.data.curves.new("Path", "CURVE")
cdata.dimensions = "3D"
spline = cdata.splines.new("BEZIER")
spline.bezier_points.add(2)
for bp, co in zip(spline.bezier_points, [(0.0, 0.0, 0.0), (2.0, 1.0, 0.3), (4.0, 0.0, 0.0)]):
    bp.co = co
    bp.handle_left_type = bp.handle_right_type = "AUTO"
cdata.resolution_u = 24
curve = bpy.data.objects.new("Path", cdata)
bpy.context.scene.collection.objects.link(curve)
curve.location, curve.rotation_euler = (1.0, 0.5, 0.0), (0.0, 0.0, math.radians(-30))
s = settings()
s.length = 3.0
select(walker)
expect_error("follow_path_no_curve", "follow_path", "select a Curve object")
select(curve, walker)
cancel_after_first_window("follow_path_cancel", "follow_path", WALKER)
undo_restores("follow_path_undo", "follow_path", WALKER)
curve, walker = bpy.data.objects["Path"], bpy.data.objects[WALKER]
cdata = curve.data
select(curve, walker)
status, msg = call("follow_path")
action = walker.animation_data.action if walker.animation_data else None

# the curve in the world, densely, and the rig's pelvis over the floor
ev = curve.evaluated_get(bpy.context.evaluated_depsgraph_get())
mesh = ev.to_mesh()
pts = np.array([tuple(ev.matrix_world @ v.co) for v in mesh.vertices])[:, :2]
ev.to_mesh_clear()
t = np.linspace(0, 1, 50, endpoint=False)[None, :, None]
dense = np.concatenate([(pts[:-1, None] * (1 - t) + pts[1:, None] * t).reshape(-1, 2), pts[-1:]])
pelvis = track(walker, range(1, 91))[:, 0, :2]
dist = np.linalg.norm(pelvis[:, None] - dense[None], axis=-1).min(axis=1)
results["follow_path"] = dict(
    ok=status == "FINISHED" and action is not None and tuple(action.frame_range) == (1.0, 90.0)
    and float(dist.mean()) <= 0.10 and float(np.linalg.norm(pelvis[0] - pts[0])) < 0.1
    and float(np.linalg.norm(pelvis[-1] - pts[-1])) < 0.1,
    status=status, message=msg, mean_distance_m=float(dist.mean()), max_distance_m=float(dist.max()),
    start_m=float(np.linalg.norm(pelvis[0] - pts[0])), end_m=float(np.linalg.norm(pelvis[-1] - pts[-1])))
cdata.bevel_depth = 0.05
expect_error("follow_path_bevelled", "follow_path", "has a bevel")
cdata.bevel_depth = 0.0
spline2 = cdata.splines.new("POLY")
spline2.points.add(1)
spline2.points[1].co = (1.0, 1.0, 0.0, 1.0)
expect_error("follow_path_two_splines", "follow_path", "not one spline")
cdata.splines.remove(spline2)

# --- regenerate upper body (of the walk-run made above) -------------------------------------------
rig = bpy.data.objects[RIG]
rig.animation_data.action = bpy.data.actions[WALK_RUN]
select(rig)
s = settings()
s.label_0 = other
cancel_after_first_window("regenerate_cancel", "regenerate_upper_body", RIG)
undo_restores("regenerate_undo", "regenerate_upper_body", RIG)
rig = bpy.data.objects[RIG]
select(rig)
status, msg = call("regenerate_upper_body")
action = rig.animation_data.action
edited = track(rig, range(1, 91))
legs = np.linalg.norm(edited[:, LEGS] - source_track[:, LEGS], axis=-1)
arms = np.linalg.norm(edited[:, ARMS] - source_track[:, ARMS], axis=-1)
results["regenerate_upper_body"] = dict(
    ok=status == "FINISHED" and action.name != WALK_RUN and tuple(action.frame_range) == (1.0, 90.0)
    and float(legs.max()) <= 1e-3 and float(arms.max()) > 0.05 and json.loads(action["vmdm_labels"]) == {"content": other},
    status=status, message=msg, label=other, legs_max_error_m=float(legs.max()), arms_mean_change_m=float(arms.mean()))
select(None)
expect_error("regenerate_nothing_selected", "regenerate_upper_body", "select the SMPL rig")

# --- the panel's draw code names existing properties and operators -------------------------------
settings().length = 5.0
log = draw_panels(bpy.context)
results["panel"] = dict(ok=all(x in log for x in [("prop", "length"), ("prop", "schedule"), ("label", "150 frames, 3 windows"),
                                                   ("operator", "vmdm.inbetween_keys"), ("operator", "vmdm.follow_path"),
                                                   ("operator", "vmdm.regenerate_upper_body")]), log=log)

write_results(out_path)
