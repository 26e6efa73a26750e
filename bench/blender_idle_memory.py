"""Blender's resident memory after 50 mixed vMDM API calls (issue 27): fk, foot_lock, retarget and the
evaluator, through the `vmdm` package with the add-on enabled, as a script or the add-on calls them.

    PYTHONPATH=build/python:addon blender -b --factory-startup -noaudio --python bench/blender_idle_memory.py -- \
        EVALUATOR.pt TRAINING_DATA.npz CLIP.bvh [OUT.json]

Prints (and writes) JSON: VmRSS after start-up with the add-on, after the 50 calls, the peak (VmHWM),
and the caching allocator's idle bytes at the end. The numbers in README "Reliability" come from it.
"""
import json
import sys

import addon_utils
import numpy as np


def rss_mib(field="VmRSS"):
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main():
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    evaluator_path, data_path, bvh_path = args[:3]
    out_path = args[3] if len(args) > 3 else None
    addon_utils.enable("vmdm_blender", default_set=True)
    import vmdm

    rng = np.random.default_rng(0)
    poses = rng.normal(0, 0.3, (4, 300, 24, 3))  # four 10 s motions at 30 fps
    trans = np.cumsum(rng.normal(0, 0.01, (4, 300, 3)), axis=1) + [0, 0.9, 0]
    evaluator = vmdm.load_evaluator(evaluator_path)
    windows = np.load(data_path)["positions"][:64]
    calls = [
        ("fk", lambda: vmdm.fk(poses, trans)),
        ("foot_lock", lambda: vmdm.foot_lock(poses, trans, 30.0)),
        ("retarget", lambda: vmdm.retarget(bvh_path, "bandai-namco")),
        ("evaluator", lambda: evaluator.classify(windows)),
    ]
    start = rss_mib()
    for i in range(50):
        calls[i % len(calls)][1]()
    report = {
        "calls": 50,
        "rss_start_mib": round(start, 1),
        "rss_after_mib": round(rss_mib(), 1),
        "rss_peak_mib": round(rss_mib("VmHWM"), 1),
        "cached_bytes_after": vmdm.cpu_allocator_stats()["cached_bytes"],
        "allocator_installed": vmdm.cpu_allocator_stats()["installed"],
    }
    print("BLENDER_IDLE_MEMORY " + json.dumps(report))
    if out_path:
        json.dump(report, open(out_path, "w"), indent=1)


main()
