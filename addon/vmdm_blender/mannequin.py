"""A mannequin body for the SMPL rig, made here from the rig's own rest bones (no mesh asset: the
SMPL body mesh may not be redistributed).

One rigid part per bone, built with bmesh in the rig's armature space: tapered capsules (round, or
elliptic for the torso, palms and fingers) for the limbs and spine, ellipsoids for the hips and
the head (with a nose, so facing reads at a glance), and flat-soled blocks for the feet.  Every
vertex of a part belongs to that bone's vertex group with weight 1 and to no other, so an Armature
modifier moves each part rigidly with its bone: no weight painting, and the part keeps its shape
in any pose.  The mesh object is a child of the rig (identity parent inverse), so it follows the
rig object too, and FBX export writes it as a skinned mesh.

Colours: the torso and head neutral, the character's left limbs warm and the right limbs cool, so
left and right can be told apart in any view.
"""
import math

import bmesh
import bpy
from mathutils import Matrix, Vector

MANNEQUIN_TAG = "vmdm_mannequin"  # custom property on the mesh object: the rig's name when made
MATERIALS = (  # (name, RGBA): slot 0 torso and head, 1 left side, 2 right side
    ("vMDM Mannequin", (0.78, 0.78, 0.76, 1.0)),
    ("vMDM Mannequin Left", (0.90, 0.52, 0.26, 1.0)),
    ("vMDM Mannequin Right", (0.28, 0.52, 0.88, 1.0)),
)
SEGMENTS = 16  # around a capsule or ellipsoid
CAP_RINGS = 4  # per capsule end

# Character axes in Blender (rest pose: facing -Y, left = +X, up = +Z).
LEFT, FRONT, UP = Vector((1.0, 0.0, 0.0)), Vector((0.0, -1.0, 0.0)), Vector((0.0, 0.0, 1.0))

# Capsules: bone -> (radius at the head, radius at the tail, flattening axis or None, ratio of the
# radius along that axis).  Torso parts are flattened front to back, palms and fingers top to bottom.
CAPSULES = {
    "spine1": (0.112, 0.118, FRONT, 0.72),
    "spine2": (0.118, 0.128, FRONT, 0.72),
    "spine3": (0.132, 0.105, FRONT, 0.72),
    "neck": (0.050, 0.046, None, 1.0),
    "collar": (0.046, 0.050, None, 1.0),
    "shoulder": (0.052, 0.041, None, 1.0),
    "elbow": (0.041, 0.031, None, 1.0),
    "wrist": (0.044, 0.046, UP, 0.42),
    "hand": (0.042, 0.030, UP, 0.42),
    "hip": (0.078, 0.054, None, 1.0),
    "knee": (0.054, 0.040, None, 1.0),
}
SOLE_BELOW_TOE_JOINT = 0.005  # the sole sits this far below the SMPL toe joint (the data's floor)


def _side(bone_name):
    return 1 if bone_name.startswith("left_") else 2 if bone_name.startswith("right_") else 0


def _kind(bone_name):
    return bone_name.split("_", 1)[1] if bone_name.startswith(("left_", "right_")) else bone_name


def _frame(axis, flat=None):
    """Unit vectors (u, v) across ``axis``: v is ``flat`` made perpendicular to the axis (or a
    character axis far from it), u completes the right-handed frame."""
    ref = flat if flat is not None else min((LEFT, FRONT, UP), key=lambda a: abs(a.dot(axis)))
    v = (ref - ref.dot(axis) * axis).normalized()
    return axis.cross(v), v


def _capsule(bm, head, tail, r_head, r_tail, flat=None, ratio=1.0):
    """A closed tapered capsule from ``head`` to ``tail``: elliptic cross-sections with radius r
    across and r * ratio along ``flat``, rounded ends that reach past the joints.  Returns its verts."""
    axis = (tail - head).normalized()
    u, v = _frame(axis, flat)
    rings = []  # (centre, radius): head pole to tail pole
    for k in range(CAP_RINGS, 0, -1):
        phi = 0.5 * math.pi * k / CAP_RINGS
        rings.append((head - axis * (r_head * ratio ** 0.5 * math.sin(phi)), r_head * math.cos(phi)))
    rings.append((head, r_head))
    rings.append((tail, r_tail))
    for k in range(1, CAP_RINGS + 1):
        phi = 0.5 * math.pi * k / CAP_RINGS
        rings.append((tail + axis * (r_tail * ratio ** 0.5 * math.sin(phi)), r_tail * math.cos(phi)))
    angles = [2.0 * math.pi * i / SEGMENTS for i in range(SEGMENTS)]
    verts, loops = [], []
    for centre, r in rings:
        if r < 1e-9:  # a pole
            vert = bm.verts.new(centre)
            verts.append(vert)
            loops.append([vert])
            continue
        ring = [bm.verts.new(centre + u * (r * math.cos(a)) + v * (r * ratio * math.sin(a))) for a in angles]
        verts += ring
        loops.append(ring)
    for a, b in zip(loops, loops[1:]):
        for i in range(SEGMENTS):
            j = (i + 1) % SEGMENTS
            if len(a) == 1:
                bm.faces.new((a[0], b[i], b[j]))
            elif len(b) == 1:
                bm.faces.new((a[i], b[0], a[j]))
            else:
                bm.faces.new((a[i], b[i], b[j], a[j]))
    return verts


def _ellipsoid(bm, centre, radii):
    """An ellipsoid with semi-axes ``radii`` along the character's left, front, up."""
    m = Matrix.Translation(centre) @ Matrix.Diagonal((radii[0], -radii[1], radii[2], 1.0))
    return bmesh.ops.create_uvsphere(bm, u_segments=SEGMENTS, v_segments=SEGMENTS // 2, radius=1.0, matrix=m)["verts"]


def _hull(bm, points):
    """The convex hull of ``points`` (a block with flat faces)."""
    verts = [bm.verts.new(p) for p in points]
    out = bmesh.ops.convex_hull(bm, input=verts)
    loose = [v for v in out["geom_interior"] + out["geom_unused"] if isinstance(v, bmesh.types.BMVert)]
    bmesh.ops.delete(bm, geom=loose, context="VERTS")
    return [v for v in verts if v.is_valid]


def _block(bm, sole, sections):
    """A flat-soled block: the hull of the corners of ``sections`` [(point, half width, top z)],
    each spanning the point's width across the character at heights ``sole`` and ``top z``."""
    corners = []
    for point, half, top in sections:
        for across in (-half, half):
            for z in (sole, top):
                corners.append(Vector((point.x + across, point.y, z)))
    return _hull(bm, corners)


def _foot_parts(bm, ankle, toe, tip):
    """(the foot from heel to toe joint, the toes from toe joint to ``tip``): soles just below the
    toe joint, the foot's top at the ankle."""
    sole = toe.z - SOLE_BELOW_TOE_JOINT
    heel = ankle - FRONT * 0.055
    ball = (toe, 0.046, toe.z + 0.03)
    return (_block(bm, sole, [(heel, 0.036, ankle.z + 0.025), ball]),
            _block(bm, sole, [ball, (tip, 0.038, sole + 0.022)]))


def _parts(bm, bones):
    """{SMPL joint: [verts]} for the bones {SMPL joint: bone} (rest, armature space)."""
    head = {n: b.head_local.copy() for n, b in bones.items()}
    tail = {n: b.tail_local.copy() for n, b in bones.items()}
    parts = {}
    hips = (head["left_hip"] + head["right_hip"]) * 0.5
    hip_width = (head["left_hip"] - head["right_hip"]).length
    centre = head["pelvis"].lerp(hips, 0.5) + UP * 0.01
    parts["pelvis"] = _ellipsoid(bm, centre, (0.5 * hip_width + 0.06, 0.092, 0.105))
    skull = head["head"] + UP * 0.095 + FRONT * 0.012
    parts["head"] = _ellipsoid(bm, skull, (0.078, 0.094, 0.108))
    parts["head"] += _ellipsoid(bm, skull + FRONT * 0.092 - UP * 0.01, (0.016, 0.022, 0.024))  # nose
    for name in head:
        kind = _kind(name)
        if kind in CAPSULES:
            r0, r1, flat, ratio = CAPSULES[kind]
            parts[name] = _capsule(bm, head[name], tail[name], r0, r1, flat, ratio)
    for side in ("left", "right"):
        parts[f"{side}_ankle"], parts[f"{side}_foot"] = _foot_parts(
            bm, head[f"{side}_ankle"], head[f"{side}_foot"], tail[f"{side}_foot"])
    return parts


def find_mannequin(rig):
    """The mannequin made for ``rig`` (a child mesh tagged by this module), or None."""
    return next((c for c in rig.children if c.type == "MESH" and MANNEQUIN_TAG in c), None)


def is_mannequin(obj):
    return obj is not None and obj.type == "MESH" and MANNEQUIN_TAG in obj


def create_mannequin(rig, name=None, bones=None, groups=None):
    """Builds the mannequin for the SMPL armature ``rig`` and returns the mesh object: a child of
    ``rig`` in the rig's collections, deformed by an Armature modifier, one vertex group per bone.
    Does nothing but return it when ``rig`` already has one.  Another rig: ``bones`` {SMPL joint:
    bone} gives the parts' rest geometry (a bone map's "bones") and ``groups`` {SMPL joint: deform
    bone} the vertex groups (default: the same bones)."""
    existing = find_mannequin(rig)
    if existing is not None:
        return existing
    from . import rig as rigmod, stage

    joint_names = rigmod.smpl_skeleton()[0]
    bones = bones or {n: n for n in joint_names}
    groups = groups or bones
    missing = [n for n in joint_names if bones.get(n) not in rig.data.bones or groups.get(n) not in rig.data.bones]
    if missing:
        raise ValueError(f"'{rig.name}' is not an SMPL armature (missing bones: {', '.join(missing[:5])})")
    bm = bmesh.new()
    deform = bm.verts.layers.deform.verify()
    parts = _parts(bm, {n: rig.data.bones[bones[n]] for n in joint_names})
    for index, bone_name in enumerate(joint_names):
        verts = parts[bone_name]
        slot = _side(bone_name)
        for vert in verts:
            vert[deform][index] = 1.0
        blocky = bone_name.endswith(("_ankle", "_foot"))
        for face in {f for vert in verts for f in vert.link_faces}:
            face.material_index = slot
            face.smooth = not blocky
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
    mesh = bpy.data.meshes.new(name or f"{rig.name}_mannequin")
    bm.to_mesh(mesh)
    bm.free()
    for mat_name, rgba in MATERIALS:
        mesh.materials.append(stage.material(mat_name, rgba))

    obj = bpy.data.objects.new(mesh.name, mesh)
    obj[MANNEQUIN_TAG] = rig.name
    for bone_name in joint_names:  # group index = bone index, as the deform layer above assumed
        obj.vertex_groups.new(name=groups[bone_name])
    for collection in rig.users_collection:
        collection.objects.link(obj)
    obj.parent = rig
    obj.matrix_parent_inverse = Matrix.Identity(4)
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    return obj
