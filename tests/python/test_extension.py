"""`make extension` (scripts/build_extension.py): the linux-x64 extension zip, built by Blender's own
builder from the bpy 5.0 wheel, installed into a fresh bpy 5.0 user folder and used there with
nothing of the repository on sys.path (tests/blender/extension_install.py)."""
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile

import pytest

from conftest import ROOT

VENV = str(ROOT / ".cache" / "venv-bpy-{}" / "bin" / "python")


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory):
    """`make extension`'s script, run into a temporary folder: (zip path, seconds to build)."""
    builder = VENV.format("5.0")
    if not os.path.exists(builder):
        pytest.skip("SKIPPED: no bpy 5.0 venv (scripts/setup_bpy.sh 5.0) for Blender's extension builder")
    if shutil.which("patchelf") is None:
        pytest.skip("SKIPPED: patchelf not installed (make deps installs it)")
    out = tmp_path_factory.mktemp("ext")
    t0 = time.time()
    build = subprocess.run([sys.executable, str(ROOT / "scripts" / "build_extension.py"), "--out", str(out),
                            "--blender-python", builder], capture_output=True, text=True, timeout=900)
    seconds = time.time() - t0
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    print("\n".join(line for line in build.stdout.splitlines() if line.startswith("build_extension:")))
    [zip_path] = out.glob("vmdm_blender-*-linux_x64.zip")
    return zip_path, seconds


def test_extension_zip_contents(extension_zip):
    """The zip holds the add-on, vmdm with _core, the vmdm CLI, libvmdm_core and LibTorch's closure
    (RPATH $ORIGIN, ldd-checked by the build in an empty environment) and the default model, for linux-x64."""
    zip_path, seconds = extension_zip
    size = zip_path.stat().st_size
    with zipfile.ZipFile(zip_path) as zf:
        names = set(zf.namelist())
        manifest = zf.read("blender_manifest.toml").decode()
        unpacked = sum(i.file_size for i in zf.infolist())
    assert {"__init__.py", "runtime.py", "bundle/lib/libtorch_cpu.so.1.13", "bundle/lib/libvmdm_core.so",
            "bundle/bin/vmdm", "bundle/bin/vmdm-core",
            "bundle/models/default.pt", "bundle/python/vmdm/__init__.py"} <= names
    assert [n for n in names if n.startswith("bundle/python/vmdm/_core.cpython-311")]
    assert not [n for n in names if "__pycache__" in n or n.startswith("bundle/lib/libopencv")]
    assert 'platforms = ["linux-x64"]' in manifest
    assert size < 150 * 2**20  # 80 MiB when written (README, "Extension")
    print(f"extension zip {size / 2**20:.1f} MiB ({unpacked / 2**20:.0f} MiB installed, {len(names)} files), "
          f"built in {seconds:.0f} s")


@pytest.mark.parametrize("series", ["5.0", "4.5"])
def test_extension_zip_installs_and_bakes(extension_zip, series, tmp_path):
    """bpy installs the zip into a fresh user folder with extensions.package_install_files into
    user_default, enables it, and Generate Motion and api.generate + api.bake make actions with
    keys, with the module, libraries and model from inside the installed extension and nothing of
    the repository on sys.path (5.0 is the issue's; 4.5 LTS runs the same when its venv is there)."""
    python = VENV.format(series)
    if not os.path.exists(python):
        pytest.skip(f"SKIPPED: no bpy {series} venv (scripts/setup_bpy.sh {series})")
    zip_path, _ = extension_zip
    script = tmp_path / "extension_install.py"  # a copy: sys.path[0] is then not tests/blender
    shutil.copyfile(ROOT / "tests" / "blender" / "extension_install.py", script)
    (tmp_path / "user").mkdir()
    (tmp_path / "home").mkdir()
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path / "home"), "BLENDER_USER_RESOURCES": str(tmp_path / "user")}
    env.update({k: os.environ[k] for k in ("OPENBLAS_CORETYPE", "OMP_WAIT_POLICY", "TMPDIR") if k in os.environ})
    result_path = tmp_path / "result.json"
    t0 = time.time()
    proc = subprocess.run([python, "-I", str(script), str(zip_path), str(result_path), str(ROOT),
                           os.path.realpath(ROOT / "build"), os.path.realpath(ROOT / "addon"),
                           os.path.realpath(ROOT / "python")],
                          capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    run_seconds = time.time() - t0
    assert result_path.exists(), proc.stdout[-4000:] + proc.stderr[-4000:]
    result = json.loads(result_path.read_text())
    assert "error" not in result, result["error"]
    failed = {k: v for k, v in result["checks"].items() if not v["ok"]}
    assert not failed, json.dumps(failed, indent=1)
    checks = result["checks"]
    print(f"bpy {result['blender']}: installed and enabled in {result['install_seconds']:.1f} s, Generate Motion "
          f"(5 DDIM steps) {checks['generate_operator_bakes']['seconds']:.1f} s (model load included), api.generate "
          f"+ bake {checks['api_generate_and_bake']['seconds']:.1f} s ({checks['api_generate_and_bake']['keys']} "
          f"keys); {checks['libraries_from_the_extension']['loaded_from_bundle']} libraries mapped from the extension, "
          f"shared with the process: {checks['libraries_from_the_extension']['already_loaded_by_python']}; "
          f"separate-process engine (bundle/bin/vmdm) generate + bake "
          f"{checks['separate_process_engine_from_the_extension']['seconds']:.1f} s; whole run {run_seconds:.1f} s")
