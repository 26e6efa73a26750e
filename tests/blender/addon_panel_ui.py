"""Blender side of test_addon.py::test_panel_width_and_frame_new_rig_in_ui: Blender with a window
(under Xvfb at 96 dpi, so the UI scale factor is 1).

1. The sidebar's default width: opened in a factory scene, its region is 220 px wide (what
   panel.SIDEBAR_WIDTH and addon_panel_fit.py assume), and the panel draws at that width (its
   wrap helper reads the region).
2. Frame New Rig: with the view turned away from the origin, Generate (from a script,
   EXEC_DEFAULT, and as the button runs it, INVOKE_DEFAULT: modal) moves the view so that the new
   rig is inside it; with the setting off the view stays where it was; a rig already in view does
   not move it; a camera view is left alone.

Usage: blender --factory-startup --enable-event-simulate --python addon_panel_ui.py -- MODEL OUT.json
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/blender: _support
import vmdm_blender  # noqa: E402
from _support import ModalHarness, view3d_override  # noqa: E402
from vmdm_blender import operators, panel, rig as rigmod, view  # noqa: E402

model, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
vmdm_blender.register()
harness = ModalHarness(out_path, gated_phase="none", timeout_s=240, widths=[])
operators.SampleJob._progress = harness._report  # no gate: nothing here waits on the worker
bpy.context.preferences.view.show_splash = False  # the splash would take the simulated events
state, result, finish = harness.state, harness.result, harness.finish
AWAY = (30.0, 25.0, 0.0)

_draw = panel.VMDM_PT_generate.draw


def _recorded(self, context):
    state["widths"].append(context.region.width)
    return _draw(self, context)


panel.VMDM_PT_generate.draw = _recorded


def area_and_view():
    o = view3d_override()
    return o["area"], o["region"], o["area"].spaces.active.region_3d


def look_away():
    from mathutils import Vector

    area, region, r3d = area_and_view()
    r3d.view_location = Vector(AWAY)
    r3d.view_distance = 8.0
    r3d.update()
    return tuple(r3d.view_location), r3d.view_distance


def new_rigs(before):
    return [o for o in bpy.data.objects if rigmod.is_smpl_rig(o) and o.name not in before]


def shows(rigs):
    area, region, r3d = area_and_view()
    points = view._padded(view.rig_points(rigs))
    return view._inside(region, r3d, points, view.visible_rect(area, region))


def generate(how):
    for o in bpy.context.selected_objects:  # onto a new rig
        o.select_set(False)
    bpy.context.view_layer.objects.active = None
    with bpy.context.temp_override(**view3d_override()):
        return sorted(bpy.ops.vmdm.generate_motion(how))


def step():
    s, scene = state, bpy.context.scene
    area, region, r3d = area_and_view()
    if s["phase"] == "start":
        scene.vmdm.model_path = model
        scene.vmdm.steps = 5
        area.spaces.active.show_region_ui = True
        s["phase"] = "width"
        return 0.5
    if s["phase"] == "width":
        ui = next(r for r in area.regions if r.type == "UI")
        if not s["widths"] and s.setdefault("tabs", 0) < 8:  # the wheel over the tab strip: the next tab
            s["tabs"] += 1
            win = bpy.context.window_manager.windows[0]
            x, y = ui.x + ui.width - 8, ui.y + ui.height - 40
            win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
            win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y)
            return 0.3
        result.update(sidebar_width=ui.width, ui_scale=panel.ui_scale(), expected_width=panel.SIDEBAR_WIDTH,
                      content_width=panel.content_width(bpy.context))
        s["phase"] = "exec"
        return 0.1
    if s["phase"] == "exec":  # from a script: frames
        before = {o.name for o in bpy.data.objects}
        away = look_away()
        status = generate("EXEC_DEFAULT")
        rigs = new_rigs(before)
        result["exec"] = dict(status=status, away=away, after=tuple(r3d.view_location), rigs=len(rigs),
                              shows_rig=shows(rigs))
        s["phase"] = "off"
        return 0.1
    if s["phase"] == "off":  # Frame New Rig off: the view stays
        scene.vmdm.frame_new_rig = False
        before = {o.name for o in bpy.data.objects}
        away = look_away()
        status = generate("EXEC_DEFAULT")
        rigs = new_rigs(before)
        result["off"] = dict(status=status, away=away, after=(tuple(r3d.view_location), r3d.view_distance),
                             rigs=len(rigs), shows_rig=shows(rigs))
        scene.vmdm.frame_new_rig = True
        s["phase"] = "in_view"
        return 0.1
    if s["phase"] == "in_view":  # the rig is in view already: the view stays
        from mathutils import Vector

        r3d.view_location, r3d.view_distance = Vector((0.0, 0.0, 1.0)), 12.0
        r3d.update()
        before_view = (tuple(r3d.view_location), r3d.view_distance)
        before = {o.name for o in bpy.data.objects}
        status = generate("EXEC_DEFAULT")
        rigs = new_rigs(before)
        result["in_view"] = dict(status=status, before=before_view, after=(tuple(r3d.view_location), r3d.view_distance),
                                 shows_rig=shows(rigs))
        s["phase"] = "modal_start"
        return 0.1
    if s["phase"] == "modal_start":  # as the button runs it
        s["before"] = {o.name for o in bpy.data.objects}
        s["away"] = look_away()
        result["modal_invoke"] = generate("INVOKE_DEFAULT")
        s["phase"] = "modal_wait"
        return 0.2
    if s["phase"] == "modal_wait":
        if operators.SampleJob.current is not None:
            return 0.1
        rigs = new_rigs(s["before"])
        result["modal"] = dict(away=s["away"], after=tuple(r3d.view_location), rigs=len(rigs), shows_rig=shows(rigs))
        s["phase"] = "camera"
        return 0.1
    if s["phase"] == "camera":  # a camera view is not moved
        r3d.view_perspective = "CAMERA"
        before = {o.name for o in bpy.data.objects}
        cam = (tuple(r3d.view_location), r3d.view_distance)
        status = generate("EXEC_DEFAULT")
        result["camera"] = dict(status=status, before=cam, after=(tuple(r3d.view_location), r3d.view_distance),
                                rigs=len(new_rigs(before)))
        r3d.view_perspective = "PERSP"
        finish(ok=True, draw_widths=sorted(set(s["widths"])))
        return None
    return None


harness.run(step)
