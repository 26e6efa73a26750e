"""Blender side of test_mannequin.py: the mannequin body, the ground plane and their options.

Usage: blender -b --python addon_mannequin.py -- MODEL OUT.json TMPDIR [CLIP.bvh|-] [BATCH.blend BATCH.fbx]

* a baked motion (smooth, large rotations, travelling root) on a rig that is itself moved and
  turned: at several frames, as Blender's depsgraph evaluates the mesh, every part's centre (the
  mean of its vertices) is where its bone's posed transform takes the rest centre, every vertex of
  the part is carried rigidly with it, and capsule parts stay on their bone's posed axis;
* the vertex groups are exactly the SMPL bones, each vertex in one group at weight 1;
* rigs from Generate Motion (MODEL, a few steps), from Import BVH (CLIP, if given) and from
  scripts/batch_bake.py (the files given) have mannequins; the skip options (the Scene setting
  and the API argument) leave it out; the ground plane is made once per scene;
* FBX carries the mannequin only when asked, a .blend copy unless told not to.
"""
import json
import math
import os
import sys

import bpy
import numpy as np
from mathutils import Matrix

import vmdm

import vmdm_blender
from vmdm_blender import api, mannequin, stage

args = sys.argv[sys.argv.index("--") + 1:]
model, out_path, tmp = args[:3]
clip = args[3] if len(args) > 3 and args[3] != "-" else None
batch_files = args[4:]
bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()
names = list(vmdm.skeleton("smpl24").names)
CAPSULE_KINDS = set(mannequin.CAPSULES)
results = {}


def check(key, ok, **info):
    results[key] = dict(ok=bool(ok), **info)


def groups_of(mesh_obj):
    """(group names, {group index: vertex indices}, whether every vertex is in one group at weight 1)."""
    members, single = {}, True
    for v in mesh_obj.data.vertices:
        gs = [(g.group, g.weight) for g in v.groups]
        single &= len(gs) == 1 and gs[0][1] == 1.0
        for g, _ in gs:
            members.setdefault(g, []).append(v.index)
    return [g.name for g in mesh_obj.vertex_groups], members, single


def smooth_motion(frames=48, seed=0):
    """Sinusoids on every joint (up to ~70 degrees) and a root walking 2 m in a curve."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 30.0
    amp = rng.uniform(0.3, 1.2, size=(1, 24, 3))
    freq = rng.uniform(0.5, 1.5, size=(1, 24, 3))
    phase = rng.uniform(0, 2 * math.pi, size=(1, 24, 3))
    poses = amp * np.sin(2 * math.pi * freq * t + phase)
    s = np.linspace(0.0, 1.0, frames)
    trans = np.stack([1.2 * np.sin(2 * s), 0.9 + 0.05 * np.sin(12 * s), 2.0 * s], axis=1)
    return vmdm.Motion(poses=poses, trans=trans, fps=30.0)


def follow_errors(rig, body, frames):
    """Max over ``frames`` of: part centre vs its bone's transform of the rest centre; any vertex vs
    its bone's transform (rigidity); capsule part centre to the posed bone axis; and the least a
    part moved from rest (so the comparison is not trivial)."""
    scene = bpy.context.scene
    group_names, members, _ = groups_of(body)
    rest = np.array([v.co for v in body.data.vertices])
    centre_err = vertex_err = axis_err = 0.0
    moved = np.inf
    for f in frames:
        scene.frame_set(int(f))
        dg = bpy.context.evaluated_depsgraph_get()
        ev_body, ev_rig = body.evaluated_get(dg), rig.evaluated_get(dg)
        mesh = ev_body.to_mesh()
        co = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", co)
        ev_body.to_mesh_clear()
        Mb = np.array(ev_body.matrix_world)
        world = co.reshape(-1, 3) @ Mb[:3, :3].T + Mb[:3, 3]
        Mr = np.array(ev_rig.matrix_world)
        for gi, name in enumerate(group_names):
            idx = members[gi]
            pb, bone = ev_rig.pose.bones[name], rig.data.bones[name]
            T = Mr @ np.array(pb.matrix) @ np.array(bone.matrix_local.inverted()) @ np.array(body.matrix_parent_inverse)
            expected = rest[idx] @ T[:3, :3].T + T[:3, 3]
            centre = world[idx].mean(axis=0)
            centre_err = max(centre_err, float(np.linalg.norm(centre - expected.mean(axis=0))))
            vertex_err = max(vertex_err, float(np.linalg.norm(world[idx] - expected, axis=1).max()))
            moved = min(moved, float(np.linalg.norm(centre - (rest[idx].mean(axis=0) @ Mb[:3, :3].T + Mb[:3, 3])))
                        if f != frames[0] else np.inf)
            if mannequin._kind(name) in CAPSULE_KINDS:
                head = Mr[:3, :3] @ np.array(pb.head) + Mr[:3, 3]
                tail = Mr[:3, :3] @ np.array(pb.tail) + Mr[:3, 3]
                axis = (tail - head) / np.linalg.norm(tail - head)
                d = centre - head
                axis_err = max(axis_err, float(np.linalg.norm(d - d.dot(axis) * axis)))
    return dict(centre_err=centre_err, vertex_err=vertex_err, axis_err=axis_err, least_moved=moved)


def mannequin_ok(rig):
    body = mannequin.find_mannequin(rig) if rig is not None else None
    if body is None:
        return False
    group_names, members, single = groups_of(body)
    mod = next((m for m in body.modifiers if m.type == "ARMATURE"), None)
    return (group_names == names and single and sorted(members) == list(range(len(names)))
            and body.parent == rig and mod is not None and mod.object == rig)


def grounds(scene=None):
    scene = scene or bpy.context.scene
    return [o for o in scene.objects if stage.GROUND_TAG in o]


# --- a baked motion on a moved, turned rig -----------------------------------------------------
rig = api.create_smpl_rig("Follow")
body = mannequin.find_mannequin(rig)
group_names, members, single = groups_of(body)
check("vertex_groups_are_smpl_bones", group_names == names and set(members) == set(range(len(names))) and single,
      groups=group_names, vertices=len(body.data.vertices), faces=len(body.data.polygons))
rig.location = (1.5, -0.7, 0.2)
rig.rotation_euler = (0.0, 0.0, math.radians(35.0))
motion = smooth_motion()
api.bake(motion, rig)
frames = [1, 7, 16, 25, 33, 41, 48]
err = follow_errors(rig, body, frames)
check("parts_follow_bones", err["centre_err"] < 1e-3 and err["vertex_err"] < 1e-3 and err["axis_err"] < 1e-3
      and err["least_moved"] > 0.02, frames=frames, **err)

# --- the ground, once per scene ----------------------------------------------------------------
api.create_smpl_rig("Second")
first_ground = stage.ensure_ground()
check("ground_once", len(grounds()) == 1 and stage.ensure_ground() == first_ground
      and abs(max(v.co.z for v in first_ground.data.vertices)) < 1e-6, grounds=len(grounds()))

# --- the skip options --------------------------------------------------------------------------
bare = api.create_smpl_rig("Bare", mannequin=False, ground=False)
check("api_skip", mannequin.find_mannequin(bare) is None and len(grounds()) == 1)
settings = bpy.context.scene.vmdm
settings.add_mannequin = False
bpy.ops.vmdm.create_smpl_rig()
skipped = bpy.context.active_object
settings.add_mannequin = True
bpy.ops.vmdm.create_smpl_rig()
made = bpy.context.active_object
check("setting_skip", mannequin.find_mannequin(skipped) is None and mannequin_ok(made) and len(grounds()) == 1)
for o in bpy.context.selected_objects:
    o.select_set(False)
bare.select_set(True)
bpy.context.view_layer.objects.active = bare
bpy.ops.vmdm.add_mannequin()
bpy.ops.vmdm.add_mannequin()  # a second time: still one
check("add_mannequin_operator", mannequin_ok(bare) and sum(1 for c in bare.children if mannequin.is_mannequin(c)) == 1)
for o in bpy.context.selected_objects:
    o.select_set(False)
bpy.context.view_layer.objects.active = None
try:
    bpy.ops.vmdm.add_mannequin()
    check("add_mannequin_reports_no_rig", False)
except RuntimeError as e:  # an ERROR report, not a traceback
    check("add_mannequin_reports_no_rig", "select an SMPL rig" in str(e) and "Traceback" not in str(e), message=str(e))

other = bpy.data.scenes.new("Other")
other_ground = stage.ensure_ground(other)
check("ground_per_scene", grounds(other) == [other_ground] and other_ground != first_ground
      and stage.ensure_ground(other) == other_ground and len(grounds()) == 1)

# --- rigs made by Generate Motion and Import BVH -----------------------------------------------
scene = bpy.context.scene
scene.vmdm.model_path = model
scene.vmdm.num, scene.vmdm.steps = 1, 5
for o in bpy.context.selected_objects:
    o.select_set(False)
bpy.context.view_layer.objects.active = None
bpy.ops.vmdm.generate_motion()
gen_rig = bpy.context.view_layer.objects.active
gen_err = follow_errors(gen_rig, mannequin.find_mannequin(gen_rig), [1, 20, 40, scene.frame_end]) \
    if mannequin_ok(gen_rig) else {}
# Clicking on the body selects the mannequin: Generate then bakes onto its rig, not a new one.
for o in bpy.context.selected_objects:
    o.select_set(False)
gen_body = mannequin.find_mannequin(gen_rig) if mannequin_ok(gen_rig) else None
if gen_body is not None:
    gen_body.select_set(True)
    bpy.context.view_layer.objects.active = gen_body
    n_rigs, first_action = sum(1 for o in bpy.data.objects if o.type == "ARMATURE"), gen_rig.animation_data.action
    bpy.ops.vmdm.generate_motion()
    check("generate_onto_selected_mannequin", sum(1 for o in bpy.data.objects if o.type == "ARMATURE") == n_rigs
          and gen_rig.animation_data.action != first_action)
else:
    check("generate_onto_selected_mannequin", False)
check("generate_rig_has_mannequin", mannequin_ok(gen_rig) and gen_err["centre_err"] < 1e-3
      and gen_err["vertex_err"] < 1e-3 and len(grounds()) == 1, **gen_err)
if clip:
    for o in bpy.context.selected_objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = None
    bpy.ops.vmdm.import_bvh_retargeted(filepath=clip, preset="bandai-namco")
    bvh_rig = bpy.context.view_layer.objects.active
    ok = mannequin_ok(bvh_rig) and bvh_rig != gen_rig
    bvh_err = follow_errors(bvh_rig, mannequin.find_mannequin(bvh_rig), [1, 50, 100]) if ok else {}
    check("bvh_rig_has_mannequin", ok and bvh_err["centre_err"] < 1e-3 and bvh_err["vertex_err"] < 1e-3, **bvh_err)

# --- export options ----------------------------------------------------------------------------
fbx_with, fbx_without = os.path.join(tmp, "with.fbx"), os.path.join(tmp, "without.fbx")
api.export_fbx(fbx_with, gen_rig, mannequin=True)
api.export_fbx(fbx_without, gen_rig)
blend_with, blend_without = os.path.join(tmp, "with.blend"), os.path.join(tmp, "without.blend")
api.save_blend(blend_with)
api.save_blend(blend_without, mannequin=False)
check("blend_save_keeps_open_file", mannequin_ok(gen_rig) and bpy.data.filepath == "")


def fbx_meshes(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=path)
    return [(o.name, sorted(g.name for g in o.vertex_groups), o.parent.type if o.parent else None)
            for o in bpy.context.scene.objects if o.type == "MESH"]


def blend_mannequins(path):
    bpy.ops.wm.open_mainfile(filepath=path)
    rigs = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    return sum(1 for r in rigs if mannequin.find_mannequin(r) is not None), len(rigs), \
        sum(1 for o in bpy.data.objects if mannequin.is_mannequin(o))


with_meshes = fbx_meshes(fbx_with)
without_meshes = fbx_meshes(fbx_without)
check("fbx_option", len(with_meshes) == 1 and with_meshes[0][1] == sorted(names) and with_meshes[0][2] == "ARMATURE"
      and without_meshes == [], with_mannequin=with_meshes[:1], without=without_meshes)
n_with, n_rigs, _ = blend_mannequins(blend_with)
n_without, n_rigs2, n_objects = blend_mannequins(blend_without)
check("blend_option", n_with >= 4 and n_with == n_rigs - 1 and n_without == 0 and n_objects == 0 and n_rigs2 == n_rigs,
      rigs=n_rigs, with_mannequin=n_with, without=n_without)

# --- batch bake outputs --------------------------------------------------------------------------
for path in batch_files:
    if path.endswith(".blend"):
        n, rigs, _ = blend_mannequins(path)
        check("batch_blend_has_mannequin", n == 1 and rigs == 1)
    else:
        meshes = fbx_meshes(path)
        check("batch_fbx_has_mannequin", len(meshes) == 1 and meshes[0][1] == sorted(names), meshes=meshes)

json.dump(results, open(out_path, "w"), indent=1)
for k, r in results.items():
    print(f"{'ok  ' if r['ok'] else 'FAIL'} {k}: {({a: b for a, b in r.items() if a != 'ok' and a != 'groups'})}")
