"""The one place that knows how Blender versions reach an Action's F-curves (SPEC §7).

Blender <= 4.3: ``action.fcurves``.  Blender 4.4 introduced slotted actions (layers -> strips ->
a channelbag per slot); ``action.fcurves`` stayed as a proxy until 5.0 removed it.  Only the
< 4.4 branch runs in this project's Blender (Debian's 3.4); the other follows the 4.4/5.0 API
documentation and is untested here.
"""
import bpy

SLOTTED_ACTIONS = bpy.app.version >= (4, 4, 0)


def fcurves_for(action, obj):
    """Assigns ``action`` to ``obj`` and returns the F-curve collection that animates ``obj``.

    Use :func:`new_fcurve` on the result (the ``new`` signatures differ between versions)."""
    anim = obj.animation_data or obj.animation_data_create()
    if anim.action != action:
        anim.action = action
    if not SLOTTED_ACTIONS:
        return action.fcurves
    slot = anim.action_slot
    if slot is None:
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        anim.action_slot = slot
    layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
    strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True).fcurves


def new_fcurve(fcurves, data_path, index, group):
    """A new F-curve in ``fcurves`` (from :func:`fcurves_for`), shown under ``group``."""
    if not SLOTTED_ACTIONS:
        return fcurves.new(data_path, index=index, action_group=group)
    return fcurves.new(data_path, index=index, group_name=group)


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
    out = []
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                out.extend(bag.fcurves)
    return out
