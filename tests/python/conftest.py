"""Shared pytest fixtures: the build's python dir on sys.path and the ../shared data."""
import os
import pathlib
import shutil
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
BUILD_PY = pathlib.Path(os.environ.get("VMDM_BUILD", ROOT / "build")) / "python"
if str(BUILD_PY) not in sys.path:
    sys.path.insert(0, str(BUILD_PY))


def _shared_dir():
    return pathlib.Path(os.environ.get("VMDM_SHARED", ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def root_dir():
    return ROOT


@pytest.fixture(scope="session")
def shared_dir():
    d = _shared_dir()
    if not (d / "data").is_dir():
        pytest.skip(f"SKIPPED: shared data not found at {d} (set VMDM_SHARED)")
    return d


@pytest.fixture(scope="session")
def blender():
    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("SKIPPED: blender not installed (make deps installs it)")
    return exe


def run_blender(blender_exe, script, *args, timeout=600):
    """Runs a Python script in headless Blender with the build's package importable."""
    import subprocess

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(BUILD_PY), str(ROOT / "addon"), env.get("PYTHONPATH", "")])
    cmd = [blender_exe, "-b", "--factory-startup", "-noaudio", "--python-exit-code", "1",
           "--python", str(script), "--", *map(str, args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    if proc.returncode != 0:
        raise AssertionError(f"blender failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return proc


# VMDM_CLI: another build's binary (`make test-sanitize` runs the CLI tests against build-sanitize).
VMDM = pathlib.Path(os.environ.get("VMDM_CLI", pathlib.Path(os.environ.get("VMDM_BUILD", ROOT / "build")) / "bin" / "vmdm"))


def run_vmdm(*args, check=True, timeout=600):
    """Runs the vmdm CLI; raises with its output when it fails (unless check=False)."""
    import subprocess

    p = subprocess.run([str(VMDM), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"vmdm {' '.join(map(str, args))} failed:\n{p.stdout}\n{p.stderr}")
    return p


TINY_MODEL_STEPS = 20


@pytest.fixture(scope="session")
def bandai_data(shared_dir, tmp_path_factory):
    """Bandai-Namco dataset-1 prepared by `vmdm prepare` (labels content and style), once per session."""
    out = tmp_path_factory.mktemp("bandai_data") / "data.npz"
    run_vmdm("prepare", "--source", "bandai-namco", "--input", shared_dir / "data" / "bandai-namco" / "dataset-1",
             "--out", out, "--no-progress")
    return out


@pytest.fixture(scope="session")
def tiny_model(bandai_data, tmp_path_factory):
    """A tiny rp6jr checkpoint trained TINY_MODEL_STEPS steps on bandai_data: RUN/checkpoint.pt, log, plot."""
    run_dir = tmp_path_factory.mktemp("tiny_model") / "run"
    run_vmdm("train", "--data", bandai_data, "--out", run_dir, "--rep", "rp6jr", "--preset", "tiny",
             "--steps", TINY_MODEL_STEPS, "--batch", "8", "--no-progress")
    return run_dir / "checkpoint.pt"
