"""The CUDA build (`make cuda-build`: PyPI's CUDA LibTorch 2.x, build-torch2/) on a machine without a
GPU (issue 28): it was compiled and linked with NCCL, its CLI runs on the CPU, and every way of
asking it for the GPU that cannot work here is refused by name before any work starts. The same
binary on a GPU machine is exercised by scripts/gpu_check.sh."""
import os
import pathlib
import subprocess

import numpy as np
import pytest

from conftest import ROOT, VMDM as VMDM_DEBIAN

BUILD = pathlib.Path(os.environ.get("VMDM_TORCH2_BUILD", ROOT / "build-torch2"))
VMDM = BUILD / "bin" / "vmdm"
MODEL = ROOT / "models" / "default.pt"

pytestmark = pytest.mark.skipif(not VMDM.exists(), reason=f"no CUDA build at {BUILD} (make cuda-build)")


def gpu_visible():
    return subprocess.run(["sh", "-c", "nvidia-smi -L 2>/dev/null | grep -q '^GPU'"]).returncode == 0


def vmdm(*args, env_extra=None):
    env = dict(os.environ, VMDM_SERVER="off", **(env_extra or {}))
    return subprocess.run([str(VMDM), *map(str, args)], capture_output=True, text=True, timeout=300, env=env)


def test_it_is_the_cuda_libtorch_with_nccl():
    p = vmdm("--version")
    assert p.returncode == 0, p.stderr
    # "vmdm 0.1.0 (LibTorch 2.16.0; distributed: nccl)": NCCL is compiled in only against a CUDA LibTorch
    assert "LibTorch 2." in p.stdout and "nccl" in p.stdout, p.stdout


def test_it_samples_on_the_cpu_as_the_debian_build_does(tmp_path):
    """The same seed through both builds: the 2.x build takes ATen's products where Debian's calls
    oneDNN directly, so only float rounding may differ (measured: 4e-7 rad, 3e-7 m)."""
    if not MODEL.exists():
        pytest.skip("needs models/default.pt")
    args = ["sample", "--model", MODEL, "--num", "2", "--steps", "4", "--seed", "3", "--no-progress", "--out"]
    p = vmdm(*args, tmp_path / "torch2.npz")
    assert p.returncode == 0, p.stderr
    q = subprocess.run([str(VMDM_DEBIAN), *map(str, args), tmp_path / "debian.npz"], capture_output=True, text=True,
                       timeout=300, env=dict(os.environ, VMDM_SERVER="off"))
    assert q.returncode == 0, q.stderr
    a, b = np.load(tmp_path / "torch2.npz"), np.load(tmp_path / "debian.npz")
    assert a["poses"].shape == (2, 64, 24, 3)
    np.testing.assert_allclose(a["poses"], b["poses"], atol=1e-4)
    np.testing.assert_allclose(a["trans"], b["trans"], atol=1e-4)


@pytest.mark.skipif(gpu_visible(), reason="this machine has a GPU: --device cuda may run")
@pytest.mark.parametrize("device", ["cuda", "cuda:0", "cuda:1"])
def test_cuda_without_a_gpu_is_refused_by_name(tmp_path, device):
    if not MODEL.exists():
        pytest.skip("needs models/default.pt")
    p = vmdm("sample", "--model", MODEL, "--num", "1", "--steps", "2", "--device", device, "--no-progress",
             "--out", tmp_path / "a.npz")
    assert p.returncode == 1, p.stdout + p.stderr
    # a CUDA build says that no GPU is visible (not that it lacks CUDA, as Debian's build does)
    assert f"--device {device}: no CUDA GPU is visible" in p.stderr and "--device cpu" in p.stderr, p.stderr
    assert not (tmp_path / "a.npz").exists()


def test_nccl_selection(bandai_data, tmp_path):
    """--dist-backend: nccl needs --device cuda; auto on the CPU picks Gloo, which PyPI's LibTorch
    ships without headers, so this build says so instead of failing at the rendezvous."""
    launch = {"WORLD_SIZE": "2", "RANK": "0", "LOCAL_RANK": "0", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "29731"}
    for backend, words in [("nccl", "--dist-backend nccl needs --device cuda"), ("auto", "chose Gloo, which this build lacks")]:
        r = vmdm("train", "--data", bandai_data, "--out", tmp_path / f"run_{backend}", "--preset", "tiny", "--steps", "2",
                 "--device", "cpu", "--distributed", "--dist-backend", backend, "--no-progress", "--no-plot", env_extra=launch)
        assert r.returncode == 1 and words in r.stderr, r.stdout + r.stderr
