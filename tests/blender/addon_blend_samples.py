"""Blender side of test_addon.py::test_blend_samples_open_and_are_small: opens each sample and lists
its armatures and actions.  Usage: blender -b --python addon_blend_samples.py -- OUT.json FILE.blend..."""
import json
import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1:]
out_path, files = args[0], args[1:]
result = {}
for f in files:
    bpy.ops.wm.open_mainfile(filepath=f)
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    result[f] = dict(armatures=[o.name for o in arms], actions=[a.name for a in bpy.data.actions],
                     animated_armatures=sum(1 for o in arms if o.animation_data and o.animation_data.action))
json.dump(result, open(out_path, "w"), indent=1)
