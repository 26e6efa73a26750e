"""Settings: the add-on preferences and the Scene's ``vmdm`` PropertyGroup (saved in the .blend,
so a scene says how its motions were made)."""
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import runtime

MAX_LABEL_FIELDS = 4  # label fields a model may have (content, style, action, ...)
ANY = "__any__"

_items_keepalive = {}  # Blender does not keep the strings of dynamic enum items alive itself


def label_fields(settings):
    """[(field, values)] of the model at the settings' path, sorted by field; [] when unreadable."""
    try:
        meta = runtime.model_meta(bpy.path.abspath(settings.model_path))
    except runtime.VmdmUnavailable:
        return []
    return sorted(meta["labels"].items())[:MAX_LABEL_FIELDS]


def _label_items(slot):
    def items(self, context):
        fields = label_fields(self)
        key = (self.model_path, slot, tuple((f, tuple(v)) for f, v in fields))
        if key not in _items_keepalive:
            out = [(ANY, "any", "Unconditioned: the model chooses", 0)]
            if slot < len(fields):
                field, values = fields[slot]
                # Stable numbers: the .blend stores the number, so keep it tied to the vocabulary order.
                out += [(v, v, f"{field} = {v}", i + 1) for i, v in enumerate(values)]
            _items_keepalive[key] = out
        return _items_keepalive[key]

    return items


def _prefs_changed(self, context):
    runtime.forget_import_failure()


def bone_map_items(self, context):
    from . import retarget_rig

    presets = retarget_rig.bone_map_presets()
    key = ("bone_maps", tuple(presets.items()))  # a saved preset makes a new list (the old stays alive)
    if key not in _items_keepalive:
        out = [("auto", "Auto-detect", "The preset that fits the target's bone names, else the automatic map "
                                       "(bone names and the chains from the hips)")]
        out += [(name, name.replace("_", " ").title(), path) for name, path in presets.items()]
        _items_keepalive[key] = out
    return _items_keepalive[key]


def _is_armature(self, obj):
    return obj.type == "ARMATURE"


def _root_motion_items():
    from .root_motion import MODES

    return MODES


def _engine_items():
    from .root_motion import ENGINES

    return ENGINES


class VMDM_PG_settings(bpy.types.PropertyGroup):
    model_path: StringProperty(name="Model", subtype="FILE_PATH", default=runtime.DEFAULT_MODEL_PATH,
                               description="A vMDM checkpoint (checkpoint.pt written by 'vmdm train')")
    label_0: EnumProperty(name="Label 1", items=_label_items(0),
                          description="The value of the model's first label field (content, style, ...) the "
                                      "motions are made with; any: unconditioned")
    label_1: EnumProperty(name="Label 2", items=_label_items(1),
                          description="The value of the model's second label field (content, style, ...) the "
                                      "motions are made with; any: unconditioned")
    label_2: EnumProperty(name="Label 3", items=_label_items(2),
                          description="The value of the model's third label field (content, style, ...) the "
                                      "motions are made with; any: unconditioned")
    label_3: EnumProperty(name="Label 4", items=_label_items(3),
                          description="The value of the model's fourth label field (content, style, ...) the "
                                      "motions are made with; any: unconditioned")
    length: FloatProperty(name="Length", default=0.0, min=0.0, max=600.0, soft_max=60.0, step=50, precision=2,
                          unit="TIME_ABSOLUTE",
                          description="Seconds per motion (0 = the model's window, 2.1 s at 30 fps); longer motions "
                                      "are made in overlapping windows.  Follow Path uses it too")
    schedule: StringProperty(name="Schedule", default="",
                             description="Labels changing over time: SECONDS:field=value[;field=value],... e.g. "
                                         "0:content=walk,4:content=run,7:content=kick (empty: the labels above "
                                         "throughout).  The fields it names override the labels above")
    sampler: EnumProperty(name="Sampler", default="ddim", items=[
        ("ddim", "DDIM", "Few steps (Steps below), deterministic with eta 0"),
        ("ddpm", "DDPM", "Ancestral sampling with all 1000 steps (slow)"),
    ])
    steps: IntProperty(name="Steps", default=50, min=1, max=1000, description="DDIM denoising steps")
    guidance: FloatProperty(name="Guidance", default=1.0, min=0.0, soft_max=10.0,
                            description="Classifier-free guidance scale (1 = conditional only)")
    precision: EnumProperty(name="Precision", default="auto", items=[
        ("auto", "Auto", "BF16 where this CPU multiplies bfloat16 natively (AVX-512-BF16 or AMX), FP32 elsewhere"),
        ("fp32", "FP32", "Full precision"),
        ("bf16", "BF16", "Network products in bfloat16: about twice as fast on CPUs with AVX-512-BF16 or AMX"),
    ])
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="Variation i draws the noise of (seed, i); two seeds share no variation")
    smooth_auto: BoolProperty(name="Model's Smoothing", default=True,
                              description="Smooth as the model's evaluation chose (its stored filter sigma); "
                                          "off: the Smoothing value beside it")
    smooth: FloatProperty(name="Smoothing", default=1.0, min=0.0, soft_max=5.0,
                          description="Temporal Gaussian filter sigma in frames (0 = off)")
    foot_lock: BoolProperty(name="Foot Lock", default=True,
                            description="Pin feet in contact with the floor (leg IK) so they do not slide; "
                                        "keys and kept joints are never changed")
    num: IntProperty(name="Variations", default=1, min=1, soft_max=16, description="Motions to generate, one Action each")
    bone_map: EnumProperty(name="Bone Map", items=bone_map_items,
                           description="How SMPL joints map to the target rig's bones")
    retarget_twist: BoolProperty(name="Transfer Twist", default=False,
                                 description="Also copy each bone's twist about its own axis from SMPL (head turns, "
                                             "forearm roll); off: only bone directions, twist follows the parent")
    retarget_plant_feet: BoolProperty(name="Plant Feet", default=True,
                                      description="Hold the feet still where the SMPL rig's feet touch the floor "
                                                  "(contacts as vmdm.foot_contacts finds them; leg IK on your rig), "
                                                  "so other leg proportions do not make them slide")
    add_mannequin: BoolProperty(name="Mannequin", default=True,
                                description="Give new SMPL rigs a mannequin body (one rigid part per bone), so the "
                                            "motion can be seen and rendered.  The + beside it gives the selected "
                                            "SMPL rigs one")
    add_ground: BoolProperty(name="Ground Plane", default=True,
                             description="With a new SMPL rig, add a checkered ground plane at the motions' floor "
                                         "(z = 0), once per scene")
    frame_new_rig: BoolProperty(name="Frame New Rig", default=True,
                                description="After Generate, move the 3D view to show the new rig when it is "
                                            "outside the view (the view's direction is kept)")
    retarget_source: PointerProperty(name="SMPL Rig", type=bpy.types.Object, poll=_is_armature,
                                     description="The SMPL armature whose action is transferred (empty: the selected SMPL rig)")
    loop: BoolProperty(name="Loop", default=False,
                       description="Make cyclic motions: the last frame flows into the first (inpainted over the wrap), "
                                   "baked as a cyclic action (Cycles modifiers) that plays on for ever")
    loop_travel: EnumProperty(name="Loop Root", default="TRAVELLING", items=[
        ("TRAVELLING", "Travelling", "The root travels on uniformly, cycle after cycle (walks, runs)"),
        ("IN_PLACE", "In Place", "The loop comes back to its spot (waves, dances, idles)"),
    ])
    takes_layout: EnumProperty(name="Takes", default="SIDE_BY_SIDE", items=[
        ("SIDE_BY_SIDE", "Side by Side", "With Variations > 1, each take on its own labelled rig, in a row along X; "
                                         "Keep This Take keeps the one you choose"),
        ("ACTIONS", "Actions", "All variations as Actions of one rig"),
    ])
    take_spacing: FloatProperty(name="Spacing", default=1.5, min=0.2, soft_max=10.0, unit="LENGTH",
                                description="Distance between the takes' rigs along X")
    take_target: PointerProperty(name="Keep Onto", type=bpy.types.Object, poll=_is_armature,
                                 description="The armature Keep This Take bakes the chosen take onto: an SMPL rig, or "
                                             "your own (retargeted with the Bone Map); empty: the take's rig stays")
    root_motion: EnumProperty(name="Root Motion", default="NONE", items=_root_motion_items(),
                              description="How the FBX export carries the travel (root_motion.py)")
    engine: EnumProperty(name="Engine", default="DEFAULT", items=_engine_items(),
                         description="The FBX export's axes and units")

    def rig_options(self):
        """Keyword arguments for rig.create_smpl_rig from these settings."""
        return dict(mannequin=self.add_mannequin, ground=self.add_ground)

    def frame_count(self, meta):
        """Frames per motion at the model's rate from ``length``; 0 = the model's window."""
        return int(round(self.length * meta["fps"])) if self.length > 0 else 0

    def labels(self):
        """{field: value} of the chosen labels ('any' ones left out)."""
        out = {}
        for slot, (field, values) in enumerate(label_fields(self)):
            value = getattr(self, f"label_{slot}")
            if value and value != ANY:
                out[field] = value
        return out


class VMDM_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = runtime.ADDON_PACKAGE

    vmdm_python_path: StringProperty(
        name="vmdm python path", subtype="DIR_PATH", default=runtime.DEFAULT_VMDM_PATH, update=_prefs_changed,
        description="Folder that contains the vmdm package (the build's python folder, <repo>/build/python)")

    engine: EnumProperty(
        name="Engine", default="AUTO", update=_prefs_changed,
        items=[("AUTO", "Auto", "In Blender when the vmdm module imports here, else a separate process"),
               ("IN_BLENDER", "In Blender", "vmdm imported into Blender's Python; sampling in a thread"),
               ("PROCESS", "Separate Process", "vmdm sample run as a child process (any Blender Python; an engine "
                                               "crash cannot take Blender down)")],
        description="Where motions are sampled (engine.py)")
    vmdm_cli: StringProperty(
        name="vmdm executable", subtype="FILE_PATH", default="", update=_prefs_changed,
        description="The vmdm command for the separate-process engine (empty: $VMDM_CLI, the extension's bundle/bin/vmdm or <repo>/build/bin/vmdm, PATH)")
    keep_engine_loaded: BoolProperty(
        name="Keep Engine Loaded", default=False,
        description="Separate process: start a private 'vmdm serve' at the first generation, so later ones skip "
                    "the engine's start-up (it stops with Blender, or after 30 idle minutes)")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "vmdm_python_path")
        layout.prop(self, "engine")
        col = layout.column()
        col.prop(self, "vmdm_cli")
        col.prop(self, "keep_engine_loaded")
        ok, msg = runtime.vmdm_status()
        layout.label(text=msg if ok else "vmdm not found (see the vMDM panel)", icon="CHECKMARK" if ok else "ERROR")
        if not os.path.isdir(bpy.path.abspath(self.vmdm_python_path)):
            layout.label(text="This folder does not exist.", icon="ERROR")


classes = (VMDM_PG_settings, VMDM_AddonPreferences)


def register_props():
    bpy.types.Scene.vmdm = PointerProperty(type=VMDM_PG_settings)


def unregister_props():
    del bpy.types.Scene.vmdm
