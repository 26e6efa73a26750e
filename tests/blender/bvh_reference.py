"""Blender side of the BVH reader/writer reference test (run by tests/python/test_io_blender_reference.py).

Usage: blender -b --python bvh_reference.py -- SPEC.json OUT.json
SPEC.json: [{"key": str, "path": str, "frames": [0-based BVH frame indices]}, ...]
OUT.json: {"<key>/<mode>": {"names": [...], "heads": (n_frames, J, 3), "tails": (n_frames, J, 3)}} in
Blender's world (Z up) and the file's units, for mode NATIVE and QUATERNION.

Each file is imported with Blender's own importer (io_anim_bvh) at its defaults (global_scale 1,
axis_forward '-Z', axis_up 'Y'), once with rotate_mode 'NATIVE' (the default: Euler curves in the
file's order) and once with 'QUATERNION', so these positions are an independent reference for
vMDM's reader: nothing from vMDM is used here. The importer keys BVH frame i at scene frame 1 + i;
positions are those of the depsgraph-evaluated armature.
"""
import builtins
import json
import sys

import bpy

# Debian's Blender 3.4 importer opens files with mode 'rU', which Python 3.11 rejects (SPEC §8).
_open = builtins.open


def _open_without_u(file, mode="r", *args, **kwargs):
    if isinstance(mode, str):
        mode = mode.replace("U", "")
    return _open(file, mode, *args, **kwargs)


builtins.open = _open_without_u

argv = sys.argv[sys.argv.index("--") + 1:]
spec = json.load(_open(argv[0]))
out = {}
for item, mode in [(item, mode) for item in spec for mode in ("NATIVE", "QUATERNION")]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.import_anim.bvh(filepath=item["path"], global_scale=1.0, axis_forward="-Z", axis_up="Y",
                                     rotate_mode=mode, update_scene_duration=True)
    assert result == {"FINISHED"}, result
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    names = [b.name for b in arm.pose.bones]
    heads, tails = [], []
    for f in item["frames"]:
        bpy.context.scene.frame_set(1 + f)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        arm_eval = arm.evaluated_get(depsgraph)
        mw = arm_eval.matrix_world
        heads.append([list(mw @ arm_eval.pose.bones[n].head) for n in names])
        tails.append([list(mw @ arm_eval.pose.bones[n].tail) for n in names])
    out[item["key"] + "/" + mode] = {"names": names, "heads": heads, "tails": tails}
    print("bvh_reference:", item["key"], mode, len(names), "bones,", len(item["frames"]), "frames")

json.dump(out, _open(argv[1], "w"))
print("bvh_reference: wrote", argv[1])
