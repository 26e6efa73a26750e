"""The 3D views after Generate: a new rig outside a view is brought into it ("Frame New Rig",
``Scene.vmdm.frame_new_rig``, on by default).

A view is moved only when some part of the rig (its bones at the current frame, padded by
:data:`PAD` for the body) lies outside the part of the view not covered by the sidebar and the
toolbar; its direction is kept, its centre goes to the rig's and it backs off until the rig is
in.  Camera views and locked views are left alone, and without a window (``blender -b``, bpy as a
module) nothing happens.
"""
import bpy

PAD = 0.15  # metres around the bones: the mannequin's body
MAX_STEPS = 40  # zoom-out steps of 1.25x (x 7500 at most)


def rig_points(objects, context=None):
    """World-space points of ``objects`` as drawn now: an armature's bone heads and tails (evaluated
    pose), any other object's bounding box corners."""
    from mathutils import Vector

    context = context or bpy.context
    depsgraph = context.evaluated_depsgraph_get()
    points = []
    for obj in objects:
        if obj is None:
            continue
        ev = obj.evaluated_get(depsgraph)
        if ev.type == "ARMATURE" and ev.pose is not None:
            for pb in ev.pose.bones:
                points += [ev.matrix_world @ pb.head, ev.matrix_world @ pb.tail]
        else:
            points += [ev.matrix_world @ Vector(c) for c in ev.bound_box]
    return points


def visible_rect(area, region):
    """(x0, y0, x1, y1) in ``region`` (the view's WINDOW region) that the sidebar and the toolbar do
    not cover (they overlap the view when the preference Region Overlap is on)."""
    x0, y0, x1, y1 = 0, 0, region.width, region.height
    if bpy.context.preferences.system.use_region_overlap:
        for r in area.regions:
            if r.type in ("UI", "TOOLS") and r.width > 1 and r.height > 1:
                if r.x + r.width / 2 > region.x + region.width / 2:
                    x1 = min(x1, r.x - region.x)
                else:
                    x0 = max(x0, r.x + r.width - region.x)
    return x0, y0, x1, y1


def _inside(region, r3d, points, rect, pad_px=0):
    from bpy_extras.view3d_utils import location_3d_to_region_2d

    x0, y0, x1, y1 = rect
    for p in points:
        q = location_3d_to_region_2d(region, r3d, p)
        if q is None or not (x0 + pad_px <= q.x <= x1 - pad_px and y0 + pad_px <= q.y <= y1 - pad_px):
            return False
    return True


def _padded(points):
    from mathutils import Vector

    out = []
    for p in points:
        out += [p + Vector(d) * PAD for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))]
    return out


def views(context):
    """(area, WINDOW region, RegionView3D) of each 3D view of the context's screen."""
    screen = context.window.screen if getattr(context, "window", None) is not None else None
    for area in screen.areas if screen is not None else ():
        if area.type != "VIEW_3D":
            continue
        space = area.spaces.active
        region = next((r for r in area.regions if r.type == "WINDOW"), None)
        if region is not None and space.region_3d is not None:
            yield area, region, space.region_3d


def frame_new_rigs(context, rigs):
    """Moves each 3D view of the context's screen that does not show all of ``rigs`` so that it does
    (when ``Scene.vmdm.frame_new_rig``).  Returns the areas moved; a no-op without a window."""
    if bpy.app.background or not rigs or not getattr(context.scene.vmdm, "frame_new_rig", True):
        return []
    if getattr(context, "window", None) is None:
        return []
    points = _padded(rig_points(rigs, context))
    if not points:
        return []
    from mathutils import Vector

    lo = Vector([min(p[i] for p in points) for i in range(3)])
    hi = Vector([max(p[i] for p in points) for i in range(3)])
    centre = (lo + hi) / 2
    moved = []
    for area, region, r3d in views(context):
        space = area.spaces.active
        if r3d.view_perspective == "CAMERA" or space.lock_camera or space.lock_object is not None or \
                space.lock_cursor:
            continue
        rect = visible_rect(area, region)
        if rect[2] - rect[0] < 8 or rect[3] - rect[1] < 8 or _inside(region, r3d, points, rect):
            continue
        r3d.view_location = centre
        r3d.view_distance = max(r3d.view_distance, (hi - lo).length)
        r3d.update()
        for _ in range(MAX_STEPS):
            if _inside(region, r3d, points, rect):
                break
            r3d.view_distance *= 1.25
            r3d.update()
        area.tag_redraw()
        moved.append(area)
    return moved
