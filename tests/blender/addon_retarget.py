"""Blender side of test_addon.py::test_retarget_*: an SMPL action (a retargeted Bandai-Namco clip)
transferred onto Rigify's human metarig and onto a Mixamo-named rig built here, then measured as
Blender evaluates both armatures.

Usage: blender -b --python addon_retarget.py -- CLIP.bvh OUT.json
The Mixamo rig is built the way Mixamo FBX files arrive in Blender (Y-up centimetre bone data
under an object rotated +90 degrees about X and scaled 0.01), in an A pose with arbitrary rolls and
other proportions, so nothing about its rest pose matches SMPL's.
"""
import json
import math
import sys

import bpy  # first: bpy as a Python module puts Blender's own modules (addon_utils) on sys.path
import addon_utils
import numpy as np
from mathutils import Matrix, Vector

import vmdm_blender
from vmdm_blender import api, retarget_rig
from vmdm_blender.rig import main_child, smpl_skeleton

clip, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()
addon_utils.enable("rigify", default_set=True)
names, parents, rest = smpl_skeleton()

smpl = api.create_smpl_rig()
api.import_bvh_retargeted(clip, "bandai-namco", rig=smpl)


def build_mixamo_rig():
    """A Mixamo-named armature: SMPL's joints scaled by 1.15, arms lowered 40 degrees (A pose)."""
    mix = {"pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck", "head": "Head",
           "left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot", "left_foot": "LeftToeBase",
           "left_collar": "LeftShoulder", "left_shoulder": "LeftArm", "left_elbow": "LeftForeArm",
           "left_wrist": "LeftHand", "left_hand": "LeftHandMiddle1"}
    for k in list(mix):
        if k.startswith("left_"):
            mix["right_" + k[5:]] = "Right" + mix[k][4:]
    p = {n: Vector(rest[j]) * 1.15 for j, n in enumerate(names)}
    lift = -min(v.z for v in p.values())
    p = {n: v + Vector((0, 0, lift)) for n, v in p.items()}
    for side, sign in (("left", 1.0), ("right", -1.0)):  # A pose: arms down about the shoulder joint
        pivot = p[f"{side}_shoulder"]
        R = Matrix.Rotation(math.radians(40.0) * sign, 3, "Y")
        for j in ("elbow", "wrist", "hand"):
            p[f"{side}_{j}"] = pivot + R @ (p[f"{side}_{j}"] - pivot)
    joints = [(mix[n], mix[names[parents[j]]] if parents[j] >= 0 else None, p[n]) for j, n in enumerate(names)]
    joints += [("HeadTop_End", "Head", p["head"] + Vector((0, 0, 0.2)))]
    for side in ("Left", "Right"):
        lo = side.lower()
        joints += [(f"{side}Toe_End", f"{side}ToeBase", p[f"{lo}_foot"] + Vector((0, -0.07, 0))),
                   (f"{side}HandMiddle2", f"{side}HandMiddle1",
                    p[f"{lo}_hand"] + (p[f"{lo}_hand"] - p[f"{lo}_wrist"]).normalized() * 0.04)]
    arm = bpy.data.armatures.new("Armature")
    obj = bpy.data.objects.new("Armature", arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    obj.scale = (0.01, 0.01, 0.01)
    obj.location = (1.5, 0.0, 0.0)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    to_arm = Matrix.Rotation(math.radians(-90.0), 3, "X") * 100.0  # world metres -> Y-up centimetres
    children = {}
    for name, parent, _ in joints:
        children.setdefault(parent, []).append(name)
    pos = {name: to_arm @ v for name, _, v in joints}
    rng = np.random.default_rng(1)
    for name, parent, _ in joints:
        eb = arm.edit_bones.new("mixamorig:" + name)
        kids = children.get(name, [])
        main = {"Hips": "Spine", "Spine2": "Neck"}.get(name, kids[0] if kids else None)
        eb.head = pos[name]
        eb.tail = pos[main] if main else pos[name] + Vector((0, 8.0, 0))
        eb.roll = float(rng.uniform(-math.pi, math.pi))
        if parent:
            eb.parent = arm.edit_bones["mixamorig:" + parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def world_points(obj, frames, bone_names, attr="head"):
    out = np.empty((len(frames), len(bone_names), 3))
    for k, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        M = ev.matrix_world
        out[k] = [M @ getattr(ev.pose.bones[b], attr) for b in bone_names]
    return out


def world_axis(obj, frames, bone_names, axis):
    """Where each bone carries the character axis ``axis`` (a world vector in the rest pose)."""
    out = np.empty((len(frames), len(bone_names), 3))
    R_obj = obj.matrix_world.to_3x3().normalized()
    for k, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        for i, b in enumerate(bone_names):
            pb = ev.pose.bones[b]
            from_rest = pb.matrix.to_3x3() @ pb.bone.matrix_local.to_3x3().inverted()
            out[k, i] = R_obj @ from_rest @ R_obj.inverted() @ Vector(axis[i])
    return out


def angle(a, b):
    cos = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def direction_errors(target, bmap):
    """Angle (degrees) between each mapped bone's world direction on the target and on SMPL, per
    frame: head -> head of the bone mapped from the next SMPL joint, or head -> tail at chain ends."""
    frames = np.arange(bpy.context.scene.frame_start, bpy.context.scene.frame_end + 1)
    js = [j for j, n in enumerate(names) if n in bmap]
    sh = world_points(smpl, frames, [names[j] for j in js])
    st = world_points(smpl, frames, [names[j] for j in js], "tail")
    th = world_points(target, frames, [bmap[names[j]] for j in js])
    tt = world_points(target, frames, [bmap[names[j]] for j in js], "tail")
    col = {j: k for k, j in enumerate(js)}
    per_bone, dirs_s = {}, []
    for k, j in enumerate(js):
        c = main_child(names, parents, j)
        if c is not None and c in col:
            a, b = th[:, col[c]] - th[:, k], sh[:, col[c]] - sh[:, k]
        else:
            a, b = tt[:, k] - th[:, k], st[:, k] - sh[:, k]
        per_bone[names[j]] = angle(a, b)
        dirs_s.append(b)
    errs = np.stack(list(per_bone.values()))
    # Twist: a character axis (front, or up for bones along the front) carried by each bone,
    # compared perpendicular to the bone on both rigs; the branching pelvis and chest are left out
    # (their side-to-side line is checked as facing below).
    twist_js = [k for k, j in enumerate(js) if names[j] not in retarget_rig.SIDE_PAIRS]
    ref = retarget_rig.twist_axes(smpl, target, bmap)
    refs = [ref[names[js[k]]] for k in twist_js]
    at = world_axis(target, frames, [bmap[names[js[k]]] for k in twist_js], refs)
    as_ = world_axis(smpl, frames, [names[js[k]] for k in twist_js], refs)
    twist = []
    for i, k in enumerate(twist_js):
        d = dirs_s[k] / np.linalg.norm(dirs_s[k], axis=-1, keepdims=True)
        perp = lambda v: v - np.sum(v * d, -1, keepdims=True) * d  # noqa: E731
        twist.append(angle(perp(at[:, i]), perp(as_[:, i])))
    twist = np.stack(twist)
    # Facing: the hips' side-to-side line, which the spine direction alone would not fix.
    side_t = th[:, col[names.index("left_hip")]] - th[:, col[names.index("right_hip")]]
    side_s = sh[:, col[names.index("left_hip")]] - sh[:, col[names.index("right_hip")]]
    side_t[:, 2] = side_s[:, 2] = 0.0
    # pelvis_travel: start-to-end distance of the pelvis on both rigs (ratio = the root scale).
    return {"mean_deg": float(errs.mean()), "max_deg": float(errs.max()),
            "worst_bone": max(per_bone, key=lambda n: per_bone[n].mean()),
            "per_bone_mean_deg": {n: float(v.mean()) for n, v in per_bone.items()},
            "facing_max_deg": float(angle(side_t, side_s).max()),
            "twist_mean_deg": float(twist.mean()), "twist_max_deg": float(twist.max()),
            "frames": int(len(frames)), "bones": len(js),
            "pelvis_travel": [float(np.linalg.norm(th[-1, 0] - th[0, 0])), float(np.linalg.norm(sh[-1, 0] - sh[0, 0]))]}


results = {}
bpy.ops.object.armature_human_metarig_add()
metarig = bpy.context.active_object
metarig.location = (-1.5, 0.0, 0.0)
mixamo = build_mixamo_rig()
for rig_name, target, preset in (("rigify_metarig", metarig, "rigify_metarig"), ("mixamo", mixamo, "auto")):
    for twist in (False, True):
        # 'auto' must find the Mixamo map through the 'mixamorig:' prefix
        action, info = api.retarget_to_rig(smpl, target, preset, twist=twist)
        bmap = retarget_rig.resolve_bone_map(target, preset)[0]
        results[f"{rig_name}{'_twist' if twist else ''}"] = dict(direction_errors(target, bmap), missing=info["missing"],
                                                                scale=info["scale"], action=action.name)
json.dump(results, open(out_path, "w"), indent=1)
for k, r in results.items():
    print(f"retarget {k}: mean bone-direction error {r['mean_deg']:.3f} deg, max {r['max_deg']:.3f} deg "
          f"(worst {r['worst_bone']}), twist vs SMPL mean {r['twist_mean_deg']:.1f} max {r['twist_max_deg']:.1f} deg, "
          f"facing max {r['facing_max_deg']:.2f} deg over {r['frames']} frames")
