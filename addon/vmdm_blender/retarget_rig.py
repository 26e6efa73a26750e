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

A bone map names, per SMPL joint, the bone that *shows* the joint's segment ("bones": its rest head
is the joint), and optionally other bones that are keyed to move it ("controls"): a control rig such
as Rigify's generated rig is keyed on its FK controls (``torso``, ``thigh_fk.L`` ...) while its
``ORG-`` bones give the rest geometry.  Each control takes the world rotation (from rest) of its
joint; its local pose is solved against its parent *as Blender evaluates it* (constraints, hinges,
follow switches), refined pass by pass down the hierarchy until nothing changes, so plain rigs need
one pass and control rigs a few.  A map can also set switches ("properties", e.g. Rigify's
``IK_FK`` = 1 for FK), which are set and keyed with the action.

Unmapped bones between mapped ones are set to their rest pose (they are not keyed).  The root
(what pelvis maps to, or the map's "root" control) also follows SMPL's pelvis path (with Plant Feet,
corrected by the feet as below), scaled by the
ratio of the rigs' leg lengths (hip joints' heights above the feet) and placed relative to the
target object's origin, its pelvis at its own rest height when SMPL's is at its rest height.

Feet (``plant_feet=True``, the default): leg proportions differ, so the feet of a rig that follows
SMPL's directions slide where SMPL's stood.  The contacts are found on the SMPL source with the
project's one detector (``vmdm.foot_contacts``: low and vertically still).  First the root follows
the feet (root_following_feet): it moves so that the foot that is down stays still with the legs
posed exactly as SMPL's, which plants single support without bending a joint.  What is left
(double support, heights) is closed by the legs: during each contact the
touching point (toe, else ankle) is held still, where it changes the foot least, and a two-bone IK
per leg (analytic, the knee kept in its plane) moves hip and knee to reach it, faded in and out over
a few frames; between contacts a
foot that would pass lower over the floor than SMPL's is lifted to SMPL's clearance.  The foot keeps
its world rotation.
"""
import json
import os

import bpy
import numpy as np
from mathutils import Matrix

from . import bake as bakemod, compat, rig as rigmod, runtime

# Branching SMPL joints: (left, right) children whose heads give the side-to-side direction.
SIDE_PAIRS = {"pelvis": ("left_hip", "right_hip"), "spine3": ("left_collar", "right_collar")}
FOOT_JOINTS = ("left_ankle", "right_ankle", "left_foot", "right_foot")  # vmdm.foot_contacts order
LEGS = (("left_hip", "left_knee", "left_ankle", "left_foot"), ("right_hip", "right_knee", "right_ankle", "right_foot"))
# Character axes in Blender (facing -Y, left = +X, up = +Z): the twist references.
CHARACTER_AXES = (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
PRESET_FOLDER = "vmdm_bone_maps"  # user presets: <user scripts>/presets/vmdm_bone_maps/*.json
MAX_PASSES = 16  # evaluated refinement passes (a control rig's hierarchy depth, plus one to verify)
PLANT_BLEND_FRAMES = 6
ROOT_FOLLOW_SIGMA = 2.0  # frames: the root's offset smoothed where contacts begin and end


# --- bone maps ---------------------------------------------------------------------------------

def user_preset_dir(create=False):
    """The folder of the user's bone-map presets (Save Bone Map writes there)."""
    return bpy.utils.user_resource("SCRIPTS", path=os.path.join("presets", PRESET_FOLDER), create=create)


def bone_map_presets():
    """{preset name: file} of the bone maps shipped in bone_maps/ and the user's own (a user preset
    of the same name wins)."""
    out = {}
    for folder in (runtime.BONE_MAP_DIR, user_preset_dir()):
        if folder and os.path.isdir(folder):
            out.update({os.path.splitext(f)[0]: os.path.join(folder, f)
                        for f in sorted(os.listdir(folder)) if f.endswith(".json")})
    return out


def _read_map(path):
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    bones = data.get("bones", data) if isinstance(data, dict) else None
    if not isinstance(bones, dict) or not all(isinstance(v, str) for v in bones.values()):
        raise ValueError(f"{path}: a bone map is {{\"bones\": {{\"smpl_joint\": \"target bone\"}}}}")
    return data if "bones" in data else {"bones": bones}


def _match_name(wanted, target_names):
    """Exact name, else the same name after a namespace prefix ('mixamorig:Hips' ~ 'Hips')."""
    if wanted in target_names:
        return wanted
    for n in target_names:
        if n.rsplit(":", 1)[-1] == wanted:
            return n
    return None


def _resolve(target, data, origin):
    """A map's data (the preset dict) against ``target``'s bones -> the resolved rig map."""
    names = set(rigmod.smpl_skeleton()[0])
    wanted = dict(data.get("bones", {}))
    unknown = [k for k in wanted if k not in names]
    controls_in = dict(data.get("controls", {}))
    unknown += [k for k in controls_in if k not in names]
    if unknown:
        raise ValueError(f"bone map {origin}: not SMPL joints: {', '.join(unknown)}")
    target_names = list(target.data.bones.keys())
    bones, missing = {}, []
    for smpl, tname in wanted.items():
        actual = _match_name(tname, target_names)
        if actual is None:
            missing.append(tname)
        else:
            bones[smpl] = actual
    controls = {}  # control bone -> SMPL joint
    for smpl, cs in controls_in.items():
        for c in [cs] if isinstance(cs, str) else cs:
            actual = _match_name(c, target_names)
            if actual is None:
                missing.append(c)
            elif smpl in bones:
                controls[actual] = smpl
    if "controls" not in data:
        controls = {b: j for j, b in bones.items()}
    root = data.get("root")
    if root is not None:
        root = _match_name(root, target_names)
        if root is None:
            missing.append(data["root"])
    if root is None:
        root = next((c for c, j in controls.items() if j == "pelvis"), None)
    properties = []
    for bone, props in dict(data.get("properties", {})).items():
        actual = _match_name(bone, target_names)
        if actual is None:
            missing.append(bone)
        else:
            properties += [(actual, k, v) for k, v in props.items()]
    return {"bones": bones, "controls": controls, "root": root, "properties": properties, "missing": missing,
            "origin": origin}


def resolve_rig_map(target, bone_map="auto"):
    """bone_map: 'auto', a preset name, a .json path or a dict (a preset's content, or {smpl joint:
    target bone}).  Returns the rig map: {"bones": {smpl joint: bone showing it}, "controls":
    {keyed bone: smpl joint}, "root": the bone keyed with the location, "properties": [(bone, name,
    value)] to set, "missing": map entries the target lacks, "origin": preset name or 'auto map',
    "auto": the automatic map's report when it was used}.
    'auto' takes the preset that fits best if it maps 20 or more joints, else the automatic map
    (bone_automap.py) of bone names and chain topology."""
    if isinstance(bone_map, dict):
        data = bone_map if "bones" in bone_map else {"bones": bone_map}
        return _resolve(target, data, "(given)")
    if bone_map in (None, "", "auto", "AUTO"):
        from . import bone_automap

        fits = [(_resolve(target, _read_map(p), n), n) for n, p in bone_map_presets().items()]
        best = max(fits, key=lambda r: (len(r[0]["bones"]) - len(r[0]["missing"]), len(r[0]["bones"])), default=None)
        if best is not None and len(best[0]["bones"]) >= 20 and not best[0]["missing"]:
            return best[0]
        report = bone_automap.auto_bone_map(target)
        if len(report["bones"]) >= 12 and "pelvis" in report["bones"]:
            out = _resolve(target, {"bones": report["bones"]}, "auto map")
            out["auto"] = report
            return out
        raise ValueError(f"'{target.name}': no bone-map preset fits ({', '.join(bone_map_presets())}) and the "
                         f"automatic map found only {len(report['bones'])} of 24 joints (not found: "
                         f"{', '.join(report['unmatched_joints'])}); pick a preset or give a .json file")
    path = bone_map_presets().get(bone_map, bone_map)
    if not os.path.isfile(path):
        raise ValueError(f"unknown bone map '{bone_map}' (presets: {', '.join(bone_map_presets())}, or a .json file)")
    return _resolve(target, _read_map(path), os.path.splitext(os.path.basename(path))[0])


def resolve_bone_map(target, bone_map):
    """({smpl joint: the target bone showing it}, [entries not found in the target])."""
    m = resolve_rig_map(target, bone_map)
    return m["bones"], m["missing"]


def save_bone_map(bones, name, description=""):
    """Writes {smpl joint: bone} as the user preset ``name`` (user_preset_dir()); returns the path."""
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name.strip()) or "my_rig"
    path = os.path.join(user_preset_dir(create=True), safe + ".json")
    with open(path, "w", encoding="utf-8") as f:
        json.dump({"name": name, "description": description or "Saved from the automatic bone map",
                   "bones": dict(bones)}, f, indent=2)
    return path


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


def _orthonormal(m):
    """The nearest rotations (..., 3, 3) of matrices that are rotations times a scale."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


# --- the retarget ------------------------------------------------------------------------------

def _evaluate(obj, frames, scene):
    """As Blender evaluates ``obj`` at ``frames``: every pose bone's armature-space matrix
    (F, B, 4, 4) and the object's world matrix at the first frame (4, 4)."""
    nb = len(obj.pose.bones)
    out = np.empty((len(frames), nb, 4, 4))
    buf16 = np.empty(nb * 16, dtype=np.float32)
    keep = scene.frame_current
    M = None
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        ev.pose.bones.foreach_get("matrix", buf16)  # column-major 4x4 per bone
        out[k] = np.swapaxes(buf16.reshape(nb, 4, 4), -1, -2)
        if M is None:
            M = np.array(ev.matrix_world)
    scene.frame_set(keep)
    return out, M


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


def mapped_parent(joint, bmap):
    """The nearest SMPL ancestor of ``joint`` that ``bmap`` maps, or None."""
    names, parents, _ = rigmod.smpl_skeleton()
    p = parents[names.index(joint)]
    while p >= 0 and names[p] not in bmap:
        p = parents[p]
    return names[p] if p >= 0 else None


def _nearest_ancestor(bone, among):
    p = bone.parent
    while p is not None and p.name not in among:
        p = p.parent
    return p.name if p is not None else None


def joint_positions(W, bmap, heads, root_path):
    """{SMPL joint: (F, 3)} target joint positions (armature space) that the world rotations ``W``
    {joint: (F, 3, 3) from rest} give, the pelvis on ``root_path``: the heads ``heads`` {bone: (3,)}
    of the mapped bones moved rigidly with their mapped parent joint."""
    names = rigmod.smpl_skeleton()[0]
    X = {}
    for jn in names:
        if jn not in bmap:
            continue
        pa = mapped_parent(jn, bmap)
        if pa is None:
            X[jn] = root_path
        else:
            X[jn] = X[pa] + np.einsum("fab,b->fa", W[pa], heads[bmap[jn]] - heads[bmap[pa]])
    return X


def _contact_runs(flags, min_frames=2):
    """[(first, last)] frame ranges where ``flags`` (F,) holds for at least ``min_frames`` frames."""
    runs, start = [], None
    for t, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = t
        elif not f and start is not None:
            if t - start >= min_frames:
                runs.append((start, t - 1))
            start = None
    return runs


def _pin_offsets(ankle, toe, ankle_contact, toe_contact, blend):
    """(F, 3) offsets that hold the touching point of one foot (``ankle``, ``toe``: (F, 3)) still
    during each contact: the toe where it touches (else the ankle), held at the place that changes
    the foot least over the contact (a switch from heel to toe keeps the offset continuous), faded
    out over ``blend`` frames either side; and the (F,) weights."""
    F = len(ankle)
    delta, weight = np.zeros((F, 3)), np.zeros(F)
    points = {"toe": toe, "ankle": ankle}
    for s, e in _contact_runs(ankle_contact | toe_contact):
        which = "toe" if toe_contact[s] else "ankle"
        pin = points[which][s].copy()
        for t in range(s, e + 1):
            now = "toe" if toe_contact[t] else "ankle"
            if now != which:  # heel -> toe (or back): keep the foot where the last frame put it
                pin = points[now][t] + delta[t - 1]
                which = now
            delta[t] = pin - points[which][t]
            weight[t] = 1.0
        delta[s:e + 1] -= delta[s:e + 1].mean(axis=0)  # held at the run's mean place: the least change
        for k in range(1, blend + 1):
            x = k / (blend + 1.0)
            w = 1.0 - x * x * (3.0 - 2.0 * x)  # smoothstep: the foot leaves (and lands) slowly
            for t, ref in ((s - k, s), (e + k, e)):
                if 0 <= t < F and weight[t] < w:
                    delta[t], weight[t] = w * delta[ref], w
    return delta, weight


def two_bone_ik(hip, knee, ankle, goal, l1, l2, side):
    """Analytic two-bone IK over frames: new knee positions (F, 3) and the reached ankle (F, 3) for
    a leg from ``hip`` through ``knee`` to ``ankle`` (each (F, 3); bone lengths l1, l2) reaching for
    ``goal``, the knee kept in the plane of hip, knee and goal (``side`` (F, 3), the left-to-right
    hip line, picks the plane when the leg is straight)."""
    v = goal - hip
    dist = np.linalg.norm(v, axis=-1)
    u = _normalize(v)
    d = np.clip(dist, abs(l1 - l2) + 1e-6, (l1 + l2) * (1.0 - 1e-6))
    pole = (knee - hip) - np.sum((knee - hip) * u, -1, keepdims=True) * u
    weak = np.linalg.norm(pole, axis=-1) < 1e-6 * l1
    if weak.any():
        pole[weak] = np.cross(u[weak], side[weak])
    pole = _normalize(pole)
    cos_a = np.clip((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d), -1.0, 1.0)
    new_knee = hip + l1 * (cos_a[:, None] * u + np.sqrt(1.0 - cos_a * cos_a)[:, None] * pole)
    return new_knee, hip + d[:, None] * u


def _touching_point_steps(ankle, toe, toe_contact):
    """(F, 3) per-frame steps of the point that touches the floor (the toe where it touches, else the
    ankle; row 0 is zero), each from the same point on both frames so a heel-to-toe switch is no step."""
    steps = np.zeros_like(ankle)
    on_toe = toe_contact[1:]
    steps[1:] = np.where(on_toe[:, None], toe[1:] - toe[:-1], ankle[1:] - ankle[:-1])
    return steps


def _gaussian_smooth(x, sigma):
    """x (F, ...) filtered along frames by a Gaussian of ``sigma`` frames, edges held."""
    r = int(3 * sigma + 0.5)
    if r == 0 or len(x) < 2:
        return x
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    padded = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    return sum(w * padded[i:i + len(x)] for i, w in enumerate(k))


def root_following_feet(X, contacts, M, cyclic=False, sigma=ROOT_FOLLOW_SIGMA, blend=PLANT_BLEND_FRAMES):
    """(F, 3) armature-space offsets of the root path that keep the feet in contact still with the
    legs as SMPL's directions pose them.  Horizontally, on each frame a foot is down the root moves
    back by the step its touching point would make (two feet down: their mean step) and keeps its
    offset while both are in the air, so the character travels by its own legs' strides rather than
    SMPL's scaled path (``cyclic``: the loop still closes).  Vertically it takes the height that
    holds the touching point at its pin (two feet: their mean), not accumulated.  Smoothed over
    ``sigma`` frames (no jolt where a contact starts).  What one root cannot do for two feet (double
    support on legs of other proportions), the smoothing's remainder and the swing foot's clearance
    are left to the leg IK (plant_feet).  Zero without both legs' ankles."""
    F = len(contacts)
    if not all(LEGS[k][2] in X for k in (0, 1)):
        return np.zeros((F, 3))
    M3 = M[:3, :3]
    total, down = np.zeros((F, 3)), np.zeros(F)
    height, weights = np.zeros(F), np.zeros(F)
    for k, (_, _, ankle, toe) in enumerate(LEGS):
        has_toe = toe in X
        toe_contact = contacts[:, 2 + k] if has_toe else np.zeros(F, bool)
        delta, w = _pin_offsets(X[ankle], X[toe] if has_toe else X[ankle], contacts[:, k], toe_contact, blend)
        height += w * (delta @ M3.T)[:, 2]
        weights += w
        touching = (contacts[:, k] | toe_contact).astype(float)
        touching[1:] *= touching[:-1]  # a step counts when the foot is down on both of its frames
        touching[0] = 0.0
        steps = _touching_point_steps(X[ankle], X[toe] if has_toe else X[ankle], toe_contact) @ M3.T  # world
        total += touching[:, None] * steps
        down += touching
    world = -np.cumsum(total / np.maximum(1.0, down)[:, None], axis=0)
    if cyclic and F > 1:  # a loop's last frame must come back to its first: the strides' excess spread evenly
        world -= np.linspace(0.0, 1.0, F)[:, None] * world[-1]
    world[:, 2] = height / np.maximum(1.0, weights)  # not accumulated: the floor stays where it is
    world = _gaussian_smooth(world, sigma)
    return world @ np.linalg.inv(M3).T


def plant_feet(W, X, bmap, heads, contacts, M, source_feet, scale, blend=PLANT_BLEND_FRAMES):
    """Plants the target's feet where the source's are in contact (see the module docstring): the
    touching point is held still however the legs' proportions differ; between contacts a foot that
    would pass lower over the floor than SMPL's toe (times the scale) is lifted to that clearance
    (a foot skimming the floor is a contact that slides).  Changes the world rotations ``W`` of the hips and knees
    in place.  contacts (F, 4) bool and source_feet (F, 4, 3) world positions of SMPL's feet, both
    in FOOT_JOINTS order; M (4, 4) the target's world matrix.  Returns {hip joint: frames changed}."""
    done = {}
    side = None
    if "left_hip" in X and "right_hip" in X:
        side = _normalize(X["left_hip"] - X["right_hip"])
    M3 = M[:3, :3]
    up_arm = np.linalg.inv(M3) @ np.array([0.0, 0.0, 1.0])  # a world metre up, in armature units
    to_world_z = lambda x: x @ M3[2] + M[2, 3]  # noqa: E731
    for k, (hip, knee, ankle, toe) in enumerate(LEGS):
        if not all(j in bmap for j in (hip, knee, ankle)) or mapped_parent(knee, bmap) != hip \
                or mapped_parent(ankle, bmap) != knee:
            continue
        toe_pos = X[toe] if toe in X else X[ankle]
        toe_contact = contacts[:, 2 + k] if toe in X else np.zeros(len(contacts), bool)
        delta, weight = _pin_offsets(X[ankle], toe_pos, contacts[:, k], toe_contact, blend)
        if toe in X:
            src_h = source_feet[:, 2 + k, 2] - source_feet[:, 2 + k, 2].min()
            tgt_z = to_world_z(toe_pos)
            lift = np.maximum(0.0, scale * src_h - (tgt_z - tgt_z.min()))
            delta += ((1.0 - weight) * lift)[:, None] * up_arm
            weight = np.maximum(weight, (lift > 1e-6).astype(float))
        f = weight > 0
        if not f.any():
            done[hip] = 0
            continue
        l1 = float(np.linalg.norm(heads[bmap[knee]] - heads[bmap[hip]]))
        l2 = float(np.linalg.norm(heads[bmap[ankle]] - heads[bmap[knee]]))
        s = side[f] if side is not None else np.tile([1.0, 0.0, 0.0], (f.sum(), 1))
        new_knee, reached = two_bone_ik(X[hip][f], X[knee][f], X[ankle][f], X[ankle][f] + delta[f], l1, l2, s)
        W[hip][f] = rotation_between(_normalize(X[knee][f] - X[hip][f]), _normalize(new_knee - X[hip][f])) @ W[hip][f]
        W[knee][f] = rotation_between(_normalize(X[ankle][f] - X[knee][f]), _normalize(reached - new_knee)) @ W[knee][f]
        done[hip] = int(f.sum())
    return done


def _solve_locals(W_control, parent_pose, rest, parent_rest):
    """Local pose rotations (F, 3, 3) of a control whose armature-space rotation must become
    W_control @ rest, under a parent posed at ``parent_pose`` (F, 3, 3; None: no parent)."""
    if parent_pose is None:
        return rest.T @ W_control @ rest
    return rest.T @ parent_rest @ np.swapaxes(parent_pose, -1, -2) @ W_control @ rest


def retarget_to_rig(source, target, bone_map="auto", name=None, scene=None, twist=False, plant_feet_on=True):
    """Bakes the action playing on the SMPL rig ``source`` onto the armature ``target`` as a new
    Action (assigned to it).  Returns (action, info), info = {"mapped": SMPL joints used, "missing":
    bone-map entries the target lacks, "scale": the root path scale, "map": the map's origin,
    "controls": the keyed bones, "planted": {hip joint: frames the leg IK changed}, "passes":
    evaluated refinement passes, "auto": the automatic map's report (when it was used)}."""
    vmdm = runtime.get_vmdm()
    from vmdm import axes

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
    rmap = resolve_rig_map(target, bone_map)
    bmap, missing, controls = rmap["bones"], rmap["missing"], rmap["controls"]
    if "pelvis" not in bmap:
        raise ValueError(f"bone map: '{target.name}' has no bone for the pelvis (missing: {', '.join(missing)})")
    if rmap["root"] is None:
        raise ValueError(f"bone map: '{target.name}': no control carries the pelvis (its root)")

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

    F = len(frames)
    rest_dirs = rest_directions(source, target, bmap)
    axes_ = twist_axes(source, target, bmap)
    W = {}  # SMPL joint -> (F, 3, 3) world (target armature-space) rotation of its segment from rest
    for j, jn in enumerate(names):
        t = bmap.get(jn)
        if t is None:
            continue
        pa = mapped_parent(jn, bmap)
        W_pa = W[pa] if pa else np.broadcast_to(np.eye(3), (F, 3, 3))
        _, d_rest, c = rest_dirs[jn]
        d_src = (P_arm[:, c] if c is not None else T_arm[:, j]) - P_arm[:, j]
        side = SIDE_PAIRS.get(jn)
        if side and all(s in bmap for s in side):
            l, r = side
            s_src = P_arm[:, idx[l]] - P_arm[:, idx[r]]
            s_rest = H[bmap[l]] - H[bmap[r]]
            W[jn] = frame_from(d_src, s_src) @ frame_from(d_rest, s_rest).T
        elif twist:
            # Both rigs' rest poses face the same way, so a character axis is a shared reference:
            # in SMPL's armature axes for the source, in world axes for the target.
            r_src = G_arm[:, j] @ axes_[jn]  # G maps SMPL armature rest vectors to posed world ones
            r_rest = to_arm @ axes_[jn]
            W[jn] = frame_from(d_src, r_src) @ frame_from(d_rest, r_rest).T
        else:
            inherited = _normalize(np.einsum("fab,b->fa", W_pa, d_rest))
            W[jn] = rotation_between(inherited, _normalize(d_src)) @ W_pa

    # Root path: SMPL's pelvis path scaled by the legs' lengths (the hip joints' heights above the
    # feet, else the pelvis's), horizontally from the target's origin, vertically from its rest height.
    src_rest = {n: Ms[:3, :3] @ np.array(source.data.bones[n].head_local) + Ms[:3, 3] for n in names}
    tgt_rest = {n: Mt[:3, :3] @ H[t] + Mt[:3, 3] for n, t in bmap.items()}
    feet = [n for n in FOOT_JOINTS if n in bmap]
    if feet:
        tgt_floor = min(tgt_rest[n][2] for n in feet)
        src_floor = min(src_rest[n][2] for n in FOOT_JOINTS)
        hips = [n for n in ("left_hip", "right_hip") if n in bmap] or ["pelvis"]
        scale = (np.mean([tgt_rest[n][2] for n in hips]) - tgt_floor) / (np.mean([src_rest[n][2] for n in hips]) - src_floor)
        rest_z = tgt_rest["pelvis"][2] - scale * (src_rest["pelvis"][2] - src_floor)  # SMPL's floor: its origin
    else:
        scale, rest_z = 1.0, Mt[2, 3]  # no feet to measure: same heights above the origins
    contacts = None
    if F >= 2:
        fps = scene.render.fps / scene.render.fps_base
        contacts = np.asarray(vmdm.foot_contacts(axes.points_from_blender(P), fps), dtype=bool)
    desired = np.empty((F, 3))
    desired[:, :2] = Mt[:2, 3] + scale * (P[:, 0, :2] - Ms[:2, 3])
    desired[:, 2] = rest_z + scale * (P[:, 0, 2] - Ms[2, 3])
    desired_arm = (desired - Mt[:3, 3]) @ np.linalg.inv(Mt[:3, :3]).T  # the pelvis joint's path

    planted, root_shift = {}, 0.0
    if plant_feet_on and contacts is not None:
        offsets = root_following_feet(joint_positions(W, bmap, H, desired_arm), contacts, Mt,
                                      cyclic=bool(src_action.get("vmdm_loop")))
        desired_arm = desired_arm + offsets
        root_shift = float(np.linalg.norm(offsets @ Mt[:3, :3].T, axis=-1).max())
        X = joint_positions(W, bmap, H, desired_arm)
        planted = plant_feet(W, X, bmap, H, contacts, Mt, P[:, [idx[n] for n in FOOT_JOINTS]], scale)

    # Controls, parents first; first as a plain hierarchy (unmapped bones between them at rest).
    order = [b.name for b in tb if b.name in controls]  # Blender lists parents before children
    Wc = {c: W[controls[c]] for c in order}
    B = {c: np.array(tb[c].matrix_local.to_3x3()) for c in order}
    quats = {}
    for c in order:
        pa = _nearest_ancestor(tb[c], Wc)
        W_pa = Wc[pa] if pa else np.broadcast_to(np.eye(3), (F, 3, 3))
        quats[c] = B[c].T @ np.swapaxes(W_pa, -1, -2) @ Wc[c] @ B[c]
    root = rmap["root"]
    B_root = np.array(tb[root].matrix_local.to_3x3())
    loc = (desired_arm - H[bmap["pelvis"]]) @ B_root  # exact when the root shows the pelvis, has no parent
    mapped = set(controls)
    for t in mapped | {root}:  # unmapped bones above and between mapped ones stay at rest
        p = tb[t].parent
        while p is not None:
            if p.name not in mapped and p.name != root:
                target.pose.bones[p.name].matrix_basis = Matrix.Identity(4)
            p = p.parent
    for bone, prop, value in rmap["properties"]:
        target.pose.bones[bone][prop] = value

    bakemod.keep_previous_action(target)
    action = bpy.data.actions.new(name or f"{src_action.name}_{target.name}"[:60])
    action.use_fake_user = True
    fr = frames.astype(np.float64)
    as_quats = {c: vmdm.quaternion_continuity(vmdm.matrix_to_quaternion(q), time_dim=0) for c, q in quats.items()}
    bakemod.key_bones(target, action, as_quats, (root, loc), fr)
    channels = compat.fcurves_for(action, target)
    for bone, prop, value in rmap["properties"]:
        path = target.pose.bones[bone].path_from_id(f'["{prop}"]')
        bakemod.write_keys(compat.new_fcurve(channels, path, 0, bone), fr[:1], np.array([float(value)]))

    passes = _refine(target, channels, order, Wc, quats, root, loc, bmap["pelvis"], desired_arm, frames, scene)
    action["vmdm_retarget_source"] = src_action.name
    info = {"mapped": sorted(bmap), "missing": missing, "scale": float(scale), "map": rmap["origin"],
            "controls": order, "planted": planted, "passes": passes, "root_shift": root_shift}
    if "auto" in rmap:
        info["auto"] = rmap["auto"]
    return action, info


def _refine(target, channels, order, Wc, quats, root, loc, pelvis_bone, desired_arm, frames, scene):
    """Evaluated refinement (module docstring): re-solves every control's local rotation against
    its parent as Blender poses it, and the root's location so that the pelvis bone's head follows
    ``desired_arm``, rewriting the keys, until a pass changes nothing.  Returns the passes run."""
    vmdm = runtime.get_vmdm()
    tb = target.data.bones
    pidx = {b.name: i for i, b in enumerate(target.pose.bones)}
    rest = {n: np.array(tb[n].matrix_local.to_3x3()) for n in order}
    parent = {n: tb[n].parent.name if tb[n].parent else None for n in order}
    prest = {n: np.array(tb[p].matrix_local.to_3x3()) for n, p in parent.items() if p}
    size = max(np.linalg.norm(np.array(tb[pelvis_bone].head_local)), 1e-3)
    curves = {}
    for n in order:
        path = target.pose.bones[n].path_from_id("rotation_quaternion")
        curves[n] = [channels.fcurves.find(path, index=i) for i in range(4)]
    loc_path = target.pose.bones[root].path_from_id("location")
    loc_curves = [channels.fcurves.find(loc_path, index=i) for i in range(3)]

    def write(fcs, values):
        for i, fc in enumerate(fcs):
            co = np.empty((len(frames), 2), dtype=np.float32)
            co[:, 0], co[:, 1] = frames, values[:, i]
            fc.keyframe_points.foreach_set("co", co.ravel())
            fc.update()

    for k in range(1, MAX_PASSES + 1):
        pose, _ = _evaluate(target, frames, scene)
        changed = 0.0
        for n in order:
            p = parent[n]
            pp = _orthonormal(pose[:, pidx[p], :3, :3]) if p else None
            q = _solve_locals(Wc[n], pp, rest[n], prest.get(n))
            changed = max(changed, float(np.abs(q - quats[n]).max()))
            quats[n] = q
        # The root's location: move the pelvis bone's head by what it misses, through the root's
        # parent and rest (pose = parent ... rest @ T(loc) @ R(basis)).
        head = pose[:, pidx[pelvis_bone], :3, 3]
        miss = desired_arm - head
        R_root = pose[:, pidx[root], :3, :3]
        Rb = vmdm.quaternion_to_matrix(np.stack([fc_values(fc, frames) for fc in curves[root]], -1)) \
            if root in curves else np.broadcast_to(np.eye(3), (len(frames), 3, 3))
        P_eff = R_root @ np.swapaxes(Rb, -1, -2)
        loc = loc + np.einsum("fab,fb->fa", np.linalg.inv(P_eff), miss)
        changed_loc = float(np.abs(miss).max()) / size
        if changed < 1e-5 and changed_loc < 1e-5:
            return k
        for n in order:
            write(curves[n], vmdm.quaternion_continuity(vmdm.matrix_to_quaternion(np.ascontiguousarray(quats[n])),
                                                        time_dim=0))
        write(loc_curves, loc)
    return MAX_PASSES


def fc_values(fc, frames):
    """An F-curve's values at ``frames`` (its keys, one per frame, as written here)."""
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float64)
    fc.keyframe_points.foreach_get("co", co)
    return co[1::2][: len(frames)]
