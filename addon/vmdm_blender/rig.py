"""The SMPL armature: 24 bones named as SMPL, Z up, heads at the SMPL rest joints.

The rest pose is SMPL's T-pose (every local rotation the identity), converted to Blender axes with
``vmdm.axes``.  Bone rest orientations do not have to match anything: the bake conjugates each
rotation into the bone's own rest frame (bake.py), so rolls are chosen for the animator:
each bone's Z axis points to the character's front (Blender -Y), except for bones that themselves
point forward (the feet), whose Z axis points up.
"""
import bpy
from mathutils import Vector

from . import runtime

RIG_TAG = "vmdm_rig"  # custom property on rigs made here
# Joints with several children: the bone's tail goes to the child that continues the chain.
MAIN_CHILD = {"pelvis": "spine1", "spine3": "neck"}
LEAF_LENGTH = {"head": 0.2, "left_foot": 0.06, "right_foot": 0.06, "left_hand": 0.06, "right_hand": 0.06}

_skeleton = None


def smpl_skeleton():
    """(names, parents, rest joints in Blender axes (24, 3))."""
    global _skeleton
    if _skeleton is None:
        geo = runtime.geometry()  # vmdm, or npgeom (numpy, smpl24.json) with the engine out of process
        s = geo.skeleton("smpl24")
        _skeleton = (list(s.names), list(s.parents), geo.axes.points_to_blender(s.rest_joints))
    return _skeleton


def main_child(names, parents, j):
    """Index of the child joint that bone j points at, or None for a leaf."""
    kids = [c for c in range(len(names)) if parents[c] == j]
    if names[j] in MAIN_CHILD:
        return names.index(MAIN_CHILD[names[j]])
    return kids[0] if len(kids) == 1 else None


def is_smpl_rig(obj):
    if obj is None or obj.type != "ARMATURE":
        return False
    try:
        names = smpl_skeleton()[0]
    except runtime.VmdmUnavailable:
        return False
    bones = obj.data.bones
    return all(n in bones for n in names)


def rig_of(obj):
    """``obj``, or the rig whose mannequin it is (clicking on the body selects the mesh)."""
    from .mannequin import is_mannequin

    return obj.parent if is_mannequin(obj) and obj.parent is not None else obj


def find_smpl_rig(context):
    """The active object if it is an SMPL rig (or its mannequin), else a selected one, else None."""
    for obj in [context.active_object, *context.selected_objects]:
        if obj is not None and is_smpl_rig(rig_of(obj)):
            return rig_of(obj)
    return None


def create_smpl_rig(name="SMPL", collection=None, mannequin=True, ground=True):
    """Creates and returns an SMPL armature object in its rest (T) pose, linked to ``collection``
    (default: the active collection) and made active; with ``mannequin``, its mannequin mesh
    (mannequin.py), with ``ground``, the scene's ground plane unless it has one (stage.py)."""
    names, parents, rest = smpl_skeleton()
    context = bpy.context
    if context.object is not None and context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    obj[RIG_TAG] = "smpl24"
    obj.show_in_front = True
    if collection is None:  # the active collection, unless edit mode could not reach it there
        lc = context.view_layer.active_layer_collection
        collection = context.scene.collection if (lc.exclude or lc.hide_viewport) else lc.collection
    collection.objects.link(obj)
    for other in context.selected_objects:
        other.select_set(False)
    context.view_layer.objects.active = obj
    obj.select_set(True)

    bpy.ops.object.mode_set(mode="EDIT")  # bones can only be made in edit mode
    forward, up = Vector((0.0, -1.0, 0.0)), Vector((0.0, 0.0, 1.0))
    for j, bone_name in enumerate(names):
        eb = arm.edit_bones.new(bone_name)
        head = Vector(rest[j])
        c = main_child(names, parents, j)
        if c is not None:
            tail = Vector(rest[c])
        elif bone_name == "head":
            tail = head + up * LEAF_LENGTH[bone_name]
        elif bone_name.endswith("_foot"):
            tail = head + forward * LEAF_LENGTH[bone_name]
        else:  # hands: carry on in the direction of the forearm's end
            tail = head + (head - Vector(rest[parents[j]])).normalized() * LEAF_LENGTH[bone_name]
        eb.head, eb.tail = head, tail
        direction = (tail - head).normalized()
        eb.align_roll(up if abs(direction.dot(forward)) > 0.85 else forward)
        if parents[j] >= 0:
            parent = arm.edit_bones[names[parents[j]]]
            eb.parent = parent
            eb.use_connect = (parent.tail - head).length < 1e-6
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    if mannequin:
        from . import mannequin as body

        body.create_mannequin(obj)
    if ground:
        from . import stage

        stage.ensure_ground(context.scene)
    return obj
