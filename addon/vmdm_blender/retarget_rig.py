"""SMPL action -> a user's armature, by matching world bone directions.

Rest poses differ between rigs (T vs A pose, bone rolls, Y-up FBX rigs, centimetres), so no local
rotation is copied.  Instead, for each mapped bone, in SMPL's (parent-first) order, every frame:

* the bone's *direction* is the segment from its head to the head of the bone mapped from SMPL's
  next joint in the chain (``rig.main_child``), or to its tail for chain ends, in both rigs;
* it gets the world rotation that swings the direction it inherits from its (nearest mapped)
  parent onto the SMPL bone's current world direction, the smallest such rotation, so its twist
  comes from the parent; made relative to that parent, that is its pose;
* optionally (``twist=True``) the twist about that direction comes from the SMPL bone as well: a
  character axis (front, or up for bones that point forward) is carried by the SMPL bone's world
  rotation and matched, so head turns and forearm twists survive.  Both rigs face -Y at rest (as
  Blender characters do), so the same axis is the rest reference in both.  Not the default: SMPL
  motions from ``vmdm.retarget`` currently carry large twists about bone axes (tens of degrees,
  up to ~180 on the thighs of Bandai-Namco clips) that do not move any joint but would twist a
  skinned character; the swing ignores them;
* the two branching joints (pelvis, chest) take their side-to-side direction from their children
  (hips, collars), so facing and lean follow SMPL's own geometry.

Unmapped bones between mapped ones are set to their rest pose (they are not keyed).  The root
(what pelvis maps to) also follows SMPL's pelvis path, scaled by the ratio of the rigs' hip heights
above the feet and placed relative to the target object's origin, its feet on its own rest floor.
"""
import json
import os

import bpy
import numpy as np
from mathutils import Matrix

from . import bake as bakemod, rig as rigmod, runtime

# Branching SMPL joints: (left, right) children whose heads give the side-to-side direction.
SIDE_PAIRS = {"pelvis": ("left_hip", "right_hip"), "spine3": ("left_collar", "right_collar")}
FOOT_JOINTS = ("left_ankle", "right_ankle", "left_foot", "right_foot")
# Character axes in Blender (facing -Y, left = +X, up = +Z): the twist references.
CHARACTER_AXES = (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))


# --- bone maps ---------------------------------------------------------------------------------

def bone_map_presets():
    """{preset name: file} of the bone maps shipped in bone_maps/."""
    return {os.path.splitext(f)[0]: os.path.join(runtime.BONE_MAP_DIR, f)
            for f in sorted(os.listdir(runtime.BONE_MAP_DIR)) if f.endswith(".json")}


def _read_map(path):
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    bones = data.get("bones", data)
    if not isinstance(bones, dict) or not all(isinstance(v, str) for v in bones.values()):
        raise ValueError(f"{path}: a bone map is {{\"bones\": {{\"smpl_joint\": \"target bone\"}}}}")
    return bones


def _match_name(wanted, target_names):
    """Exact name, else the same name after a namespace prefix ('mixamorig:Hips' ~ 'Hips')."""
    if wanted in target_names:
        return wanted
    for n in target_names:
        if n.rsplit(":", 1)[-1] == wanted:
            return n
    return None


def resolve_bone_map(target, bone_map):
    """bone_map: 'auto', a preset name, a .json path or a dict {smpl joint: target bone}.
    Returns ({smpl joint: actual target bone name}, [entries not found in the target])."""
    names = set(rigmod.smpl_skeleton()[0])
    if isinstance(bone_map, dict):
        wanted = dict(bone_map.get("bones", bone_map))
    elif bone_map in (None, "", "auto", "AUTO"):
        best = max(((resolve_bone_map(target, p)[0], p) for p in bone_map_presets().values()), key=lambda r: len(r[0]))
        if len(best[0]) < 12:
            raise ValueError(f"'{target.name}': no bone-map preset fits ({', '.join(bone_map_presets())}); pick one or "
                             f"give a .json file")
        wanted = _read_map(best[1])
    else:
        path = bone_map_presets().get(bone_map, bone_map)
        if not os.path.isfile(path):
            raise ValueError(f"unknown bone map '{bone_map}' (presets: {', '.join(bone_map_presets())}, or a .json file)")
        wanted = _read_map(path)
    unknown = [k for k in wanted if k not in names]
    if unknown:
        raise ValueError(f"bone map: not SMPL joints: {', '.join(unknown)}")
    target_names = list(target.data.bones.keys())
    resolved, missing = {}, []
    for smpl, tname in wanted.items():
        actual = _match_name(tname, target_names)
        if actual is None:
            missing.append(tname)
        else:
            resolved[smpl] = actual
    return resolved, missing


# --- geometry (numpy, vectorised over frames) --------------------------------------------------

def _normalize(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def rotation_between(a, b):
    """(F, 3, 3) smallest rotations taking unit vectors a onto b ((F, 3) each)."""
    v = np.cross(a, b)
    c = np.einsum("fi,fi->f", a, b)
    K = np.zeros(a.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    opposite = c < -1.0 + 1e-9
    scale = 1.0 / np.where(opposite, 1.0, 1.0 + c)
    R = np.eye(3) + K + (K @ K) * scale[..., None, None]
    if opposite.any():  # half turn about any axis perpendicular to a
        ax = np.cross(a[opposite], [1.0, 0.0, 0.0])
        weak = np.linalg.norm(ax, axis=-1) < 1e-6
        ax[weak] = np.cross(a[opposite][weak], [0.0, 1.0, 0.0])
        ax = _normalize(ax)
        R[opposite] = 2.0 * ax[:, :, None] * ax[:, None, :] - np.eye(3)
    return R


def frame_from(d1, d2):
    """Orthonormal frames (..., 3, 3), columns: d1, d2 made orthogonal to d1, their cross product."""
    e1 = _normalize(d1)
    e2 = _normalize(d2 - np.sum(d2 * e1, axis=-1, keepdims=True) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


# --- the retarget ------------------------------------------------------------------------------

def sample_world_joints(obj, frames, names, scene):
    """As Blender evaluates ``obj`` at ``frames``: world heads and tails (F, J, 3) of the bones
    ``names`` and their world rotations relative to rest (F, J, 3, 3)."""
    F, J = len(frames), len(names)
    heads, tails, rots = np.empty((F, J, 3)), np.empty((F, J, 3)), np.empty((F, J, 3, 3))
    keep = scene.frame_current
    index = [obj.pose.bones.find(n) for n in names]
    rest_inv = np.array([np.array(obj.data.bones[n].matrix_local.to_3x3()).T for n in names])
    nb = len(obj.pose.bones)
    buf3, buf16 = np.empty(nb * 3, dtype=np.float32), np.empty(nb * 16, dtype=np.float32)
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        M = np.array(ev.matrix_world)
        for attr, out in (("head", heads), ("tail", tails)):
            ev.pose.bones.foreach_get(attr, buf3)
            out[k] = buf3.reshape(nb, 3)[index].astype(np.float64) @ M[:3, :3].T + M[:3, 3]
        ev.pose.bones.foreach_get("matrix", buf16)  # column-major 4x4 per bone
        posed = np.swapaxes(buf16.reshape(nb, 4, 4)[index, :3, :3], -1, -2).astype(np.float64)
        rots[k] = _rotation_part(M[:3, :3]) @ posed @ rest_inv
    scene.frame_set(keep)
    return heads, tails, rots


def _rotation_part(m):
    """The rotation of a rotation-and-uniform-scale matrix."""
    return m / np.cbrt(np.linalg.det(m))


def _twist_axis(*directions):
    """The character axis farthest from being parallel to any of ``directions`` (unit vectors)."""
    return max(CHARACTER_AXES, key=lambda a: min(np.linalg.norm(np.cross(a, d)) for d in directions))


def rest_directions(source, target, bmap):
    """{SMPL joint: (its direction on the SMPL rig's rest (armature axes), the mapped bone's on the
    target's rest (target armature axes), the SMPL child joint it points at or None for the tail)}."""
    names, parents, _ = rigmod.smpl_skeleton()
    sb, tb = source.data.bones, target.data.bones
    out = {}
    for j, jn in enumerate(names):
        t = bmap.get(jn)
        if t is None:
            continue
        c = rigmod.main_child(names, parents, j)
        if c is not None and names[c] in bmap and (tb[bmap[names[c]]].head_local - tb[t].head_local).length > 1e-6:
            out[jn] = (np.array(sb[names[c]].head_local - sb[jn].head_local),
                       np.array(tb[bmap[names[c]]].head_local - tb[t].head_local), c)
        else:
            out[jn] = (np.array(sb[jn].tail_local - sb[jn].head_local), np.array(tb[t].tail_local - tb[t].head_local), None)
    return out


def twist_axes(source, target, bmap):
    """{SMPL joint: the character axis used as its twist reference} (see the module docstring)."""
    Mt = np.array(target.matrix_world)[:3, :3]
    return {jn: _twist_axis(_normalize(d_src), _normalize(Mt @ d_tgt))
            for jn, (d_src, d_tgt, _) in rest_directions(source, target, bmap).items()}


def _nearest_mapped_ancestor(bone, mapped):
    p = bone.parent
    while p is not None and p.name not in mapped:
        p = p.parent
    return p.name if p is not None else None


def retarget_to_rig(source, target, bone_map="auto", name=None, scene=None, twist=False):
    """Bakes the action playing on the SMPL rig ``source`` onto the armature ``target`` as a new
    Action (assigned to it).  Returns (action, info), info = {"mapped": SMPL joints used, "missing":
    bone-map entries the target lacks, "scale": the root path scale}."""
    vmdm = runtime.get_vmdm()
    scene = scene or bpy.context.scene
    if not rigmod.is_smpl_rig(source):
        raise ValueError(f"'{getattr(source, 'name', source)}' is not an SMPL armature (the retarget source)")
    if target is None or target.type != "ARMATURE":
        raise ValueError("the retarget target must be an armature")
    if target == source:
        raise ValueError("source and target are the same armature")
    src_action = source.animation_data.action if source.animation_data else None
    if src_action is None:
        raise ValueError(f"'{source.name}' has no action to retarget (generate or import a motion first)")
    names, parents, _ = rigmod.smpl_skeleton()
    bmap, missing = resolve_bone_map(target, bone_map)
    if "pelvis" not in bmap:
        raise ValueError(f"bone map: '{target.name}' has no bone for the pelvis (missing: {', '.join(missing)})")

    f0, f1 = (int(round(x)) for x in src_action.frame_range)
    frames = np.arange(f0, f1 + 1)
    P, T, G = sample_world_joints(source, frames, names, scene)
    Mt = np.array(target.matrix_world)
    Ms = np.array(source.matrix_world)
    to_arm = np.linalg.inv(_rotation_part(Mt[:3, :3]))  # world directions -> target armature space
    P_arm = P @ to_arm.T
    T_arm = T @ to_arm.T
    G_arm = to_arm @ G  # SMPL bones' rotations from rest, as seen in the target's axes
    idx = {n: j for j, n in enumerate(names)}
    tb = target.data.bones
    H = {b.name: np.array(b.head_local) for b in tb}
    mapped = set(bmap.values())

    F = len(frames)
    rest_dirs = rest_directions(source, target, bmap)
    axes = twist_axes(source, target, bmap)
    W = {}  # target bone -> (F, 3, 3) world (armature-space) rotation relative to its rest
    quats = {}
    for j, jn in enumerate(names):
        t = bmap.get(jn)
        if t is None:
            continue
        pa = _nearest_mapped_ancestor(tb[t], mapped)
        W_pa = W[pa] if pa else np.broadcast_to(np.eye(3), (F, 3, 3))
        _, d_rest, c = rest_dirs[jn]
        d_src = (P_arm[:, c] if c is not None else T_arm[:, j]) - P_arm[:, j]
        side = SIDE_PAIRS.get(jn)
        if side and all(s in bmap for s in side):
            l, r = side
            s_src = P_arm[:, idx[l]] - P_arm[:, idx[r]]
            s_rest = H[bmap[l]] - H[bmap[r]]
            W_t = frame_from(d_src, s_src) @ frame_from(d_rest, s_rest).T
        elif twist:
            # Both rigs' rest poses face the same way, so a character axis is a shared reference:
            # in SMPL's armature axes for the source, in world axes for the target.
            r_src = G_arm[:, j] @ axes[jn]  # G maps SMPL armature rest vectors to posed world ones
            r_rest = to_arm @ axes[jn]
            W_t = frame_from(d_src, r_src) @ frame_from(d_rest, r_rest).T
        else:
            inherited = _normalize(np.einsum("fab,b->fa", W_pa, d_rest))
            W_t = rotation_between(inherited, _normalize(d_src)) @ W_pa
        W[t] = W_t
        B = np.array(tb[t].matrix_local.to_3x3())
        local = np.swapaxes(W_pa, -1, -2) @ W_t  # relative to the parent, armature axes
        quats[t] = B.T @ local @ B
    for t in quats:
        quats[t] = vmdm.quaternion_continuity(vmdm.matrix_to_quaternion(quats[t]), time_dim=0)

    # Root path: SMPL's pelvis, scaled by hip height, from the target's origin and rest floor.
    src_rest = {n: Ms[:3, :3] @ np.array(source.data.bones[n].head_local) + Ms[:3, 3] for n in names}
    tgt_rest = {n: Mt[:3, :3] @ H[t] + Mt[:3, 3] for n, t in bmap.items()}
    feet = [n for n in FOOT_JOINTS if n in bmap]
    if feet:
        tgt_floor = min(tgt_rest[n][2] for n in feet)
        src_height = src_rest["pelvis"][2] - min(src_rest[n][2] for n in FOOT_JOINTS)
        scale = (tgt_rest["pelvis"][2] - tgt_floor) / src_height
    else:
        tgt_floor, scale = Mt[2, 3], 1.0  # no feet to measure: same heights above the origins
    desired = np.empty((F, 3))
    desired[:, :2] = Mt[:2, 3] + scale * (P[:, 0, :2] - Ms[:2, 3])
    desired[:, 2] = tgt_floor + scale * (P[:, 0, 2] - Ms[2, 3])
    desired_arm = (desired - Mt[:3, 3]) @ np.linalg.inv(Mt[:3, :3]).T
    root = bmap["pelvis"]
    loc = (desired_arm - H[root]) @ np.array(tb[root].matrix_local.to_3x3())

    # Unmapped bones above and between mapped ones stay at rest, as assumed above.
    for t in mapped:
        p = tb[t].parent
        while p is not None:
            if p.name not in mapped:
                target.pose.bones[p.name].matrix_basis = Matrix.Identity(4)
            p = p.parent
    bakemod.keep_previous_action(target)
    action = bpy.data.actions.new(name or f"{src_action.name}_{target.name}"[:60])
    action.use_fake_user = True
    bakemod.key_bones(target, action, quats, (root, loc), frames.astype(np.float64))
    action["vmdm_retarget_source"] = src_action.name
    return action, {"mapped": sorted(bmap), "missing": missing, "scale": float(scale)}
