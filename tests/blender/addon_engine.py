"""Blender side of test_addon.py::test_root_motion_loops_and_takes: root motion for engines (FBX
export per convention, checked by the pytest side with assimp), loops baked as cyclic actions, and
takes laid out side by side with Keep This Take.  Uses the bundled model (real-looking walks, so
the travel is long), few DDIM steps.

Usage: blender -b --python addon_engine.py -- MODEL TMPDIR OUT.json
"""
import os
import sys

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import vmdm_blender  # noqa: E402
from _support import call, draw_panels, fcurves, results, select, undo_step, write_results  # noqa: E402
from vmdm_blender import api, bake, takes  # noqa: E402

model, tmp, out_path = sys.argv[sys.argv.index("--") + 1:][:3]
bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()

from vmdm import axes  # noqa: E402  (the add-on put vmdm on sys.path)

scene = bpy.context.scene
settings = scene.vmdm
settings.model_path = model
STEPS = 10


def pelvis_world(obj, frames, bone="pelvis"):
    out = []
    for f in frames:
        scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        out.append(np.array(ev.matrix_world @ ev.pose.bones[bone].head))
    return np.array(out)


def snapshot():
    return {"objects": sorted(o.name for o in bpy.data.objects), "actions": sorted(a.name for a in bpy.data.actions),
            "armatures": len(bpy.data.armatures), "meshes": len(bpy.data.meshes)}


# --- root motion: FBX per convention ----------------------------------------------------------------
rig = api.create_smpl_rig("Walker", mannequin=True, ground=False)
motion = api.generate(model, {"content": "walk"}, seed=0, steps=STEPS)[0]
action = api.bake(motion, rig)
frames = list(range(1, motion.num_frames + 1))
world = pelvis_world(rig, frames)
travel_xy = world[:, :2]
results["walk_travels"] = dict(ok=float(np.linalg.norm(travel_xy[-1] - travel_xy[0])) > 0.5,
                               travel_m=float(np.linalg.norm(travel_xy[-1] - travel_xy[0])))
before = snapshot()
files = {}
for mode, engine in [("ROOT_BONE", "UNREAL"), ("ROOT_BONE", "UNITY"), ("IN_PLACE", "UNREAL"), ("IN_PLACE", "DEFAULT"),
                     ("NONE", "UNITY")]:
    path = os.path.join(tmp, f"walk_{mode.lower()}_{engine.lower()}.fbx")
    select(rig)
    settings.root_motion, settings.engine = mode, engine
    status, msg = call("export_fbx", filepath=path)  # the panel's settings
    files[f"{mode}/{engine}"] = path
    results[f"export_{mode}_{engine}"] = dict(ok=status == "FINISHED" and os.path.isfile(path), status=status,
                                              message=msg)
after = snapshot()
results["export_leaves_nothing_behind"] = dict(ok=before == after and rig.name == "Walker"
                                               and rig.animation_data.action == action, before=before, after=after)

# In Blender: the engine rigs themselves.
obj, act = api.engine_rig(rig, "ROOT_BONE", "DEFAULT")
root_w = pelvis_world(obj, frames, "root")
hips_rel = []
for f in frames:
    scene.frame_set(f)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    hips_rel.append(np.array(ev.pose.bones["root"].matrix.inverted() @ ev.pose.bones["pelvis"].head))
hips_rel = np.array(hips_rel)
same = pelvis_world(obj, frames)
results["root_bone_in_blender"] = dict(
    ok=np.abs(same - world).max() < 1e-4 and np.ptp(root_w[:, :2], axis=0).max() > 0.5
    and np.abs(root_w[:, 2]).max() < 1e-6 and np.ptp(hips_rel[:, :2], axis=0).max() < 1e-4
    and obj.data.bones["pelvis"].parent.name == "root" and act["vmdm_root_motion"] == "ROOT_BONE",
    pelvis_vs_source_m=float(np.abs(same - world).max()), root_range_m=np.ptp(root_w, axis=0).tolist(),
    hips_relative_range_m=np.ptp(hips_rel, axis=0).tolist())
api.remove_engine_rig(obj)
obj, act = api.engine_rig(rig, "IN_PLACE", "DEFAULT")
inplace = pelvis_world(obj, frames)
curves = {fc.data_path: fc for fc in fcurves(act) if fc.data_path.startswith('["vmdm_root')}
stored = np.array([[curves[f'["{p}"]'].evaluate(f) for p in ("vmdm_root_x", "vmdm_root_y")] for f in frames])
results["in_place_in_blender"] = dict(
    ok=np.ptp(inplace[:, :2], axis=0).max() < 1e-4 and np.abs(stored + inplace[:, :2] - world[:, :2]).max() < 1e-4
    and set(curves) == {'["vmdm_root_x"]', '["vmdm_root_y"]', '["vmdm_root_yaw"]'}
    and abs(np.linalg.norm(act["vmdm_root_travel"][:2]) - np.linalg.norm(stored[-1] - stored[0])) < 1e-6,
    pelvis_range_m=np.ptp(inplace, axis=0).tolist(), stored_travel=list(act["vmdm_root_travel"]),
    stored_plus_pelvis_vs_source_m=float(np.abs(stored + inplace[:, :2] - world[:, :2]).max()))
api.remove_engine_rig(obj)
expected = dict(pelvis_horizontal_range_m=np.ptp(world[:, :2], axis=0).tolist(),
                pelvis_travel_m=(world[-1, :2] - world[0, :2]).tolist(), frames=len(frames), files=files)

# --- loops: cyclic actions ----------------------------------------------------------------------------
for travelling in (True, False):
    label = "walk" if travelling else "bye"
    loop = api.generate(model, {"content": label}, seed=1, steps=STEPS, loop=True, travelling=travelling)[0]
    lrig = api.create_smpl_rig(f"Loop_{label}", mannequin=False, ground=False)
    lact = api.bake(loop, lrig)
    F = loop.num_frames
    curves = fcurves(lact)
    pelvis_loc = lrig.pose.bones["pelvis"].path_from_id("location")
    modes = {(fc.data_path, fc.array_index): (fc.modifiers[0].type, fc.modifiers[0].mode_after) for fc in curves
             if len(fc.modifiers)}
    offset = {m for (p, _), m in modes.items() if p == pelvis_loc}
    others = {m for (p, _), m in modes.items() if p != pelvis_loc}
    probe = [3, 10, F - 1]
    first = pelvis_world(lrig, probe)
    later = pelvis_world(lrig, [f + 2 * F for f in probe])  # two cycles on
    shift = axes.points_to_blender(np.asarray(loop.travel)) * 2
    results[f"loop_{label}_cyclic_action"] = dict(
        ok=len(modes) == len(curves) and others == {("CYCLES", "REPEAT")}
        and offset == {("CYCLES", "REPEAT_OFFSET" if travelling else "REPEAT")}
        and tuple(lact.frame_range) == (1.0, F + 1.0) and lact.use_cyclic and (scene.frame_start, scene.frame_end) == (1, F)
        and np.abs(later - first - shift).max() < 1e-4,
        curves=len(curves), modifiers=len(modes), frame_range=list(lact.frame_range),
        two_cycles_on_error_m=float(np.abs(later - first - shift).max()), travel_per_cycle=list(map(float, loop.travel)))
    if travelling:  # a travelling loop's root bone, for an engine: its frames 1 .. F + 1 (last = first one cycle on)
        path = os.path.join(tmp, "walk_loop_root_bone_unreal.fbx")
        api.export_fbx(path, lrig, root_motion="ROOT_BONE", engine="UNREAL")
        expected["loop"] = dict(file=path, frames=F + 1, travel_blender_m=axes.points_to_blender(
            np.asarray(loop.travel)).tolist())
    bpy.data.objects.remove(lrig, do_unlink=True)

# Generate with the panel's Loop (and the operator's option): a cyclic action on the selected rig.
lrig = api.create_smpl_rig("LoopOp", mannequin=False, ground=False)
settings.num, settings.steps, settings.label_0, settings.loop_travel = 1, 5, "walk", "IN_PLACE"
for how, kw in (("panel", {}), ("operator_option", {"loop": True})):
    settings.loop = how == "panel"
    select(lrig)
    status, msg = call("generate_motion", **kw)
    act = lrig.animation_data.action
    results[f"generate_loop_{how}"] = dict(ok=status == "FINISHED" and act.get("vmdm_loop") == "in_place"
                                           and act.use_cyclic and len(fcurves(act)[0].modifiers) == 1,
                                           message=msg, loop=act.get("vmdm_loop"))
settings.loop = False
bpy.data.objects.remove(lrig, do_unlink=True)

# --- takes -------------------------------------------------------------------------------------------
for o in list(bpy.data.objects):
    bpy.data.objects.remove(o, do_unlink=True)
for a in list(bpy.data.actions):
    bpy.data.actions.remove(a)
settings.num, settings.steps, settings.seed, settings.label_0 = 3, 5, 4, "walk"
settings.add_mannequin, settings.add_ground = True, False
select(None)
status, msg = call("generate_motion")
laid = sorted((o for o in bpy.data.objects if takes.take_of(o) is o), key=lambda o: o.location.x)
labels = [c for r in laid for c in r.children if c.get(takes.LABEL_TAG)]
results["takes_laid_out"] = dict(
    ok=status == "FINISHED" and len(laid) == 3 and len(labels) == 3
    and np.allclose([r.location.x for r in laid], [0.0, 1.5, 3.0])
    and all("seed 4" in lab.data.body and f"row {i}" in lab.data.body and "walk" in lab.data.body
            for i, lab in enumerate(labels))
    and [r.animation_data.action["vmdm_row"] for r in laid] == [0, 1, 2],
    rigs=[r.name for r in laid], labels=[lab.data.body for lab in labels], message=msg)
results["panel_draws_with_takes"] = dict(ok=("operator", "vmdm.keep_take") in draw_panels(bpy.context))

chosen = laid[1]
frames = list(range(1, int(chosen.animation_data.action.frame_range[1]) + 1))
want = bake.read_motion(chosen, frames)
want_world = pelvis_world(chosen, frames)
chosen_name, chosen_action = chosen.name, chosen.animation_data.action.name
other_actions = [r.animation_data.action.name for r in laid if r != chosen]
select(labels[1])  # clicking its label picks the take
status, msg, before, made, undone = undo_step("keep_take", snapshot)
results["keep_take_undo"] = dict(ok=status == "FINISHED" and undone == before and made != before,
                                 before=before, after_keep=made, after_undo=undone)
bpy.ops.ed.redo()
scene = bpy.context.scene  # undo and redo rebuilt the data: fetch again
settings = scene.vmdm
kept = bpy.data.objects.get(chosen_name)
got = bake.read_motion(kept, frames) if kept is not None else None
results["keep_take_no_target"] = dict(
    ok=kept is not None and [o.name for o in bpy.data.objects if o.type == "ARMATURE"] == [chosen_name]
    and not any(o.get(takes.LABEL_TAG) for o in bpy.data.objects) and takes.TAKE_TAG not in kept
    and not any(a in bpy.data.actions for a in other_actions) and kept.animation_data.action.name == chosen_action
    and np.abs(got[0] - want[0]).max() < 1e-9 and np.abs(got[1] - want[1]).max() < 1e-9
    and len([o for o in bpy.data.objects if o.type == "MESH"]) == 1,
    objects=sorted(o.name for o in bpy.data.objects), actions=sorted(a.name for a in bpy.data.actions))

# Onto an SMPL rig of the user's (selected when generating): takes beside it, the chosen one baked onto it.
mine = api.create_smpl_rig("Mine", mannequin=False, ground=False)
mine.location = (-2.0, 0.0, 0.0)
settings.take_target = None
select(mine)
settings.seed = 7
status, msg = call("generate_motion")
laid = sorted((o for o in bpy.data.objects if takes.take_of(o) is o), key=lambda o: o.location.x)
xs = [r.location.x for r in laid]
chosen = laid[2]
want = bake.read_motion(chosen, frames)
select(chosen)
status2, msg2 = call("keep_take")
got = bake.read_motion(mine, frames)
results["keep_take_onto_smpl_rig"] = dict(
    ok=status == "FINISHED" and status2 == "FINISHED" and settings.take_target == mine
    and np.allclose(xs, [-0.5, 1.0, 2.5])
    and not any(takes.take_of(o) for o in bpy.data.objects)
    and not any(a.get(takes.TAKE_TAG) for a in bpy.data.actions)
    and np.abs(got[0] - want[0]).max() < 1e-4 and np.abs(got[1] - want[1]).max() < 1e-5
    and mine.animation_data.action["vmdm_seed"] == 7 and mine.animation_data.action["vmdm_row"] == 2,
    message=msg2, objects=sorted(o.name for o in bpy.data.objects),
    pose_error=float(np.abs(got[0] - want[0]).max()), trans_error_m=float(np.abs(got[1] - want[1]).max()))
select(None)
status, msg = call("keep_take")
results["keep_take_nothing_selected"] = dict(ok=status == "ERROR" and "select one of the takes" in msg, message=msg)

results["expected"] = dict(ok=True, **expected)
for r in results.values():
    r["ok"] = bool(r["ok"])
write_results(out_path)
