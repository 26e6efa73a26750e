"""Sidebar (N panel) tab "vMDM": Generate Motion, plus control (in-between, follow path,
regenerate upper body), import/retarget and export sub-panels."""

import bpy

from . import props, runtime


def _wrap(layout, text, icon="ERROR", width=48):
    """Blender labels do not wrap: split long messages into lines."""
    words, line, first = text.split(), "", True
    for w in words:
        if line and len(line) + len(w) + 1 > width:
            layout.label(text=line, icon=icon if first else "BLANK1")
            line, first = w, False
        else:
            line = f"{line} {w}" if line else w
    if line:
        layout.label(text=line, icon=icon if first else "BLANK1")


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
            _wrap(layout.box(), msg)
            return
        layout.prop(settings, "model_path")
        try:
            meta = runtime.model_meta(bpy.path.abspath(settings.model_path))
        except runtime.VmdmUnavailable as e:
            meta = None
            _wrap(layout.box(), str(e))
        if meta is not None:
            row = layout.row()
            row.label(text=f"{meta['representation']} / {meta['objective']}, {meta['window']} frames "
                           f"at {meta['fps']:g} fps", icon="INFO")
            row.operator("vmdm.reload_model", text="", icon="FILE_REFRESH")
            col = layout.column(align=True)
            for slot, (field, _) in enumerate(props.label_fields(settings)):
                col.prop(settings, f"label_{slot}", text=field.capitalize())
        col = layout.column(align=True)
        col.prop(settings, "length")
        if meta is not None:
            frames = settings.frame_count(meta) or meta["window"]
            step = meta["window"] - api.OVERLAP  # windows start every `step` frames
            windows = 1 if frames <= meta["window"] else -(-(frames - api.OVERLAP) // step)
            col.label(text=f"{frames} frames" + (f", {windows} windows" if windows > 1 else ""), icon="TIME")
        col.prop(settings, "schedule", icon="SEQUENCE")
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(settings, "sampler", text="")
        sub = row.row(align=True)
        sub.enabled = settings.sampler == "ddim"
        sub.prop(settings, "steps")
        col.prop(settings, "guidance")
        col.prop(settings, "precision")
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
            row = col.row(align=True)
            row.prop(settings, "takes_layout", text="")
            sub = row.row(align=True)
            sub.enabled = settings.takes_layout == "SIDE_BY_SIDE"
            sub.prop(settings, "take_spacing")

        from .rig import find_smpl_rig

        target = find_smpl_rig(context)
        layout.label(text=f"Onto: {target.name}" if target else "Onto: a new SMPL rig", icon="ARMATURE_DATA")
        job = SampleJob.current
        if job is not None:
            row = layout.row()
            row.label(text=f"Sampling {100 * job.fraction:.0f}% (Esc to cancel)", icon="TIME")
            row.operator("vmdm.cancel_generation", text="", icon="CANCEL")
        else:
            row = layout.row()
            row.scale_y = 1.5
            row.enabled = meta is not None
            row.operator("vmdm.generate_motion", icon="PLAY")
        from .takes import take_of

        if any(take_of(o) is not None for o in context.scene.objects):
            box = layout.box()
            box.prop(settings, "take_target")
            box.operator("vmdm.keep_take", icon="CHECKMARK")
        layout.operator("vmdm.create_smpl_rig", icon="OUTLINER_OB_ARMATURE")
        row = layout.row(align=True)
        row.prop(settings, "add_mannequin", toggle=True, icon="OUTLINER_OB_MESH")
        row.prop(settings, "add_ground", toggle=True, icon="MESH_GRID")
        row.operator("vmdm.add_mannequin", text="", icon="ADD")


class VMDM_PT_control(SubPanel, bpy.types.Panel):
    bl_label = "Control"

    def draw(self, context):
        from .operators import SampleJob

        layout = self.layout
        col = layout.column(align=True)
        col.enabled = SampleJob.current is None and runtime.vmdm_status()[0]
        col.label(text="With the labels and sampler above:")
        col.operator("vmdm.inbetween_keys", icon="KEYFRAME_HLT")
        col.operator("vmdm.follow_path", icon="CURVE_PATH")
        col.operator("vmdm.regenerate_upper_body", icon="MOD_ARMATURE")
        _wrap(layout, "In-between: key poses on the SMPL rig. Follow Path: select a curve (and the rig), "
                      "the motion lasts Length. Regenerate: keeps the legs of the rig's action.", icon="INFO")


class VMDM_PT_import_retarget(SubPanel, bpy.types.Panel):
    bl_label = "Import & Retarget"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = context.scene.vmdm
        layout.operator("vmdm.import_bvh_retargeted", icon="IMPORT")
        box = layout.box()
        box.label(text="Retarget to Rig (your armature active)")
        box.prop(settings, "retarget_source")
        box.prop(settings, "bone_map")
        row = box.row(align=True)
        row.operator("vmdm.auto_bone_map", icon="VIEWZOOM")
        row.operator("vmdm.save_bone_map", icon="PRESET_NEW")
        box.prop(settings, "retarget_twist")
        box.prop(settings, "retarget_plant_feet")
        box.operator("vmdm.retarget_to_rig", icon="CON_ARMATURE")


class VMDM_PT_export(SubPanel, bpy.types.Panel):
    bl_label = "Export"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.scene.vmdm
        col = self.layout.column(align=True)
        col.prop(settings, "root_motion")
        col.prop(settings, "engine")
        row = self.layout.row(align=True)
        row.operator("vmdm.export_fbx", icon="EXPORT")
        row.operator("vmdm.export_blend", icon="FILE_BLEND")


classes = (VMDM_PT_generate, VMDM_PT_control, VMDM_PT_import_retarget, VMDM_PT_export)
