"""The one place that knows how Blender versions reach an Action's F-curves (SPEC §7).

Blender <= 4.3: ``action.fcurves`` and ``action.groups``.  Blender 4.4 introduced slotted actions:
an action holds slots (one per animated ID) and layers -> strips -> one channelbag per slot, and
the channelbag has the ``fcurves`` and ``groups``; ``action.fcurves`` stayed as a proxy for the
first slot until 5.0 removed it.  Tested in Debian's Blender 3.4 and in PyPI's bpy 4.5 and 5.0
(tests/python/test_addon.py runs every add-on check in each).
"""
import bpy

SLOTTED_ACTIONS = bpy.app.version >= (4, 4, 0)


def fcurves_for(action, obj):
    """Assigns ``action`` to ``obj`` and returns what holds the F-curves that animate ``obj``: the
    action itself before 4.4, else the channelbag of ``obj``'s slot (made if needed).  Both have
    ``.fcurves`` and ``.groups``; make curves with :func:`new_fcurve`."""
    anim = obj.animation_data or obj.animation_data_create()
    if anim.action != action:
        anim.action = action
    if not SLOTTED_ACTIONS:
        return action
    slot = anim.action_slot  # assigning picks a slot whose identifier matches the object's last one
    if slot is None:
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        anim.action_slot = slot
    layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
    strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True)


def new_fcurve(channels, data_path, index, group):
    """A new F-curve in ``channels`` (from :func:`fcurves_for`), shown under the group ``group``."""
    if not SLOTTED_ACTIONS:
        return channels.fcurves.new(data_path, index=index, action_group=group)
    # 4.4 and 4.5 take no group here (5.0 added group_name=): join or make the group by hand.
    fcurve = channels.fcurves.new(data_path, index=index)
    fcurve.group = channels.groups.get(group) or channels.groups.new(group)
    return fcurve


def _channelbags(action, slot=None):
    """The channelbags of ``action`` (4.4+), only those of ``slot`` when given."""
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                if slot is None or bag.slot == slot:
                    yield bag


def action_fcurves(obj):
    """The F-curves of ``obj``'s active action that animate ``obj`` (read only: nothing is made or
    assigned); [] when it plays no action."""
    anim = obj.animation_data
    action = anim.action if anim is not None else None
    if action is None:
        return []
    if not SLOTTED_ACTIONS:
        return list(action.fcurves)
    slot = anim.action_slot
    if slot is None:
        return []
    return [fc for bag in _channelbags(action, slot) for fc in bag.fcurves]


def all_fcurves(action):
    """Every F-curve in ``action``, whichever slot it animates (for counting keys, snapshots)."""
    if not SLOTTED_ACTIONS:
        return list(action.fcurves)
    return [fc for bag in _channelbags(action) for fc in bag.fcurves]
