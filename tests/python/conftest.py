"""Shared pytest fixtures: the build's python dir on sys.path and the ../shared data."""
import atexit
import os
import pathlib
import re
import shutil
import sys
import tempfile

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


class Blender:
    """One Blender that the add-on checks (tests/blender/*.py) run in: Debian's, as
    `blender -b --python SCRIPT -- ARGS`, or PyPI's bpy (Blender as a Python module) in a venv that
    scripts/setup_bpy.sh makes, as `VENV/bin/python tests/blender/bpy_main.py SCRIPT -- ARGS`.  `name` is the test id
    (blender-3.4.1, bpy-4.5.18); `skip` says why this one is not there (then it is not run)."""

    def __init__(self, name, exe, module, skip=None):
        self.name, self.exe, self.module, self.skip = name, exe, module, skip
        self.version = tuple(int(x) for x in re.findall(r"\d+", name)[:3])
        self._user = None

    def __repr__(self):
        return self.name

    def command(self, script, *args):
        if self.module:  # bpy_main.py: as `python SCRIPT`, without bpy's exit (which can hang)
            return [self.exe, str(ROOT / "tests" / "blender" / "bpy_main.py"), str(script), "--", *map(str, args)]
        return [self.exe, "-b", "--factory-startup", "-noaudio", "--python-exit-code", "1",
                "--python", str(script), "--", *map(str, args)]

    def env(self, base=None, pythonpath=(BUILD_PY, ROOT / "addon")):
        """The environment of a run: `pythonpath` before PYTHONPATH; for bpy, a fresh user folder
        (BLENDER_USER_RESOURCES: config, scripts, extensions), which is what --factory-startup gives
        Debian's Blender."""
        env = dict(os.environ if base is None else base)
        env["PYTHONPATH"] = os.pathsep.join([*map(str, pythonpath), env.get("PYTHONPATH", "")])
        if self.module and "BLENDER_USER_RESOURCES" not in env:
            if self._user is None:  # one per session, removed at its end
                self._user = tempfile.mkdtemp(prefix=f"vmdm-{self.name}-user-")
                atexit.register(shutil.rmtree, self._user, True)
            env["BLENDER_USER_RESOURCES"] = self._user
        return env


BPY_SERIES = ("4.5", "5.0")  # scripts/setup_bpy.sh pins the exact versions


def _find_blenders():
    """Debian's Blender and the bpy venvs, each a Blender (with `skip` set when it is missing)."""
    import subprocess

    out = []
    exe = shutil.which("blender")
    if exe is None:
        out.append(Blender("blender", None, False, "blender not installed (make deps installs it)"))
    else:
        first = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60).stdout.split("\n")[0]
        out.append(Blender("blender-" + first.split()[-1], exe, False))  # "Blender 3.4.1"
    for series in BPY_SERIES:
        venv = ROOT / ".cache" / f"venv-bpy-{series}"
        stamps = sorted(venv.glob(".bpy-*"))
        if stamps:
            out.append(Blender("bpy-" + stamps[-1].name[len(".bpy-"):], str(venv / "bin" / "python"), True))
        else:
            failed = ROOT / ".cache" / f"setup-bpy-{series}.failed"  # the set-up's error (no network?)
            why = " ".join(failed.read_text().split())[-400:] if failed.is_file() else "not set up"
            out.append(Blender(f"bpy-{series}", None, True,
                               f"bpy {series} unavailable ({why}); `sh scripts/setup_bpy.sh {series}` installs it"))
    return out


_blenders = None


def pytest_generate_tests(metafunc):
    """Tests taking `any_blender` run once in each Blender (ids [blender-3.4.1], [bpy-4.5.18], ...)."""
    global _blenders
    if "any_blender" in metafunc.fixturenames:
        if _blenders is None:
            _blenders = _find_blenders()
        metafunc.parametrize("any_blender", _blenders, ids=[b.name for b in _blenders], indirect=True, scope="session")


@pytest.fixture(scope="session")
def any_blender(request):
    b = request.param
    if b.skip:
        pytest.skip(f"SKIPPED in {b.name}: {b.skip}")
    return b


@pytest.fixture(scope="session")
def blender():
    """Debian's Blender (the checks that stay on one Blender)."""
    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("SKIPPED: blender not installed (make deps installs it)")
    return Blender("blender", exe, False)


def run_blender(blender, script, *args, timeout=600, env=None):
    """Runs a check script in ``blender`` (a Blender) with the build's package and the add-on importable
    (``env``: variables to set, e.g. VMDM_ENGINE=process for the separate-process engine)."""
    import subprocess

    proc = subprocess.run(blender.command(script, *args), capture_output=True, text=True, timeout=timeout,
                          env=dict(blender.env(), **(env or {})))
    if proc.returncode != 0:
        raise AssertionError(f"{blender.name} failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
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
