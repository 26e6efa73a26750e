"""vMDM for Blender: generate human motion with a vMDM model, bake it onto an SMPL armature,
retarget BVH clips and SMPL actions onto other rigs, export FBX / .blend.

Layout (as Blender's io_anim_bvh): this file registers; props.py (settings), operators.py
(``bpy.ops.vmdm.*``), panel.py (sidebar tab "vMDM"), rig.py (the SMPL armature), mannequin.py
(its body mesh), stage.py (ground plane, camera, preview render settings), bake.py (Motion ->
Action), retarget_rig.py (SMPL action -> any armature), bone_automap.py (bone maps
for rigs no preset knows), export.py (FBX, .blend), api.py
(``vmdm_blender.api`` for scripts), compat.py (F-curves across Blender versions), runtime.py
(finding the vmdm module and models, choosing the engine), engine.py (the engine as a separate
process: ``vmdm sample``), npgeom.py (numpy geometry for that mode).
"""

bl_info = {
    "name": "vMDM",
    "author": "vMDM project",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > vMDM",
    "description": "Human-motion diffusion: generate, bake, retarget and export motions",
    "doc_url": "",
    "category": "Animation",
}

if "bpy" in locals():  # "Reload Scripts" (F8): reload the sub-modules too, dependencies first
    import importlib
    import sys

    for _name in ("runtime", "npgeom", "engine", "compat", "stage", "mannequin", "rig", "bake", "bone_automap", "retarget_rig", "export", "api", "props", "operators", "panel"):
        if f"{__name__}.{_name}" in sys.modules:
            importlib.reload(sys.modules[f"{__name__}.{_name}"])

import bpy  # noqa: E402

from . import operators, panel, props  # noqa: E402  (api, bake, rig ... load when used)

classes = props.classes + operators.classes + panel.classes


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    props.register_props()


def unregister():
    import sys

    engine = sys.modules.get(f"{__name__}.engine")
    if engine is not None:
        engine.stop_server()  # the separate-process engine's resident server, if it runs
    props.unregister_props()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
