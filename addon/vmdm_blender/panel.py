"""Sidebar (N panel) tab "vMDM": Generate Motion, plus control (in-between, follow path,
regenerate upper body), import/retarget and export sub-panels.

Everything here fits the sidebar at its default width (220 px at UI scale 1, Blender's
UI_SIDEBAR_PANEL_WIDTH, measured in 3.4; tests/blender/addon_panel_fit.py checks every string with
blf in 3.4, 4.5 and 5.0): labels are short, values with a name sit beside it in a split (`field`),
longer text is wrapped to the sidebar's width as Blender measures it (`wrap`), and the rest is in
the properties' and operators' tooltips.
"""

import os

import bpy

from . import props, runtime

SIDEBAR_WIDTH = 220  # px at UI scale 1: the 3D view sidebar's default width (Blender's UI_SIDEBAR_PANEL_WIDTH)
# Pixels of the sidebar's width a panel's items do not get (at UI scale 1, measured on screenshots of
# Blender 3.4): the tab strip 20, the panel's margins 2 x 8, the panel's inner space 2 x 8, and 1.
SIDEBAR_INSET = 53
BOX_INSET = 10  # a box's padding, 2 x 5
ICON_WIDTH = 20  # an icon (or a BLANK1 indent) before a label's text
TEXT_MARGIN = 8  # what a label keeps free around its text
TEXT_POINTS = 11  # Blender's UI text size (UI_DEFAULT_TEXT_POINTS)
FIELD_SPLIT = 0.4  # a field's label part, as Blender's own property split


def ui_scale(context=None):
    """Blender's UI scale factor (the preference times the display's pixel size)."""
    prefs = (context or bpy.context).preferences
    return getattr(prefs.system, "ui_scale", 0.0) or prefs.view.ui_scale


def text_width(text, scale=1.0):
    """Width in pixels of ``text`` in Blender's UI font at UI scale ``scale`` (blf's own measure)."""
    import blf

    try:
        blf.size(0, TEXT_POINTS * scale)
    except TypeError:  # Blender < 4.0 also takes the dpi
        blf.size(0, TEXT_POINTS * scale, 72)
    return blf.dimensions(0, text)[0]


def content_width(context, boxes=0):
    """The width the panel's items get in the sidebar being drawn (its default width when none is)."""
    scale = ui_scale(context)
    region = getattr(context, "region", None)
    width = region.width if region is not None and region.type == "UI" and region.width > 1 else SIDEBAR_WIDTH * scale
    return width - (SIDEBAR_INSET + boxes * BOX_INSET) * scale


def wrap_lines(text, width, scale=1.0):
    """``text`` split at spaces into lines of at most ``width`` pixels (a word longer than a line is
    cut between characters)."""
    limit = width - TEXT_MARGIN * scale
    lines, line = [], ""
    for word in text.split():
        candidate = f"{line} {word}" if line else word
        if text_width(candidate, scale) <= limit:
            line = candidate
            continue
        if line:
            lines.append(line)
        while text_width(word, scale) > limit and len(word) > 1:
            n = len(word) - 1
            while n > 1 and text_width(word[:n], scale) > limit:
                n -= 1
            lines.append(word[:n])
            word = word[n:]
        line = word
    if line:
        lines.append(line)
    return lines


def wrap(context, layout, text, icon="NONE", boxes=0):
    """Labels do not wrap: ``text`` as several labels that each fit the sidebar (``boxes``: how many
    boxes ``layout`` is inside).  With an icon, the next lines are indented under the first's text."""
    scale = ui_scale(context)
    width = content_width(context, boxes) - (ICON_WIDTH * scale if icon != "NONE" else 0)
    col = layout.column(align=True)
    for i, line in enumerate(wrap_lines(text, width, scale)):
        col.label(text=line, icon=icon if i == 0 else ("BLANK1" if icon != "NONE" else "NONE"))
    return col


MENU_EXTRA = 28  # a menu's arrow (20) and margin (8) beside the chosen item's name


def menu_width(data, prop, names=None, scale=1.0):
    """What a menu of ``data.prop`` needs to show its longest item (``names``: the items' names
    where the property's are made at draw time); 0 for text and object fields (their values are
    data, which Blender elides itself)."""
    p = data.bl_rna.properties[prop]
    if p.type != "ENUM":
        return 0.0
    names = names if names is not None else [e.name for e in p.enum_items]
    return max((text_width(n, scale) for n in names), default=0.0) + MENU_EXTRA * scale


def split_factor(context, data, prop, text, factor=FIELD_SPLIT, boxes=0, names=None):
    """The split at which name and longest value both fit (``factor`` when they fit there, else
    just past the name), or None when they do not fit side by side."""
    scale = ui_scale(context)
    width = content_width(context, boxes)
    label = text_width(text, scale) + TEXT_MARGIN * scale
    value = menu_width(data, prop, names, scale)
    if label <= factor * width and value <= (1 - factor) * width:
        return factor
    if label + value <= width:
        return min(label / width + 0.02, 0.6)
    return None


def field(context, layout, data, prop, text, factor=FIELD_SPLIT, boxes=0, names=None, stacked=None, **kw):
    """A property that shows a name beside its value (menus, text, objects): the name right-aligned
    in the first ``factor`` of the width, the value in the rest, as Blender's property split does.
    When the longest value (a menu's items, ``names`` for menus made at draw time) would not fit
    there, the split moves to just past the name; when it still does not (or ``stacked``, for
    fields shown together), the name goes above.  (``layout.prop`` gives these a label that a
    narrow sidebar cuts.)"""
    factor = None if stacked else split_factor(context, data, prop, text, factor, boxes, names)
    if factor is None:
        col = layout.column(align=True)
        col.label(text=text)
        col.prop(data, prop, text="", **kw)
        return col
    split = layout.split(factor=factor, align=True)
    row = split.row()
    row.alignment = "RIGHT"
    row.label(text=text)
    split.prop(data, prop, text="", **kw)
    return split


def fields(context, layout, specs, boxes=0):
    """Several ``field``s, (data, prop, text, names) each, all beside their names or all above."""
    stacked = any(split_factor(context, d, p, t, boxes=boxes, names=n) is None for d, p, t, n in specs)
    for data, prop, text, names in specs:
        field(context, layout, data, prop, text, boxes=boxes, names=names, stacked=stacked)


class SidebarPanel:
    """Where the vMDM panels live: the 3D view's sidebar, tab "vMDM"."""
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "vMDM"


class SubPanel(SidebarPanel):
    """A sub-panel of Generate Motion."""
    bl_parent_id = "VMDM_PT_generate"


class VMDM_PT_generate(SidebarPanel, bpy.types.Panel):
    bl_label = "Generate Motion"

    def draw(self, context):
        from . import api
        from .operators import SampleJob

        layout = self.layout
        settings = context.scene.vmdm
        ok, msg = runtime.vmdm_status()
        if not ok:
            wrap(context, layout.box(), msg, icon="ERROR", boxes=1)
            return
        split = layout.split(factor=0.3, align=True)
        row = split.row()
        row.alignment = "RIGHT"
        row.label(text="Model")
        row = split.row(align=True)
        row.prop(settings, "model_path", text="")
        row.operator("vmdm.reload_model", text="", icon="FILE_REFRESH")
        path = bpy.path.abspath(settings.model_path)
        try:
            meta = runtime.model_meta(path)
        except runtime.VmdmUnavailable as e:
            meta = None
            wrap(context, layout.box(), str(e), icon="ERROR", boxes=1)
        if meta is not None:  # the file's name: the path above is elided in the middle when long
            wrap(context, layout, f"{os.path.basename(path)}: {meta['representation']} / {meta['objective']}, "
                                  f"{meta['fps']:g} fps", icon="INFO")
            fields(context, layout.column(align=True),
                   [(settings, f"label_{slot}", name.capitalize(), ["any", *values])
                    for slot, (name, values) in enumerate(props.label_fields(settings))])
        col = layout.column(align=True)
        col.prop(settings, "length")
        if meta is not None:
            frames = settings.frame_count(meta) or meta["window"]
            step = meta["window"] - api.OVERLAP  # windows start every `step` frames
            windows = 1 if frames <= meta["window"] else -(-(frames - api.OVERLAP) // step)
            col.label(text=f"{frames} frames" + (f", {windows} windows" if windows > 1 else ""), icon="TIME")
        field(context, col, settings, "schedule", "Schedule")
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(settings, "sampler", text="")
        sub = row.row(align=True)
        sub.enabled = settings.sampler == "ddim"
        sub.prop(settings, "steps")
        col.prop(settings, "guidance")
        field(context, col, settings, "precision", "Precision")
        row = col.row(align=True)
        row.prop(settings, "smooth_auto", text="", icon="MOD_SMOOTH")
        sub = row.row(align=True)
        sub.enabled = not settings.smooth_auto
        sub.prop(settings, "smooth")
        col.prop(settings, "foot_lock")
        row = col.row(align=True)
        row.prop(settings, "loop", toggle=True, icon="FILE_REFRESH")
        sub = row.row(align=True)
        sub.enabled = settings.loop
        sub.prop(settings, "loop_travel", text="")
        col.prop(settings, "seed")
        col.prop(settings, "num")
        if settings.num > 1:
            field(context, col, settings, "takes_layout", "Takes")
            sub = col.row(align=True)
            sub.enabled = settings.takes_layout == "SIDE_BY_SIDE"
            sub.prop(settings, "take_spacing")

        from .rig import find_smpl_rig

        target = find_smpl_rig(context)
        wrap(context, layout, f"Onto: {target.name}" if target else "Onto: a new SMPL rig", icon="ARMATURE_DATA")
        job = SampleJob.current
        if job is not None:
            col = layout.column(align=True)
            what = getattr(job, "what", "sampling")
            wrap(context, col, f"{what[:1].upper()}{what[1:]}: {100 * job.fraction:.0f}%", icon="TIME")
            col.operator("vmdm.cancel_generation", text="Cancel (Esc)", icon="CANCEL")
        else:
            row = layout.row()
            row.scale_y = 1.5
            row.enabled = meta is not None
            row.operator("vmdm.generate_motion", icon="PLAY")
        from .takes import take_of

        if any(take_of(o) is not None for o in context.scene.objects):
            box = layout.box()
            field(context, box, settings, "take_target", "Keep Onto", boxes=1)
            box.operator("vmdm.keep_take", icon="CHECKMARK")
        layout.operator("vmdm.create_smpl_rig", icon="OUTLINER_OB_ARMATURE")
        row = layout.row(align=True)
        row.prop(settings, "add_mannequin", text="Body", toggle=True, icon="OUTLINER_OB_MESH")
        row.prop(settings, "add_ground", text="Ground", toggle=True, icon="MESH_GRID")
        row.operator("vmdm.add_mannequin", text="", icon="ADD")
        layout.prop(settings, "frame_new_rig")


class VMDM_PT_control(SubPanel, bpy.types.Panel):
    bl_label = "Control"

    def draw(self, context):
        from .operators import SampleJob

        layout = self.layout
        col = layout.column(align=True)
        col.enabled = SampleJob.current is None and runtime.vmdm_status()[0]
        col.label(text="With the labels above:")
        col.operator("vmdm.inbetween_keys", icon="KEYFRAME_HLT")
        col.operator("vmdm.follow_path", icon="CURVE_PATH")
        col.operator("vmdm.regenerate_upper_body", icon="MOD_ARMATURE")
        wrap(context, layout, "In-between: key poses on the SMPL rig first. Follow Path: select a curve. "
                              "Regenerate keeps the legs.", icon="INFO")


class VMDM_PT_import_retarget(SubPanel, bpy.types.Panel):
    bl_label = "Import & Retarget"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = context.scene.vmdm
        layout.operator("vmdm.import_bvh_retargeted", icon="IMPORT")
        box = layout.box()
        wrap(context, box, "Retarget onto the active armature:", boxes=1)
        fields(context, box, [(settings, "retarget_source", "Source", None),
                              (settings, "bone_map", "Bone Map", [n for _, n, *_ in props.bone_map_items(settings, context)])],
               boxes=1)
        row = box.row(align=True)
        row.operator("vmdm.auto_bone_map", text="Detect", icon="VIEWZOOM")
        row.operator("vmdm.save_bone_map", text="Save", icon="PRESET_NEW")
        box.prop(settings, "retarget_twist")
        box.prop(settings, "retarget_plant_feet")
        box.operator("vmdm.retarget_to_rig", icon="CON_ARMATURE")


class VMDM_PT_export(SubPanel, bpy.types.Panel):
    bl_label = "Export"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.scene.vmdm
        col = self.layout.column(align=True)
        fields(context, col, [(settings, "root_motion", "Root Motion", None), (settings, "engine", "Engine", None)])
        col = self.layout.column(align=True)
        col.operator("vmdm.export_fbx", icon="EXPORT")
        col.operator("vmdm.export_blend", icon="FILE_BLEND")


classes = (VMDM_PT_generate, VMDM_PT_control, VMDM_PT_import_retarget, VMDM_PT_export)
