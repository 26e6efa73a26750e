"""Screenshots of the vMDM sidebar at its default width, for the README (docs/img/panel_*.png).

Runs Blender 3.4 with a window under Xvfb, the screen at 96 dpi so that Blender's UI scale factor
is exactly 1 and the sidebar opens at its default width (220 px), with the add-on enabled and the
bundled model (models/default.pt); opens the sidebar on the vMDM tab (Blender 3.4 has no Python
for the active tab: the mouse wheel over the tab strip, through --enable-event-simulate) and writes
PNGs cropped to the sidebar's panels:

    xvfb-run -a -s "-screen 0 1280x1800x24 -dpi 96" blender --factory-startup -noaudio \\
        --enable-event-simulate --python scripts/panel_screenshots.py -- [OUT_DIR] [--subpanels]

OUT_DIR defaults to docs/img.  Shots: ``panel_default.png``, the Generate Motion panel as a fresh
scene shows it; then the view is turned away from the origin and Generate runs (content walk,
Variations 2, side by side): ``panel_after_generate.png`` (with the Keep This Take box) and
``panel_view_after_generate.png``, the 3D view, half size, framed on the new takes by Frame New
Rig.  With --subpanels (a second run; sub-panels cannot be opened from Python in 3.4, so they are
registered open): ``panel_subpanels.png``, Control closed, Import & Retarget and Export open.
It prints the sidebar's width and the UI scale it ran at, and fails unless that is 220 px at 1.0.
"""
import os
import sys
import traceback

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "addon"))
sys.path.insert(0, os.path.join(ROOT, "build", "python"))
argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
SUBPANELS = "--subpanels" in argv
argv = [a for a in argv if a != "--subpanels"]
OUT = os.path.abspath(argv[0] if argv else os.path.join(ROOT, "docs", "img"))
os.makedirs(OUT, exist_ok=True)

import vmdm_blender  # noqa: E402
from vmdm_blender import panel  # noqa: E402

if SUBPANELS:  # opened as if the user had clicked their headers (the open state lives in the region)
    panel.VMDM_PT_control.bl_options = {"DEFAULT_CLOSED"}
    panel.VMDM_PT_import_retarget.bl_options = set()
    panel.VMDM_PT_export.bl_options = set()
vmdm_blender.register()
bpy.context.preferences.view.show_splash = False  # read after this script: the splash would take the events

DRAWN = []  # the sidebar's width at each draw of the Generate Motion panel
_draw = panel.VMDM_PT_generate.draw


def _counted(self, context):
    DRAWN.append(context.region.width)
    return _draw(self, context)


panel.VMDM_PT_generate.draw = _counted


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == "VIEW_3D"), key=lambda a: a.width * a.height)
    return win, area


def region(area, kind):
    return next(r for r in area.regions if r.type == kind)


def shot(name, what="UI"):
    """Screenshot of the window cropped to the 3D view's sidebar, trimmed below its last panel
    (what="UI"), or to the whole 3D view at half size (what="AREA")."""
    import numpy as np

    win, area = view3d()
    full = os.path.join(OUT, f".{name}_full.png")
    with bpy.context.temp_override(window=win, screen=win.screen, area=area):
        bpy.ops.screen.screenshot(filepath=full)
    img = bpy.data.images.load(full)
    w, h = img.size
    px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)  # rows bottom-up
    bpy.data.images.remove(img)
    os.remove(full)
    r = region(area, "UI") if what == "UI" else area
    crop = px[r.y:r.y + r.height, r.x:r.x + r.width]
    if what == "UI":  # below the last panel only the flat backdrop (see backdrop()) shows: trimmed
        sides = np.concatenate([crop[:, 9:16, :3], crop[:, r.width - 36:r.width - 29, :3]], axis=1)
        rows = np.where(np.abs(sides - crop[20, 12, :3]).max(axis=(1, 2)) > 0.01)[0]
        rows = rows[rows >= 20]  # (the region's bottom edge is drawn in another colour)
        if len(rows):
            crop = crop[max(rows.min() - 8, 0):]
    else:
        crop = crop[::2, ::2]
    ch, cw = crop.shape[:2]
    out = bpy.data.images.new(name, cw, ch, alpha=False)
    out.pixels[:] = np.ascontiguousarray(crop).ravel()
    out.filepath_raw = os.path.join(OUT, f"{name}.png")
    out.file_format = "PNG"
    out.save()
    bpy.data.images.remove(out)
    print(f"panel_screenshots: wrote {os.path.join(OUT, name + '.png')} ({cw} x {ch})")


SHOWN = ("mesh", "armature", "curve", "font", "camera", "light", "empty")
_saved = {}


def backdrop(on):
    """A flat backdrop behind the sidebar for its shots (the sidebar overlaps the 3D view, Region
    Overlap being on by default): one colour, no objects, no overlays, so the shot can be trimmed
    below the last panel.  off: the scene as it was."""
    win, area = view3d()
    space = area.spaces.active
    theme = bpy.context.preferences.themes[0].view_3d.space.gradients
    if on:
        _saved.update(overlays=space.overlay.show_overlays, bg=theme.background_type, colour=tuple(theme.high_gradient),
                      shown={k: getattr(space, f"show_object_viewport_{k}") for k in SHOWN})
        space.overlay.show_overlays = False
        theme.background_type, theme.high_gradient = "SINGLE_COLOR", (0.16, 0.17, 0.2)
        for k in SHOWN:
            setattr(space, f"show_object_viewport_{k}", False)
    else:
        space.overlay.show_overlays = _saved["overlays"]
        theme.background_type, theme.high_gradient = _saved["bg"], _saved["colour"]
        for k, v in _saved["shown"].items():
            setattr(space, f"show_object_viewport_{k}", v)
    area.tag_redraw()
    return 0.5


def prepare():
    win, area = view3d()
    area.spaces.active.show_region_ui = True
    return 0.5


TABS = []


def open_tab():
    """The mouse wheel over the sidebar's tab strip steps through the tabs: until vMDM's draws."""
    win, area = view3d()
    ui = region(area, "UI")
    if DRAWN:
        scale = panel.ui_scale()
        print(f"panel_screenshots: sidebar width {ui.width} px at UI scale {scale:g} "
              f"(window {win.width} x {win.height}, Blender {bpy.app.version_string})")
        if ui.width != panel.SIDEBAR_WIDTH or scale != 1.0:
            raise RuntimeError(f"not the default width at UI scale 1 (run under Xvfb at -dpi 96): {ui.width}, {scale}")
        return 0.5
    if len(TABS) > 8:
        raise RuntimeError("the vMDM tab did not come up")
    TABS.append(1)
    x, y = ui.x + ui.width - 8, ui.y + ui.height - 40
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y)
    STEPS.insert(0, open_tab)
    return 0.3


def default_shot():
    shot("panel_subpanels" if SUBPANELS else "panel_default")
    return backdrop(False)


def look_away():
    """Turn the view from the origin (where the new rigs go), so that Frame New Rig has work."""
    from mathutils import Vector

    win, area = view3d()
    r3d = area.spaces.active.region_3d
    r3d.view_location = Vector((14.0, 9.0, 0.0))
    r3d.view_distance = 9.0
    return 0.5


def generate():
    win, area = view3d()
    scene = bpy.context.scene
    scene.vmdm.num = 2
    scene.vmdm.label_0 = "walk"
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region(area, "WINDOW")):
        bpy.ops.vmdm.generate_motion("EXEC_DEFAULT")
    scene.frame_set(30)
    return 1.5


def after_shots():
    shot("panel_after_generate")
    return backdrop(False)


def view_shot():
    shot("panel_view_after_generate", what="AREA")
    return 0.1


STEPS = [prepare, open_tab, lambda: backdrop(True), default_shot] + \
    ([] if SUBPANELS else [look_away, generate, lambda: backdrop(True), after_shots, view_shot])


def run():
    try:
        if not STEPS:
            bpy.ops.wm.quit_blender()
            return None
        return STEPS.pop(0)()
    except Exception:
        traceback.print_exc()
        sys.stdout.flush()
        os._exit(1)


bpy.app.timers.register(run, first_interval=1.0)
