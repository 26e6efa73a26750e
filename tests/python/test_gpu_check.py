"""scripts/gpu_check.sh on a machine without a GPU (its CPU fallback): it trains, samples and
compares two loss curves with the existing build, checks that `--device cuda` is refused by name,
and prints one JSON object; bad arguments are refused before anything runs."""
import json
import os
import subprocess

import pytest

from conftest import ROOT, VMDM

SCRIPT = ROOT / "scripts" / "gpu_check.sh"


def run(*args, shared=None):
    env = dict(os.environ, VMDM_BUILD=str(VMDM.parent.parent))
    if shared:
        env["VMDM_SHARED"] = str(shared)
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=600, env=env)


def test_cpu_fallback_trains_samples_and_compares_losses(shared_dir):
    if not (shared_dir / "data" / "bandai-namco" / "dataset-1").is_dir():
        pytest.skip("SKIPPED: Bandai-Namco dataset-1 not found")
    if subprocess.run(["sh", "-c", "nvidia-smi -L 2>/dev/null | grep -q '^GPU'"]).returncode == 0:
        pytest.skip("SKIPPED: this machine has a GPU (the script then builds the CUDA path)")
    r = run("--preset", "tiny", "--steps", "6", "--samples", "3", shared=shared_dir)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["device"] == "cpu" and out["gpus"] == 0 and out["steps"] == 6
    assert out["steps_per_s"] > 0 and out["reference_steps_per_s"] > 0 and out["samples_per_s_whole_process"] > 0
    # 1 thread against all: another reduction order, the same curve within float noise
    assert out["loss_agrees"] and out["loss_relative_difference"] < 1e-4
    assert out["loss_last_half"] > 0
    assert out["cuda_refused_by_name"] is True
    assert out["nccl_2_ranks"] is None


@pytest.mark.parametrize("args, message", [(["--steps", "x"], "whole numbers"), (["--steps", "1"], "at least 2"),
                                           (["--bogus"], "unknown argument '--bogus'")])
def test_bad_arguments_are_refused(args, message):
    r = run(*args)
    assert r.returncode == 2
    assert message in r.stderr
