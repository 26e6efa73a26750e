"""Blender side of test_addon.py::test_addon_installs_and_finds_vmdm: the add-on enabled the way
Preferences > Add-ons does it (addon_utils, from a scripts folder where it is symlinked), with
nothing about vmdm on PYTHONPATH.

Usage: blender -b --python addon_find_vmdm.py -- OUT.json [VMDM_PYTHON_PATH_PREFERENCE]
With a preference given (a wrong folder), vmdm must not import: with VMDM_ENGINE=blender the
operators must say so; with Auto (the default) the engine runs as a separate process (engine.py).
"""
import json
import sys

import bpy  # first: bpy as a Python module puts Blender's own modules (addon_utils) on sys.path
import addon_utils

args = sys.argv[sys.argv.index("--") + 1:]
out_path, pref = args[0], (args[1] if len(args) > 1 else None)
mod = addon_utils.enable("vmdm_blender", default_set=True, handle_error=None)
result = {"enabled": mod is not None, "addon_file": getattr(mod, "__file__", None)}
from vmdm_blender import runtime  # noqa: E402

prefs = bpy.context.preferences.addons["vmdm_blender"].preferences
result["default_pref"] = prefs.vmdm_python_path
if pref is not None:
    prefs.vmdm_python_path = pref
else:  # bpy keeps a user folder per test session, whose saved preferences an earlier run may have set
    prefs.property_unset("vmdm_python_path")
    result["default_pref"] = prefs.vmdm_python_path
ok, msg = runtime.vmdm_status()
result.update(vmdm_ok=ok, message=msg, engine_mode=runtime.engine_mode() if ok else None)
if ok and result["engine_mode"] == "IN_BLENDER":
    import vmdm

    result["vmdm_file"] = vmdm._core.__file__
try:
    bpy.ops.vmdm.create_smpl_rig()
    result["create_rig"] = "FINISHED"
except RuntimeError as e:
    result["create_rig"] = str(e)
result["vmdm_imported"] = "vmdm" in sys.modules
result["bl_info_blender"] = list(mod.bl_info["blender"]) if mod else None
json.dump(result, open(out_path, "w"), indent=1)
print(result)
