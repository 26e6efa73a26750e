"""Blender side of test_addon.py::test_bake_speed: time bake.bake for 64 frames x 24 bones.

Usage: blender -b --python addon_speed.py -- OUT.json
The motion is random (timing does not depend on the values); each repeat makes a new Action on
the same rig, as Generate does.  Reported: median and best of the repeats, in milliseconds.
"""
import json
import sys
import time

import bpy
import numpy as np

import vmdm

from vmdm_blender import bake, compat, rig as rigmod

out_path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.wm.read_factory_settings(use_empty=True)
rig = rigmod.create_smpl_rig()
rng = np.random.default_rng(0)
motion = vmdm.Motion(poses=rng.normal(scale=0.5, size=(64, 24, 3)), trans=rng.normal(size=(64, 3)), fps=30.0)
bake.bake(motion, rig)  # warm-up: first use imports and caches
times = []
for _ in range(20):
    t = time.perf_counter()
    bake.bake(motion, rig)
    times.append((time.perf_counter() - t) * 1000.0)
keys = sum(len(fc.keyframe_points) for fc in compat.all_fcurves(rig.animation_data.action))
result = dict(median_ms=float(np.median(times)), best_ms=float(min(times)), repeats=len(times), keys_per_bake=keys)
json.dump(result, open(out_path, "w"))
print(f"bake speed: 64 frames x 24 bones ({keys} keys): median {result['median_ms']:.2f} ms, best {result['best_ms']:.2f} ms")
