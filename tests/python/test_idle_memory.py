"""Idle memory between Python calls (issue 27). The caching CPU allocator keeps freed blocks of 64 KiB
and more for reuse within a call; inside Blender, which stays open for hours, nothing may stay idle
after fk, foot_lock, retarget or the evaluator return (sample() and train() already gave it back)."""
import numpy as np
import pytest

import vmdm
from conftest import run_vmdm


@pytest.fixture(scope="module")
def evaluator_file(bandai_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("idle_memory") / "eval.pt"
    run_vmdm("train-evaluator", "--data", bandai_data, "--out", out, "--steps", "2", "--quiet")
    return out


def test_no_idle_blocks_after_fk_foot_lock_retarget_and_the_evaluator(tmp_path, evaluator_file, bandai_data):
    if not vmdm.cpu_allocator_stats()["installed"]:
        pytest.skip("SKIPPED: VMDM_CPU_ALLOCATOR=system (no caching allocator to test)")
    rng = np.random.default_rng(0)
    poses = rng.normal(0, 0.3, (4, 300, 24, 3))  # four 10 s motions: blocks well over 64 KiB
    trans = np.cumsum(rng.normal(0, 0.01, (4, 300, 3)), axis=1) + [0, 0.9, 0]
    bvh = tmp_path / "clip.bvh"
    vmdm.write_bvh(bvh, poses[0], trans[0], 30.0)
    evaluator = vmdm.load_evaluator(evaluator_file)
    windows = np.load(bandai_data)["positions"][:32]
    calls = {
        "fk": lambda: vmdm.fk(poses, trans),
        "foot_lock": lambda: vmdm.foot_lock(poses, trans, 30.0),
        "retarget": lambda: vmdm.retarget(bvh, "smpl"),
        "evaluator": lambda: evaluator.classify(windows),
    }
    vmdm.release_cached_memory()
    for round_ in range(2):
        for name, call in calls.items():
            misses = vmdm.cpu_allocator_stats()["misses"]
            call()
            s = vmdm.cpu_allocator_stats()
            assert s["misses"] > misses, f"{name}: made no large block (the test would prove nothing)"
            assert s["cached_bytes"] == 0, f"{name} (round {round_}) left {s['cached_bytes']} idle bytes cached"
