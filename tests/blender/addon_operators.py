"""Blender side of test_addon.py::test_operators_*: the add-on's operators called as the panel
calls them (bpy.ops.vmdm.*), successes and user errors.  A user error must come back as a Blender
report (bpy.ops raises RuntimeError("Error: <message>") for an ERROR report), never a traceback.

Usage: blender -b --python addon_operators.py -- MODEL CLIP.bvh TMPDIR OUT.json
"""
import os
import sys
import time

import bpy  # first: bpy as a Python module puts Blender's own modules (addon_utils) on sys.path
import addon_utils

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import vmdm_blender  # noqa: E402
from _support import call, draw_panels, expect_error, expect_ok, fcurves, results, select, write_results  # noqa: E402
from vmdm_blender import operators, props, rig as rigmod  # noqa: E402

model, clip, tmp, out_path = sys.argv[sys.argv.index("--") + 1:][:4]
bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()
addon_utils.enable("rigify", default_set=True)
scene = bpy.context.scene
settings = scene.vmdm


# A missing model: the panel's default path before the bundled model exists.
settings.model_path = os.path.join(tmp, "no_such_model.pt")
expect_error("generate_missing_model", "generate_motion", "No model file")
settings.model_path = clip  # a file that is not a checkpoint
expect_error("generate_not_a_model", "generate_motion", "not a vMDM model")

# Label dropdowns come from the model's vocabularies.
settings.model_path = model
fields = props.label_fields(settings)
vocab = dict(fields)
enum0 = [it[0] for it in props._label_items(0)(settings, bpy.context)]
results["label_dropdowns"] = dict(ok=fields and enum0 == [props.ANY] + list(fields[0][1]), fields=[f for f, _ in fields],
                                  enum0=enum0[:5])
settings.label_0 = "walk" if "walk" in vocab.get("content", []) else fields[0][1][0]
settings.num, settings.steps, settings.seed = 2, 5, 11
settings.takes_layout = "ACTIONS"  # all variations on one rig (addon_engine.py checks the takes)

# Generate with no rig selected: a new SMPL rig, two actions named from labels and seed.
before = set(bpy.data.actions.keys())
t = time.perf_counter()
expect_ok("generate_new_rig", "generate_motion")
results["generate_new_rig"]["seconds"] = time.perf_counter() - t
new = sorted(set(bpy.data.actions.keys()) - before)
rig = rigmod.find_smpl_rig(bpy.context)
results["generate_actions"] = dict(ok=len(new) == 2 and rig is not None and rig.animation_data.action.name in new
                                   and sorted(n.split(".")[0] for n in new) == ["walk_seed11", "walk_seed11_v1"]
                                   and sorted(bpy.data.actions[n]["vmdm_row"] for n in new) == [0, 1], actions=new,
                                   fps=[scene.render.fps, scene.render.fps_base], frames=[scene.frame_start, scene.frame_end])

# Existing actions and keys are never changed; the previous action is kept (fake user).
keep_name = rig.animation_data.action.name
keep = bpy.data.actions[keep_name]
snapshot = [tuple(k.co) for fc in fcurves(keep) for k in fc.keyframe_points]
select(rig)
expect_ok("generate_onto_selected_rig", "generate_motion", "INVOKE_DEFAULT")  # background: runs synchronously
results["existing_action_untouched"] = dict(
    ok=keep_name in bpy.data.actions and [tuple(k.co) for fc in fcurves(keep) for k in fc.keyframe_points] == snapshot
    and keep.use_fake_user and rig.animation_data.action != keep
    and sum(1 for o in bpy.data.objects if o.type == "ARMATURE") == 1)

# Undo removes what Generate made.
n_actions, rig_name = len(bpy.data.actions), rig.name
bpy.ops.ed.undo_push(message="before generate")
status, _ = call("generate_motion", "EXEC_DEFAULT", True)  # undo=True, as a button click does
bpy.ops.ed.undo()
results["undo"] = dict(ok=status == "FINISHED" and len(bpy.data.actions) == n_actions,
                       actions_after_undo=len(bpy.data.actions), expected=n_actions)
rig = bpy.data.objects[rig_name]  # undo rebuilt the data: fetch again
scene = bpy.context.scene
settings = scene.vmdm

# Unknown label value (a model swapped under a stale setting) is reported.
from vmdm_blender import api  # noqa: E402
try:
    api.generate(model, {"content": "no-such-label"})
    results["bad_label"] = dict(ok=False)
except ValueError as e:
    results["bad_label"] = dict(ok="no-such-label" in str(e), message=str(e))

# Import BVH (retargeted): a good file, a missing one, a broken one.
select(rig)
expect_ok("import_bvh", "import_bvh_retargeted", filepath=clip, preset="bandai-namco")
expect_error("import_missing_file", "import_bvh_retargeted", "no such file", filepath=os.path.join(tmp, "nope.bvh"))
bad = os.path.join(tmp, "broken.bvh")
with open(bad, "w") as f:
    f.write("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
expect_error("import_bad_file", "import_bvh_retargeted", "broken.bvh", filepath=bad, preset="bandai-namco")
expect_error("import_bad_preset_file", "import_bvh_retargeted", "preset file", filepath=clip, preset="FILE",
             preset_file=os.path.join(tmp, "nope.json"))

# Retarget to rig: nothing selected, then the metarig (active) with the SMPL rig selected.
select(None)
expect_error("retarget_nothing_selected", "retarget_to_rig", "select your armature")
bpy.ops.object.armature_human_metarig_add()
metarig = bpy.context.active_object
select(metarig)
expect_error("retarget_no_smpl_rig", "retarget_to_rig", "SMPL rig")
select(metarig, rig)
expect_ok("retarget_to_metarig", "retarget_to_rig")
results["retarget_to_metarig"]["action"] = metarig.animation_data.action.name if metarig.animation_data else None

# Export: nothing selected, then the rig.
select(None)
expect_error("export_fbx_nothing_selected", "export_fbx", "select the armature", filepath=os.path.join(tmp, "x.fbx"))
select(rig)
fbx = os.path.join(tmp, "op_export.fbx")
expect_ok("export_fbx", "export_fbx", filepath=fbx)
results["export_fbx"]["ok"] &= os.path.getsize(fbx) > 10000
blend = os.path.join(tmp, "op_export.blend")
expect_ok("export_blend", "export_blend", filepath=blend)
results["export_blend"]["ok"] &= os.path.getsize(blend) > 10000 and bpy.data.filepath == ""
expect_ok("create_smpl_rig", "create_smpl_rig")
results["create_smpl_rig"]["ok"] &= rigmod.is_smpl_rig(bpy.context.active_object)

# The worker thread of the modal Generate: runs to the end, and stops on cancel (a job long enough
# on any machine: it is cancelled after its first step).
job = operators.SampleJob(dict(model_path=model, labels={}, num=16, seed=0, frames=0, sampler="ddim", steps=1000,
                               guidance=1.0, smooth=1.0))
job.thread.start()
while job.done == 0 and job.thread.is_alive():
    time.sleep(0.001)
job.token.cancel()
job.thread.join(30)
results["thread_cancel"] = dict(ok=job.cancelled and job.motions is None and not job.thread.is_alive(), done=job.done,
                                total=job.total)
job = operators.SampleJob(dict(model_path=model, labels={}, num=2, seed=0, frames=40, sampler="ddim", steps=5,
                               guidance=1.0, smooth=1.0))
job.thread.start()
job.thread.join(60)
results["thread_run"] = dict(ok=job.error is None and len(job.motions) == 2 and job.motions[0].num_frames == 40
                             and job.fraction == 1.0, error=str(job.error))

# Precision "Auto", the panel's and the API's default: bf16 where the CPU multiplies bf16 natively,
# fp32 elsewhere (both answers of vmdm.has_fast_bf16 tried); explicit fp32 / bf16 stay as asked.
import numpy as np  # noqa: E402

import vmdm  # noqa: E402  (the add-on put it on sys.path)
from vmdm_blender import runtime  # noqa: E402

from vmdm_blender import engine  # noqa: E402  (the separate-process engine reads the CPU's flags itself)

native, has_fast_bf16, engine_has_fast_bf16 = vmdm.has_fast_bf16(), vmdm.has_fast_bf16, engine.has_fast_bf16
resolved = {}
try:
    for fake in (True, False):
        vmdm.has_fast_bf16 = engine.has_fast_bf16 = lambda fake=fake: fake
        resolved[str(fake)] = [runtime.resolve_precision(p) for p in ("auto", "fp32", "bf16")]
finally:
    vmdm.has_fast_bf16, engine.has_fast_bf16 = has_fast_bf16, engine_has_fast_bf16
results["engine_has_fast_bf16_agrees"] = dict(ok=engine.has_fast_bf16() == native, native=native)
auto = api.generate(model, num=1, seed=3, steps=3)[0]
explicit = api.generate(model, num=1, seed=3, steps=3, precision="bf16" if native else "fp32")[0]
results["precision_auto"] = dict(
    ok=settings.bl_rna.properties["precision"].default == "auto" and settings.precision == "auto"
    and resolved == {"True": ["bf16", "fp32", "bf16"], "False": ["fp32", "fp32", "bf16"]}
    and np.array_equal(auto.poses, explicit.poses), native_bf16=native, resolved=resolved,
    message=f"auto is {runtime.resolve_precision('auto')} on this CPU")
if not native:  # explicit bf16 where the CPU lacks it: reported, not raised
    settings.precision = "bf16"
    expect_error("generate_bf16_without_native_bf16", "generate_motion", "no native bf16")
    settings.precision = "auto"

# The panels' draw code, run against a layout stand-in that checks every property, operator and
# icon it is given (headless Blender cannot draw a real panel).
try:
    settings.model_path = model
    log_ok = draw_panels(bpy.context)
    settings.model_path = os.path.join(tmp, "no_such_model.pt")
    log_missing = draw_panels(bpy.context)
    settings.model_path = model
    operators.SampleJob.current = type("J", (), {"fraction": 0.5})()
    log_running = draw_panels(bpy.context)
    operators.SampleJob.current = None
    results["panel_draw"] = dict(
        ok=("operator", "vmdm.generate_motion") in log_ok and ("prop", "label_0") in log_ok
        and ("prop", "label_1") in log_ok and ("prop", "label_2") not in log_ok
        and any("No model file" in t for k, t in log_missing if k == "label")
        and ("operator", "vmdm.cancel_generation") in log_running and ("prop", "precision") in log_ok,
        missing_message=[t for k, t in log_missing if k == "label"][:3])
except AssertionError as e:
    results["panel_draw"] = dict(ok=False, message=f"bad layout call: {e}")

vmdm_blender.unregister()
vmdm_blender.register()  # registers again cleanly
results["reregister"] = dict(ok=hasattr(bpy.types.Scene, "vmdm") and hasattr(bpy.ops.vmdm, "generate_motion"))
write_results(out_path)
