"""Blender side of test_addon.py::test_retarget_*: an SMPL action (a retargeted Bandai-Namco clip)
transferred onto the rigs people have, all built here, and measured as Blender evaluates them:

* Rigify's human meta-rig, and the rig Rigify generates from it (keyed on its FK controls, measured
  on its DEF- bones, what a skinned character follows);
* a Mixamo rig the way Mixamo FBX files arrive in Blender (Y-up centimetre bone data under an
  object rotated +90 degrees about X and scaled 0.01, 'mixamorig:' names), and one without the
  namespace in metres;
* an Unreal (UE5 mannequin) skeleton and a VRoid (VRM) humanoid with other proportions;
* an unknown rig (Unreal-like, other case, separators and 'Left Thigh' names, an extra prop bone)
  that only the automatic bone map can read.

Each is A-posed or otherwise off SMPL's rest, with arbitrary rolls and other leg proportions.
Per rig: the bone-direction error against SMPL per mapped joint, the facing, the twist (twist runs),
the foot skating (vmdm.foot_skating, the metric's measure) of target and source, with and without
planted feet.

Usage: blender -b --python addon_retarget.py -- CLIP.bvh OUT.json [TMPDIR [RIG ...]]
"""
import json
import math
import os
import sys

import bpy  # first: bpy as a Python module puts Blender's own modules (addon_utils) on sys.path
import addon_utils
import numpy as np
from mathutils import Matrix, Vector

import vmdm
import vmdm_blender
from vmdm import axes
from vmdm_blender import api, bone_automap, compat, retarget_rig
from vmdm_blender.rig import main_child, smpl_skeleton

argv = sys.argv[sys.argv.index("--") + 1:]
clip, out_path = argv[:2]
tmp = argv[2] if len(argv) > 2 else os.path.dirname(os.path.abspath(out_path))
only = set(argv[3:])
os.environ["BLENDER_USER_SCRIPTS"] = os.path.join(tmp, "user_scripts")  # Save Bone Map writes there
bpy.ops.wm.read_factory_settings(use_empty=True)
vmdm_blender.register()
addon_utils.enable("rigify", default_set=True)
names, parents, rest = smpl_skeleton()
LIMBS = ["hip", "knee", "ankle", "foot", "collar", "shoulder", "elbow", "wrist", "hand"]

smpl = api.create_smpl_rig()
api.import_bvh_retargeted(clip, "bandai-namco", rig=smpl)
scene = bpy.context.scene
FPS = scene.render.fps / scene.render.fps_base


# --- rigs built here ------------------------------------------------------------------------------

def smpl_points(scale=1.0, thigh=1.0, shin=1.0, arm_down=40.0):
    """SMPL's rest joints (Blender axes) scaled, with other thigh and shin lengths and the arms
    lowered ``arm_down`` degrees about the shoulders, standing on z = 0: {joint: Vector}."""
    p = {n: Vector(rest[j]) * scale for j, n in enumerate(names)}
    for side in ("left", "right"):
        for top, factor, below in (("hip", thigh, ("knee", "ankle", "foot")), ("knee", shin, ("ankle", "foot"))):
            seg = p[f"{side}_{below[0]}"] - p[f"{side}_{top}"]
            for b in below:
                p[f"{side}_{b}"] = p[f"{side}_{b}"] + seg * (factor - 1.0)
    lift = -min(v.z for v in p.values())
    p = {n: v + Vector((0, 0, lift)) for n, v in p.items()}
    for side, sign in (("left", 1.0), ("right", -1.0)):  # A pose: arms down about the shoulder joint
        pivot = p[f"{side}_shoulder"]
        R = Matrix.Rotation(math.radians(arm_down) * sign, 3, "Y")
        for j in ("elbow", "wrist", "hand"):
            p[f"{side}_{j}"] = pivot + R @ (p[f"{side}_{j}"] - pivot)
    return p


def build_rig(name, bones, location=(0.0, 0.0, 0.0), yup_cm=False, seed=1):
    """An armature from [(bone, parent, head, tail or None)] in world metres (Z up); None tails
    point at the bone's first child, or 5 cm on along the parent for leaves.  Rolls are random.
    yup_cm: as Mixamo FBX files import (Y-up centimetre bones, object rotated 90 degrees about X,
    scaled 0.01)."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    scene.collection.objects.link(obj)
    obj.location = location
    to_arm = Matrix.Identity(3)
    if yup_cm:
        obj.rotation_euler = (math.radians(90.0), 0.0, 0.0)
        obj.scale = (0.01, 0.01, 0.01)
        to_arm = Matrix.Rotation(math.radians(-90.0), 3, "X") * 100.0
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    children = {}
    for b, parent, _, _ in bones:
        children.setdefault(parent, []).append(b)
    pos = {b: h for b, _, h, _ in bones}
    par = {b: parent for b, parent, _, _ in bones}
    rng = np.random.default_rng(seed)
    for b, parent, h, t in bones:
        eb = arm.edit_bones.new(b)
        kids = children.get(b, [])
        if t is None:
            if kids and (pos[kids[0]] - h).length > 1e-4:
                t = pos[kids[0]]
            else:
                along = (h - pos[parent]) if parent and (h - pos[parent]).length > 1e-4 else Vector((0, 0, 1))
                t = h + along.normalized() * 0.05
        eb.head, eb.tail = to_arm @ h, to_arm @ t
        eb.roll = float(rng.uniform(-math.pi, math.pi))
        if parent:
            eb.parent = arm.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def named_skeleton(p, center, limb, extra_spine=False, neck2=None, root=None, hand_children=(), twists=False):
    """[(bone, parent, head, tail)] of a humanoid: ``center`` {joint: name} for pelvis, spine1..3,
    neck, head; ``limb(side 'L'/'R', what)`` names limbs.  extra_spine: a bone between each pair of
    spine joints (Unreal's spine_02, spine_04) named center['spine1.5'], ['spine2.5']."""
    out = []
    if root:
        out.append((root, None, Vector((0, 0, 0)), Vector((0, 0.2, 0))))
    spine = ["pelvis", "spine1", "spine2", "spine3", "neck", "head"]
    prev = root
    for i, j in enumerate(spine):
        if extra_spine and j in ("spine2", "spine3"):
            mid = center[f"{spine[i - 1]}.5"]
            out.append((mid, prev, (p[spine[i - 1]] + p[j]) / 2, p[j]))
            prev = mid
        if neck2 and j == "head":
            out.append((neck2, prev, (p["neck"] + p["head"]) / 2, p["head"]))
            prev = neck2
        nxt = p[spine[i + 1]] if i + 1 < len(spine) else p["head"] + Vector((0, 0, 0.2))
        out.append((center[j], prev, p[j], nxt if j != "pelvis" else p["spine1"]))
        prev = center[j]
    for s, side in (("L", "left"), ("R", "right")):
        chain = [("hip", center["pelvis"]), ("knee", None), ("ankle", None), ("foot", None)]
        par = center["pelvis"]
        for what, _ in chain:
            tail = p[f"{side}_foot"] + Vector((0, -0.07, 0)) if what == "foot" else None
            out.append((limb(s, what), par, p[f"{side}_{what}"], tail))
            par = limb(s, what)
        par = center["spine3"]
        for what in ("collar", "shoulder", "elbow", "wrist", "hand"):
            out.append((limb(s, what), par, p[f"{side}_{what}"], None))
            par = limb(s, what)
        d = (p[f"{side}_hand"] - p[f"{side}_wrist"]).normalized()
        out.append((limb(s, "hand2"), limb(s, "hand"), p[f"{side}_hand"] + d * 0.04, None))
        for k, f in enumerate(hand_children):  # other fingers: the wrist has several children
            off = Vector((0, -0.02 if k == 0 else 0.02, 0))
            out.append((limb(s, f), limb(s, "wrist"), p[f"{side}_wrist"] + d * 0.03 + off, p[f"{side}_hand"] + off))
        if twists:
            for a, b in (("hip", "knee"), ("shoulder", "elbow")):
                out.append((limb(s, a + "_twist"), limb(s, a), (p[f"{side}_{a}"] + p[f"{side}_{b}"]) / 2, None))
    return out


def mixamo_rig(namespace, yup_cm):
    mix = {"pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck", "head": "Head"}
    limbs = dict(zip(LIMBS + ["hand2"], ["UpLeg", "Leg", "Foot", "ToeBase", "Shoulder", "Arm", "ForeArm", "Hand",
                                        "HandMiddle1", "HandMiddle2"]))
    ns = "mixamorig:" if namespace else ""
    center = {k: ns + v for k, v in mix.items()}
    side = lambda s, what: f"{ns}{'Left' if s == 'L' else 'Right'}{limbs.get(what, what)}"  # noqa: E731
    bones = named_skeleton(smpl_points(1.15), center, side, hand_children=("HandIndex1", "HandThumb1"))
    return build_rig("Armature" if namespace else "MixamoPlain", bones, (1.5, 0, 0) if namespace else (3.0, 0, 0),
                     yup_cm=yup_cm)


def unreal_rig(renamed=False):
    if not renamed:
        center = {"pelvis": "pelvis", "spine1": "spine_01", "spine1.5": "spine_02", "spine2": "spine_03",
                  "spine2.5": "spine_04", "spine3": "spine_05", "neck": "neck_01", "head": "head"}
        limbs = dict(zip(LIMBS + ["hand2", "index", "thumb", "hip_twist", "shoulder_twist"],
                         ["thigh", "calf", "foot", "ball", "clavicle", "upperarm", "lowerarm", "hand", "middle_01",
                          "middle_02", "index_01", "thumb_01", "thigh_twist_01", "upperarm_twist_01"]))
        side = lambda s, what: f"{limbs[what]}_{s.lower()}"  # noqa: E731
        neck2, root = "neck_02", "root"
    else:  # other case and separators; the left side 'Left Thigh', the right 'THIGH-R'
        center = {"pelvis": "Pelvis", "spine1": "Spine-01", "spine1.5": "Spine-02", "spine2": "Spine-03",
                  "spine2.5": "Spine-04", "spine3": "Spine-05", "neck": "Neck-01", "head": "HEAD"}
        limbs = dict(zip(LIMBS + ["hand2", "index", "thumb", "hip_twist", "shoulder_twist"],
                         ["Thigh", "Calf", "Foot", "Ball", "Clavicle", "Upper Arm", "Lower Arm", "Hand", "Middle 01",
                          "Middle 02", "Index 01", "Thumb 01", "Thigh Twist", "Upper Arm Twist"]))
        side = (lambda s, what: f"Left {limbs[what]}" if s == "L"  # noqa: E731
                else limbs[what].upper().replace(" ", "_") + "-R")
        neck2, root = "Neck.02", "Root"
    p = smpl_points(1.05, thigh=1.12, shin=0.95, arm_down=45.0)
    bones = named_skeleton(p, center, side, extra_spine=True, neck2=neck2, root=root, hand_children=("index", "thumb"),
                           twists=True)
    if renamed:  # extra bones that are no SMPL joint
        bones.append(("Prop_Sword", side("R", "wrist"), p["right_wrist"] + Vector((0, -0.05, -0.05)), None))
        bones.append(("Cape", center["spine3"], p["spine3"] + Vector((0, 0.12, 0)), p["spine3"] + Vector((0, 0.2, -0.5))))
    return build_rig("UE_Renamed" if renamed else "UE_Mannequin", bones, (-3.0 if renamed else 4.5, 0, 0), seed=3)


def vrm_rig():
    center = {"pelvis": "J_Bip_C_Hips", "spine1": "J_Bip_C_Spine", "spine2": "J_Bip_C_Chest",
              "spine3": "J_Bip_C_UpperChest", "neck": "J_Bip_C_Neck", "head": "J_Bip_C_Head"}
    limbs = dict(zip(LIMBS + ["hand2", "index", "thumb"],
                     ["UpperLeg", "LowerLeg", "Foot", "ToeBase", "Shoulder", "UpperArm", "LowerArm", "Hand", "Middle1",
                      "Middle2", "Index1", "Thumb1"]))
    side = lambda s, what: f"J_Bip_{s}_{limbs[what]}"  # noqa: E731
    p = smpl_points(0.9, thigh=1.05, shin=1.15, arm_down=30.0)
    return build_rig("VRoid", named_skeleton(p, center, side, root="Root", hand_children=("index", "thumb")),
                     (-4.5, 0, 0), seed=5)


def rigify_generated():
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    meta.name = "metarig_for_generate"
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.active_object
    rig.location = (-1.5, 0.0, 0.0)
    bpy.ops.object.mode_set(mode="OBJECT")
    meta.hide_set(True)
    return rig


# --- measures -------------------------------------------------------------------------------------

_cache = {}


def world_points(obj, frames, bone_names, attr="head"):
    """World heads (or tails) (F, B, 3) of ``bone_names`` as Blender evaluates ``obj``; one pass over
    the frames gives both (kept until the next retarget), the SMPL rig's for the whole run."""
    key = (obj.name, tuple(bone_names), tuple(frames))
    if key not in _cache:
        nb = len(obj.pose.bones)
        index = [obj.pose.bones.find(b) for b in bone_names]
        buf = np.empty(nb * 3, dtype=np.float32)
        heads, tails = np.empty((len(frames), len(bone_names), 3)), np.empty((len(frames), len(bone_names), 3))
        for k, f in enumerate(frames):
            scene.frame_set(int(f))
            ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
            M = np.array(ev.matrix_world)
            for name, out in (("head", heads), ("tail", tails)):
                ev.pose.bones.foreach_get(name, buf)
                out[k] = buf.reshape(nb, 3)[index].astype(np.float64) @ M[:3, :3].T + M[:3, 3]
        _cache[key] = {"head": heads, "tail": tails}
    return _cache[key][attr]


def world_axis(obj, frames, bone_names, axis):
    """Where each bone carries the character axis ``axis`` (a world vector in the rest pose)."""
    out = np.empty((len(frames), len(bone_names), 3))
    R_obj = obj.matrix_world.to_3x3().normalized()
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        for i, b in enumerate(bone_names):
            pb = ev.pose.bones[b]
            from_rest = pb.matrix.to_3x3() @ pb.bone.matrix_local.to_3x3().inverted()
            out[k, i] = R_obj @ from_rest @ R_obj.inverted() @ Vector(axis[i])
    return out


def angle(a, b):
    cos = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def skating(obj, frames, bmap, scale):
    """vmdm.foot_skating of the rig's joints (heads of the bones ``bmap`` shows them with), in the
    source's size (divided by the root scale), Y up."""
    js = [n for n in names if n in bmap]
    h = world_points(obj, frames, [bmap[n] for n in js])
    pos = np.repeat(h[:, :1], len(names), axis=1)  # unmapped joints: at the pelvis (unused by the measure)
    for k, n in enumerate(js):
        pos[:, names.index(n)] = h[:, k]
    yup = axes.points_from_blender(pos / scale)
    r = vmdm.foot_skating(yup[None], FPS)
    if os.environ.get("VMDM_RETARGET_DEBUG"):
        np.save(os.path.join(tmp, f"pos_{obj.name}_{len(os.listdir(tmp))}.npy"), yup)
    return {"speed": float(r["speed"]), "ratio": float(r["ratio"]), "contact_fraction": float(r["contact_fraction"])}


def direction_errors(target, bmap, twist_check=False):
    """Angle (degrees) between each mapped bone's world direction on the target and on SMPL, per
    frame: head -> head of the bone mapped from the next SMPL joint, or head -> tail at chain ends."""
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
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
    out = {}
    if twist_check:
        # Twist: a character axis (front, or up for bones along the front) carried by each bone,
        # compared perpendicular to the bone on both rigs; the branching pelvis and chest are left
        # out (their side-to-side line is checked as facing below).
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
        out.update(twist_mean_deg=float(twist.mean()), twist_max_deg=float(twist.max()))
    # Facing: the hips' side-to-side line, which the spine direction alone would not fix.
    side_t = th[:, col[names.index("left_hip")]] - th[:, col[names.index("right_hip")]]
    side_s = sh[:, col[names.index("left_hip")]] - sh[:, col[names.index("right_hip")]]
    side_t[:, 2] = side_s[:, 2] = 0.0
    # pelvis_travel: start-to-end distance of the pelvis on both rigs (ratio = the root scale).
    out.update({"mean_deg": float(errs.mean()), "max_deg": float(errs.max()),
                "worst_bone": max(per_bone, key=lambda n: per_bone[n].max()),
                "per_bone_max_deg": {n: float(v.max()) for n, v in per_bone.items()},
                "per_bone_p95_deg": {n: float(np.percentile(v, 95)) for n, v in per_bone.items()},
                "per_bone_worst_frame": {n: int(frames[int(np.argmax(v))]) for n, v in per_bone.items()},
                "facing_max_deg": float(angle(side_t, side_s).max()),
                "frames": int(len(frames)), "bones": len(js),
                "pelvis_travel": [float(np.linalg.norm(th[-1, 0] - th[0, 0])), float(np.linalg.norm(sh[-1, 0] - sh[0, 0]))]})
    return out


# --- the runs -------------------------------------------------------------------------------------

frames_all = np.arange(scene.frame_start, scene.frame_end + 1)
results = {"source_skating": skating(smpl, frames_all, {n: n for n in names}, 1.0)}


def run(key, target, preset, measure_map=None, twist=False, plant=True):
    import time

    for k in [k for k in _cache if k[0] != smpl.name]:
        del _cache[k]
    t = time.perf_counter()
    action, info = api.retarget_to_rig(smpl, target, preset, twist=twist, plant_feet=plant)
    seconds = time.perf_counter() - t
    bmap = measure_map or retarget_rig.resolve_bone_map(target, preset)[0]
    r = direction_errors(target, bmap, twist_check=twist)
    r.update(missing=info["missing"], scale=info["scale"], action=action.name, map=info["map"], passes=info["passes"],
             planted=info["planted"], seconds=seconds, skating=skating(target, frames_all, bmap, info["scale"]),
             keyed=sorted(info["controls"]))
    results[key] = r
    print(f"retarget {key} ({info['map']} map, {info['passes']} passes, {seconds:.2f} s): max bone-direction error "
          f"{r['max_deg']:.3f} deg (worst {r['worst_bone']}), mean {r['mean_deg']:.3f}, facing max {r['facing_max_deg']:.2f}; "
          f"skating {r['skating']['speed']:.4f} m/s vs source {results['source_skating']['speed']:.4f}", flush=True)
    return action, info


def wanted(key):
    return not only or key in only


PLANTS = (False, True)  # every rig: directions alone, then with planted feet (the default)
if wanted("rigify_metarig"):
    bpy.ops.object.armature_human_metarig_add()
    metarig = bpy.context.active_object
    metarig.location = (-1.5, 2.0, 0.0)
    for plant in PLANTS:
        run("rigify_metarig" + ("" if plant else "_unplanted"), metarig, "rigify_metarig", plant=plant)
    run("rigify_metarig_twist", metarig, "rigify_metarig", twist=True, plant=False)
if wanted("rigify_generated"):
    rig = rigify_generated()
    deform = {j: b.replace("ORG-", "DEF-") for j, b in retarget_rig.resolve_bone_map(rig, "rigify_generated")[0].items()}
    for plant in PLANTS:
        run("rigify_generated" + ("" if plant else "_unplanted"), rig, "auto", measure_map=deform, plant=plant)
    results["rigify_generated"]["ik_fk"] = {b: float(rig.pose.bones[b]["IK_FK"]) for b in
                                            ("thigh_parent.L", "thigh_parent.R", "upper_arm_parent.L", "upper_arm_parent.R")}
    results["rigify_generated"]["ik_fk_keyed"] = sorted(fc.data_path for fc in compat.all_fcurves(rig.animation_data.action)
                                                        if fc.data_path.endswith('["IK_FK"]'))
if wanted("mixamo"):
    mixamo = mixamo_rig(namespace=True, yup_cm=True)
    for plant in PLANTS:
        run("mixamo" + ("" if plant else "_unplanted"), mixamo, "auto", plant=plant)  # found through 'mixamorig:'
    run("mixamo_twist", mixamo, "auto", twist=True, plant=False)
if wanted("mixamo_plain"):
    plain = mixamo_rig(namespace=False, yup_cm=False)
    for plant in PLANTS:
        run("mixamo_plain" + ("" if plant else "_unplanted"), plain, "auto", plant=plant)
if wanted("unreal"):
    ue = unreal_rig()
    for plant in PLANTS:
        run("unreal" + ("" if plant else "_unplanted"), ue, "auto", plant=plant)
if wanted("vrm"):
    vr = vrm_rig()
    for plant in PLANTS:
        run("vrm" + ("" if plant else "_unplanted"), vr, "auto", plant=plant)
if wanted("auto"):
    renamed = unreal_rig(renamed=True)
    report = api.auto_bone_map(renamed)
    ue_names = json.load(open(retarget_rig.bone_map_presets()["unreal"]))["bones"]
    expect = {}
    for j, b in ue_names.items():  # the same skeleton under the renamed scheme
        lookup = {"pelvis": "Pelvis", "spine_01": "Spine-01", "spine_03": "Spine-03", "spine_05": "Spine-05",
                  "neck_01": "Neck-01", "head": "HEAD"}
        if b in lookup:
            expect[j] = lookup[b]
        else:
            stem, s = b.rsplit("_", 1)
            words = {"thigh": "Thigh", "calf": "Calf", "foot": "Foot", "ball": "Ball", "clavicle": "Clavicle",
                     "upperarm": "Upper Arm", "lowerarm": "Lower Arm", "hand": "Hand", "middle_01": "Middle 01"}[stem]
            expect[j] = f"Left {words}" if s == "l" else words.upper().replace(" ", "_") + "-R"
    results["auto_map"] = {"bones": report["bones"], "expected": expect, "unmatched_joints": report["unmatched_joints"],
                           "unmapped_bones": report["unmapped_bones"], "notes": report["notes"],
                           "described": bone_automap.describe(report)}
    print("auto map:", bone_automap.describe(report))
    # The operators: Detect reports, Save writes a user preset that is then a preset like the others.
    for o in bpy.context.selected_objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = renamed
    renamed.select_set(True)
    results["auto_map"]["detect_op"] = sorted(bpy.ops.vmdm.auto_bone_map())
    results["auto_map"]["save_op"] = sorted(bpy.ops.vmdm.save_bone_map(name="my renamed rig"))
    presets = retarget_rig.bone_map_presets()
    results["auto_map"]["saved_preset"] = presets.get("my_renamed_rig")
    results["auto_map"]["saved_bones"] = retarget_rig.resolve_bone_map(renamed, "my_renamed_rig")[0] \
        if "my_renamed_rig" in presets else {}
    os.remove(presets["my_renamed_rig"]) if "my_renamed_rig" in presets else None
    for plant in PLANTS:
        run("auto" + ("" if plant else "_unplanted"), renamed, "auto", plant=plant)
    # A rig nothing can read: the error names the presets and what the automatic map missed.
    junk = build_rig("Junk", [("a", None, Vector((0, 0, 0)), Vector((0, 0, 1))), ("b", "a", Vector((0, 0, 1)), None)])
    try:
        api.retarget_to_rig(smpl, junk, "auto")
        results["junk_error"] = ""
    except ValueError as e:
        results["junk_error"] = str(e)
# The root following the feet, on a closed-form case: a walk whose stance foot slides forward at
# 0.2 m/frame-units while the other swings; single support gets all of the slide back through the
# root, double support the mean of the two feet's steps; heights are pinned without accumulating;
# a loop comes back to its start.
F = 40
t = np.arange(F, dtype=float)
left_down = (t % 20) < 10
X = {n: np.zeros((F, 3)) for n in ("left_ankle", "right_ankle")}
X["left_ankle"][:, 1] = np.where(left_down, 0.2 * t, 10.0 * t)  # down: slides 0.2 per frame; up: swings
X["right_ankle"][:, 1] = np.where(~left_down, 0.2 * t, 10.0 * t)
contacts = np.zeros((F, 4), bool)
contacts[:, 0], contacts[:, 1] = left_down, ~left_down
offsets = retarget_rig.root_following_feet(X, contacts, np.eye(4), sigma=0.0)
held = list(range(1, 10))  # the first stance of the left foot (frames 0-9), on both frames of each step
results["root_follow"] = {
    "stance_drift": float(np.ptp((X["left_ankle"][held, 1] + offsets[held, 1]))),
    "per_frame_back": float(-(offsets[held[-1], 1] - offsets[held[0], 1]) / (held[-1] - held[0])),
    "cyclic_end": float(np.abs(retarget_rig.root_following_feet(X, contacts, np.eye(4), cyclic=True,
                                                                   sigma=0.0)[-1, :2]).max())}
json.dump(results, open(out_path, "w"), indent=1)
