"""Blender side of test_addon.py::test_control_modal_in_ui: In-between Keyed Poses the way its
button runs it (INVOKE_DEFAULT in Blender with a window, under Xvfb): modal, sampling in a worker
thread with progress while the UI runs, baked at the end; a second run cancelled with Esc leaves
the scene as it was.  The modal machinery is the one Generate uses (operators.SamplingOperator).

Usage: blender --factory-startup --enable-event-simulate --python addon_control_modal.py -- MODEL OUT.json
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import vmdm_blender  # noqa: E402
from _support import ModalHarness, fcurves, press_esc, view3d_override  # noqa: E402
from vmdm_blender import api, operators, rig as rigmod  # noqa: E402

model, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
vmdm_blender.register()
# The worker waits at its first progress report (after its first window) until the main thread has
# ticked meanwhile (first run, phase "running") or until Esc has reached the operator (second run):
# otherwise 10-step windows could end before the UI's first tick.
harness = ModalHarness(out_path, gated_phase="running", timeout_s=150, ticks=0, max_fraction=0.0)
state, result, ui_ran, finish = harness.state, harness.result, harness.ui_ran, harness.finish


def snapshot():
    rig = bpy.data.objects["Keyed"]
    return dict(actions={a.name: [tuple(k.co) for fc in fcurves(a) for k in fc.keyframe_points] for a in bpy.data.actions},
                rig_action=rig.animation_data.action.name, scene=[bpy.context.scene.frame_start, bpy.context.scene.frame_end])


def key_poses():
    """Three poses of a generated walk keyed on a new rig at frames 1, 41, 81."""
    source = rigmod.create_smpl_rig(name="Source", mannequin=False, ground=False)
    api.bake(api.generate(model, {"content": "walk"}, frames=90, steps=10)[0], source)
    keyed = rigmod.create_smpl_rig(name="Keyed", mannequin=False, ground=False)
    for src_frame, frame in ((1, 1), (45, 41), (85, 81)):
        bpy.context.scene.frame_set(src_frame)
        for pb in keyed.pose.bones:
            pb.rotation_quaternion = source.pose.bones[pb.name].rotation_quaternion
            pb.keyframe_insert("rotation_quaternion", frame=frame, group=pb.name)
        keyed.pose.bones["pelvis"].location = source.pose.bones["pelvis"].location
        keyed.pose.bones["pelvis"].keyframe_insert("location", frame=frame, group="pelvis")
    return keyed


def step():
    s, scene = state, bpy.context.scene
    job = operators.SampleJob.current
    if s["phase"] == "start":
        scene.vmdm.model_path, scene.vmdm.steps = model, 10
        keyed = key_poses()
        s["keyed_action"] = keyed.animation_data.action.name
        with bpy.context.temp_override(**view3d_override(), active_object=keyed, selected_objects=[keyed]):
            result["invoke"] = sorted(bpy.ops.vmdm.inbetween_keys("INVOKE_DEFAULT"))
        s["phase"] = "running"
        return 0.01
    if s["phase"] == "running":
        if job is not None:
            s["ticks"] += 1
            s["max_fraction"] = max(s["max_fraction"], job.fraction)
            if s["ticks"] >= 3 and job.fraction > 0:
                ui_ran.set()
            return 0.05
        keyed = bpy.data.objects["Keyed"]
        action = keyed.animation_data.action
        result.update(ticks_while_sampling=s["ticks"], max_fraction=s["max_fraction"], ui_ran=ui_ran.is_set(),
                      new_action=action.name, keyed_action=s["keyed_action"], frame_range=list(action.frame_range),
                      keys_per_curve=sorted({len(fc.keyframe_points) for fc in fcurves(action)}))
        keyed.animation_data.action = bpy.data.actions[s["keyed_action"]]
        s["before_cancel"] = snapshot()
        with bpy.context.temp_override(**view3d_override(), active_object=keyed, selected_objects=[keyed]):
            bpy.ops.vmdm.inbetween_keys("INVOKE_DEFAULT")
        s["phase"] = "cancel"
        return 0.1
    if s["phase"] == "cancel":
        if job is not None and job.done > 0 and not s.get("esc"):
            press_esc()
            s["esc"], s["esc_job"] = True, job
            return 0.05
        if job is not None:
            return 0.05
        finish(ok=True, esc=bool(s.get("esc")), cancelled=bool(s.get("esc_job") and s["esc_job"].cancelled),
               unchanged_after_cancel=snapshot() == s["before_cancel"])
        return None
    return None


harness.run(step)
