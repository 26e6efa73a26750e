"""Takes to choose from: several generated motions side by side, then keep one.

Generate with Variations > 1 (and Takes "Side by Side") puts each motion on its own SMPL rig, in a
row along X (``spacing`` apart), each labelled twice: the rig's name (``take_<action>``) and a text
object at its feet (labels, seed, row), a child of the rig.  Rigs, labels and actions of one
generation share a group id (custom property ``vmdm_take``).

:func:`keep_take` keeps the chosen take: onto a target armature when one is given (an SMPL rig gets
the motion baked as a new action; any other armature gets it retargeted, retarget_rig.py), or, with
no target, the take's own rig stays as a plain SMPL rig.  Every other take of its group goes, with
its mannequin, label, armature data and actions.
"""
import bpy

from . import bake, rig as rigmod
from .mannequin import find_mannequin

TAKE_TAG = "vmdm_take"  # on take rigs, their labels and their actions: the group id
LABEL_TAG = "vmdm_take_label"


def _new_group():
    used = {o.get(TAKE_TAG) for o in bpy.data.objects} | {a.get(TAKE_TAG) for a in bpy.data.actions}
    n = 1
    while f"takes{n}" in used:
        n += 1
    return f"takes{n}"


def take_label(motion):
    """'walk tired  seed 3  row 2' for a motion with labels, ``.seed`` and ``.row``."""
    labels = " ".join(str(v) for v in (motion.labels or {}).values() if v not in (None, "", "none")) or "any"
    return f"{labels}  seed {getattr(motion, 'seed', 0)}  row {int(getattr(motion, 'row', 0) or 0)}"


def _add_label(rig, text, group):
    curve = bpy.data.curves.new(f"{rig.name}_label", type="FONT")
    curve.body = text
    curve.size = 0.12
    curve.align_x = "CENTER"
    label = bpy.data.objects.new(curve.name, curve)
    for coll in rig.users_collection:
        coll.objects.link(label)
    label.parent = rig
    label.location = (0.0, -0.45, 0.005)  # on the floor, in front of the character (it faces -Y)
    label[TAKE_TAG] = group
    label[LABEL_TAG] = True
    return label


def lay_out(motions, origin=(0.0, 0.0, 0.0), spacing=1.5, rig_options=None):
    """One new SMPL rig per motion at ``origin`` + (i * spacing, 0, 0), each baked and labelled.
    Returns the rigs (the first active and selected)."""
    group = _new_group()
    rigs = []
    for i, motion in enumerate(motions):
        rig = rigmod.create_smpl_rig(name="take", **(rig_options or {}))
        rig.location = (origin[0] + i * spacing, origin[1], origin[2])
        action = bake.bake(motion, rig)
        rig.name = f"take_{action.name}"
        rig.data.name = rig.name
        body = find_mannequin(rig)
        if body is not None:
            body.name = body.data.name = f"{rig.name}_mannequin"
        for holder in (rig, action):
            holder[TAKE_TAG] = group
        _add_label(rig, take_label(motion), group)
        rigs.append(rig)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    if rigs:
        rigs[0].select_set(True)
        bpy.context.view_layer.objects.active = rigs[0]
    return rigs


def take_of(obj):
    """The take rig ``obj`` is, or whose mannequin or label it is; None otherwise."""
    if obj is None:
        return None
    if obj.get(LABEL_TAG) and obj.parent is not None:
        obj = obj.parent
    obj = rigmod.rig_of(obj)
    return obj if obj.type == "ARMATURE" and TAKE_TAG in obj else None


def takes_in(group):
    return [o for o in bpy.data.objects if o.type == "ARMATURE" and o.get(TAKE_TAG) == group]


def _remove_object_tree(obj):
    """Removes ``obj``, its children, and their data-blocks that nothing else uses."""
    for child in list(obj.children):
        _remove_object_tree(child)
    data = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    if data is not None and data.users == 0:
        for kind, blocks in ((bpy.types.Armature, bpy.data.armatures), (bpy.types.Mesh, bpy.data.meshes),
                             (bpy.types.Curve, bpy.data.curves)):
            if isinstance(data, kind):
                blocks.remove(data)
                break


def _take_motion(take):
    """The take's motion read back from its action (loops without their closing key, as loops)."""
    from . import api

    action = take.animation_data.action
    start, end = (int(round(x)) for x in action.frame_range)
    loop = bool(action.get("vmdm_loop"))
    motion = api.action_motion(take, frames=range(start, end if loop else end + 1))
    if loop:
        motion.loop, motion.travel = True, list(action.get("vmdm_travel", [0.0, 0.0, 0.0]))
    if "vmdm_seed" in action:
        motion.seed, motion.row = int(action["vmdm_seed"]), int(action.get("vmdm_row", 0))
    return motion, action.name.split(".")[0], start


def keep_take(take, target=None, bone_map="auto", twist=False):
    """Keeps the take ``take`` (a take rig, its mannequin or its label) and removes the other takes
    of its group.  ``target``: an SMPL rig (the motion is baked onto it as a new Action), another
    armature (retargeted onto it with ``bone_map``), or None (the take's rig stays, as a plain SMPL
    rig).  Returns (the object that plays the kept motion, its Action)."""
    chosen = take_of(take)
    if chosen is None:
        raise ValueError("select one of the takes (a rig laid out by Generate with Variations > 1)")
    group = chosen[TAKE_TAG]
    if target is not None and (target.get(TAKE_TAG) == group or target.type != "ARMATURE"):
        target = None  # a take of this group is no target
    if target is None:
        kept, action = chosen, chosen.animation_data.action
    elif rigmod.is_smpl_rig(target):
        motion, name, start = _take_motion(chosen)
        action = bake.bake(motion, target, name=name, frame_start=start)
        kept = target
    else:
        from . import retarget_rig

        action, _ = retarget_rig.retarget_to_rig(chosen, target, bone_map, twist=twist)
        kept = target
    doomed_actions = [a for a in bpy.data.actions if a.get(TAKE_TAG) == group and a != action]
    for other in takes_in(group):
        if other != kept:
            _remove_object_tree(other)
    for a in doomed_actions:
        bpy.data.actions.remove(a)
    if kept == chosen:
        del kept[TAKE_TAG]
        if TAKE_TAG in action:
            del action[TAKE_TAG]
        for child in list(kept.children):
            if child.get(LABEL_TAG):
                _remove_object_tree(child)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    kept.select_set(True)
    bpy.context.view_layer.objects.active = kept
    return kept, action
