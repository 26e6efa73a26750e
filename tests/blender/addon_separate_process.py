"""Blender side of test_addon.py::test_engine_separate_process: the add-on in a Blender where
``vmdm._core`` cannot be imported (the pytest side points the module path at an empty folder and
leaves build/python off PYTHONPATH, as on Blender 5.1's Python 3.13), so Auto runs the engine as a
separate process (engine.py).  Every sampling operator works and ``vmdm`` is never imported:
the panel (labels from the checkpoint read without the core), Generate (new rig, two variations),
Generate onto the rig, a long motion with a schedule, In-between, Follow Path, Regenerate Upper
Body; cancel stops the child and changes nothing; a child killed mid-run (a crash) and a corrupt
model are error reports with the engine's message, the scene unchanged; Reload Model checks the
file through the engine; Loop says it needs the in-Blender engine; the resident server
(VMDM_ENGINE_SERVE=1) serves the next generations and stops with the add-on.  The motions baked
are read back (bake.read_motion) and written for the pytest side, which compares them with the
same seeds sampled in Python.

Usage: blender -b --python addon_separate_process.py -- MODEL TMPDIR OUT.json
"""
import json
import os
import shutil
import signal
import sys
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import vmdm_blender  # noqa: E402
from _support import call, cancelling, draw_panels, expect_error, fcurves, results, select, write_results  # noqa: E402
from vmdm_blender import api, bake, engine, operators, rig as rigmod, runtime  # noqa: E402

model, tmp, out_path = sys.argv[sys.argv.index("--") + 1:][:3]
bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()
scene = bpy.context.scene
s = scene.vmdm
s.model_path = model
s.steps, s.seed = 10, 3
motions = {}  # name -> read back poses/trans, for the pytest side


def snapshot():
    return dict(actions={a.name: [tuple(k.co) for fc in fcurves(a) for k in fc.keyframe_points] for a in bpy.data.actions},
                objects=sorted(bpy.data.objects.keys()),
                rig_actions={o.name: o.animation_data.action.name for o in bpy.data.objects
                             if o.animation_data and o.animation_data.action},
                scene=[scene.frame_start, scene.frame_end, scene.render.fps, scene.frame_current])


def read_back(key, rig, frames):
    poses, trans = bake.read_motion(rig, frames)
    motions[key] = dict(poses=poses.tolist(), trans=trans.tolist())


ok_mode = runtime.engine_mode() == "PROCESS" and runtime.preferred_engine() == "AUTO"
status_ok, status_msg = runtime.vmdm_status()
results["auto_falls_back_to_process"] = dict(ok=ok_mode and status_ok and "separate process" in status_msg
                                             and "vmdm" not in sys.modules, message=status_msg)
meta = runtime.model_meta(model)
log = draw_panels(bpy.context)
results["panel_without_core"] = dict(ok=("prop", "label_0") in log and "walk" in meta["labels"]["content"]
                                     and meta["window"] == 64 and meta["fps"] == 30.0, meta_window=meta["window"])

# --- Generate: a new rig with two variations, then onto the selected rig --------------------------
s.label_0, s.num, s.takes_layout = "walk", 2, "ACTIONS"
status, msg = call("generate_motion")
rig = rigmod.find_smpl_rig(bpy.context)
names = sorted(a.name for a in bpy.data.actions)
results["generate_new_rig"] = dict(ok=status == "FINISHED" and rig is not None and names == ["walk_seed3", "walk_seed3_v1"]
                                   and sorted(bpy.data.actions[n]["vmdm_row"] for n in names) == [0, 1],
                                   status=status, message=msg, actions=names)
for n in names:
    rig.animation_data.action = bpy.data.actions[n]
    read_back(n, rig, range(1, 65))
RIG = rig.name
s.num = 1
select(rig)
status, msg = call("generate_motion")
results["generate_onto_rig"] = dict(ok=status == "FINISHED" and len(bpy.data.actions) == 3
                                    and rig.animation_data.action.name not in names, status=status, message=msg)

# --- a long motion with a schedule ------------------------------------------------------------------
s.length, s.schedule = 3.0, "0:content=walk,1.6:content=run"
status, msg = call("generate_motion")
long_action = rig.animation_data.action
results["generate_long_schedule"] = dict(ok=status == "FINISHED" and tuple(long_action.frame_range) == (1.0, 90.0),
                                         status=status, message=msg)
read_back("long", rig, range(1, 91))
s.schedule = "0:content=walk,4:content=run"
expect_error("schedule_past_end", "generate_motion", "past the motion's end (90 frames)")
s.schedule = ""
LONG = long_action.name

# --- Loop: not in this engine ------------------------------------------------------------------------
s.length, s.loop = 0.0, True
expect_error("loop_needs_in_blender", "generate_motion", "Loop needs the in-Blender engine")
s.loop = False

# --- In-between three poses keyed from the long motion ----------------------------------------------
keyed = rigmod.create_smpl_rig(name="Keyed", mannequin=False, ground=False)
for src_frame, frame in ((1, 1), (45, 41), (85, 81)):
    scene.frame_set(src_frame)
    for pb in keyed.pose.bones:
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = rig.pose.bones[pb.name].rotation_quaternion
        pb.keyframe_insert("rotation_quaternion", frame=frame, group=pb.name)
    keyed.pose.bones["pelvis"].location = rig.pose.bones["pelvis"].location
    keyed.pose.bones["pelvis"].keyframe_insert("location", frame=frame, group="pelvis")
KEYED_ACTION = keyed.animation_data.action.name
keys_before = bake.read_motion(keyed, [1, 41, 81])
select(keyed)
before = snapshot()
with cancelling() as seen:
    status, msg = call("inbetween_keys")
results["inbetween_cancel"] = dict(ok=status == "CANCELLED" and seen and snapshot() == before, status=status,
                                   progress=seen)
status, msg = call("inbetween_keys")
action = keyed.animation_data.action
keys_after = bake.read_motion(keyed, [1, 41, 81])
key_err = float(np.abs(keys_after[0] - keys_before[0]).max())
results["inbetween"] = dict(ok=status == "FINISHED" and action.name != KEYED_ACTION and tuple(action.frame_range) == (1.0, 81.0)
                            and key_err < 0.05, status=status, message=msg, key_pose_error_rad=key_err)
read_back("inbetween", keyed, range(1, 82))

# --- Follow a curve ------------------------------------------------------------------------------------
cdata = bpy.data.curves.new("Path", "CURVE")
cdata.dimensions = "3D"
spline = cdata.splines.new("POLY")
spline.points.add(2)
for p, co in zip(spline.points, [(0.0, 0.0, 0.0, 1.0), (1.5, 0.5, 0.0, 1.0), (3.0, 0.0, 0.0, 1.0)]):
    p.co = co
curve = bpy.data.objects.new("Path", cdata)
scene.collection.objects.link(curve)
walker = rigmod.create_smpl_rig(name="Walker", mannequin=False, ground=False)
s.length = 3.0
select(curve, walker)
status, msg = call("follow_path")
action = walker.animation_data.action if walker.animation_data else None
scene.frame_set(90)
end = np.array(walker.matrix_world @ walker.pose.bones["pelvis"].head)[:2]
results["follow_path"] = dict(ok=status == "FINISHED" and action is not None and float(np.linalg.norm(end - [3.0, 0.0])) < 0.3,
                              status=status, message=msg, end_distance_m=float(np.linalg.norm(end - [3.0, 0.0])))
read_back("follow_path", walker, range(1, 91))
s.length = 0.0

# --- Regenerate the upper body of the long motion -------------------------------------------------------
rig = bpy.data.objects[RIG]
rig.animation_data.action = bpy.data.actions[LONG]
select(rig)
s.label_0 = "wave-both-hands" if "wave-both-hands" in meta["labels"]["content"] else "bow"
legs_before = bake.read_motion(rig, range(1, 91))
status, msg = call("regenerate_upper_body")
legs_after = bake.read_motion(rig, range(1, 91))
leg_joints = [rigmod.smpl_skeleton()[0].index(n) for n in ("left_hip", "right_hip", "left_knee", "right_knee")]
leg_err = float(np.abs(legs_after[0][:, leg_joints] - legs_before[0][:, leg_joints]).max())
results["regenerate_upper_body"] = dict(ok=status == "FINISHED" and rig.animation_data.action.name != LONG and leg_err < 0.05,
                                        status=status, message=msg, legs_max_error_rad=leg_err)
read_back("regenerate", rig, range(1, 91))
s.label_0 = "walk"

# --- cancel: the child is stopped --------------------------------------------------------------------------
pids = []
real_attach = engine.CancelToken._attach


def attach(token, proc):
    pids.append(proc.pid)
    real_attach(token, proc)


engine.CancelToken._attach = attach
select(rig)
before = snapshot()
with cancelling() as seen:
    status, msg = call("generate_motion")
time.sleep(0.2)
gone = []
for pid in pids:
    try:
        os.kill(pid, 0)
        gone.append(False)
    except ProcessLookupError:
        gone.append(True)
results["generate_cancel_stops_child"] = dict(ok=status == "CANCELLED" and seen and pids and all(gone) and snapshot() == before,
                                              status=status, pids=pids, gone=gone)

# --- a crash of the engine: the child killed mid-run ------------------------------------------------------------
report = operators.SampleJob._progress


def crash(job, done, total):
    report(job, done, total)
    proc = job.token._proc
    if proc is not None and proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)


operators.SampleJob._progress = crash
expect_error("child_killed_is_an_error", "generate_motion", "engine process died (SIGKILL)", snapshot=snapshot)
for op in ("inbetween_keys", "regenerate_upper_body"):
    select(keyed if op == "inbetween_keys" else rig)
    if op == "inbetween_keys":
        keyed.animation_data.action = bpy.data.actions[KEYED_ACTION]
    expect_error(f"child_killed_{op}", op, "engine process died", snapshot=snapshot)
operators.SampleJob._progress = report
engine.CancelToken._attach = real_attach

# --- the engine's own errors: a model whose weights are corrupt (its meta reads fine) ------------------------------
bad = os.path.join(tmp, "corrupt.pt")
shutil.copy(model, bad)
data = bytearray(open(bad, "rb").read())
mid = len(data) // 2
data[mid:mid + 64] = bytes(255 - b for b in data[mid:mid + 64])
open(bad, "wb").write(bytes(data))
s.model_path = bad
select(rig)
expect_error("corrupt_model_engine_message", "generate_motion", "checksum", snapshot=snapshot)
expect_error("reload_corrupt_model", "reload_model", "checksum")
s.model_path = model
status, msg = call("reload_model")
results["reload_good_model"] = dict(ok=status == "FINISHED", status=status, message=msg)

# --- the resident server: started at the next generation, serves, stops with the add-on ---------------------------
os.environ["VMDM_ENGINE_SERVE"] = "1"
times = []
for _ in range(2):
    t = time.perf_counter()
    status, msg = call("generate_motion")
    times.append(time.perf_counter() - t)
served = engine.server_running()
server_pid = engine._server.proc.pid if served else None
read_back("served", rig, range(1, 65))
vmdm_blender.unregister()
time.sleep(0.2)
try:
    os.kill(server_pid, 0)
    stopped = False
except (ProcessLookupError, TypeError):
    stopped = True
results["resident_server"] = dict(ok=status == "FINISHED" and served and stopped, seconds=times, status=status,
                                  message=msg)
results["vmdm_never_imported"] = dict(ok="vmdm" not in sys.modules and not any(m.startswith("vmdm.") for m in sys.modules))
write_results(out_path)
json.dump(motions, open(os.path.join(tmp, "motions.json"), "w"))
