"""Blender side of test_addon.py::test_extension_zip_installs_and_bakes: bpy 5.0 (a fresh user
folder, BLENDER_USER_RESOURCES) installs the `make extension` zip the way Preferences > Get
Extensions > Install from Disk does, enables it, and generates and bakes a motion with the
bundled module and model, with nothing of the repository on sys.path.

    VENV/bin/python -I COPY_OF_THIS_SCRIPT ZIP OUT.json FORBIDDEN_FOLDER...

Run as a copy outside the repository (so that sys.path[0] is not tests/blender), with -I (no
PYTHONPATH, no user site). Ends with os._exit (bpy can hang in a static destructor at exit, see
bpy_main.py) after writing OUT.json.
"""
import importlib
import importlib.util
import json
import os
import sys
import time
import traceback

zip_path, out_path, *forbidden = sys.argv[1:]
forbidden = [os.path.realpath(f) for f in forbidden]
result = {"checks": {}}


def check(name, ok, **info):
    result["checks"][name] = dict(ok=bool(ok), **info)


def under(path, root):
    path = os.path.realpath(path)
    return path == root or path.startswith(root + os.sep)


def mapped_files():
    return {line.split()[-1] for line in open("/proc/self/maps") if ".so" in line.split()[-1]}


def soname_of(path):
    """libz.so.1.2.13 -> libz.so.1 (the name a DT_NEEDED asks for), by the file's soname."""
    import subprocess

    out = subprocess.run(["readelf", "-d", path], capture_output=True, text=True).stdout
    return next((w.strip("[]") for line in out.splitlines() if "(SONAME)" in line for w in line.split()[-1:]),
                os.path.basename(path))


def leaks():
    """sys.path entries inside the repository, its build or its add-on (Blender's venv excepted)."""
    venv = os.path.realpath(sys.prefix)
    return [p for p in sys.path if p and any(under(p, f) for f in forbidden) and not under(p, venv)]


try:
    check("vmdm_not_importable_before", importlib.util.find_spec("vmdm") is None
          and importlib.util.find_spec("vmdm_blender") is None, leaks=leaks())
    import bpy
    import addon_utils

    result["blender"] = bpy.app.version_string
    ext_root = bpy.utils.user_resource("EXTENSIONS")
    t0 = time.time()
    op = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    result["install_seconds"] = time.time() - t0
    name = "bl_ext.user_default.vmdm_blender"
    enabled = addon_utils.check(name)
    check("installed_and_enabled", op == {"FINISHED"} and name in bpy.context.preferences.addons and all(enabled),
          op=sorted(op), enabled=list(enabled), ext_root=ext_root)
    pkg = sys.modules[name]
    ext_dir = os.path.realpath(os.path.dirname(pkg.__file__))
    runtime = importlib.import_module(name + ".runtime")
    api = importlib.import_module(name + ".api")
    compat = importlib.import_module(name + ".compat")
    before = mapped_files()
    ok, message = runtime.vmdm_status()
    import vmdm

    check("vmdm_from_the_extension", ok and under(vmdm.__file__, ext_dir) and under(vmdm._core.__file__, ext_dir)
          and under(ext_dir, os.path.realpath(ext_root)), message=message, vmdm=vmdm._core.__file__, ext_dir=ext_dir)
    # Every library of the bundle that vmdm's import mapped came from the bundle; those the process
    # had already loaded under the same soname (Python's own zlib, bz2, lzma, OpenSSL) are shared,
    # as the loader does: listed, not failed.
    bundled = set(os.listdir(os.path.join(ext_dir, "bundle", "lib")))
    new = {p for p in mapped_files() - before if os.path.basename(p) in bundled or soname_of(p) in bundled}
    shared = sorted(p for p in before if soname_of(p) in bundled)
    outside = sorted(p for p in new if not under(p, ext_dir))
    check("libraries_from_the_extension", not outside and any("libtorch_cpu" in p for p in new),
          outside=outside, loaded_from_bundle=len(new), bundled=len(bundled), already_loaded_by_python=shared)
    scene = bpy.context.scene
    check("default_model_inside", under(scene.vmdm.model_path, ext_dir) and os.path.isfile(scene.vmdm.model_path),
          model=scene.vmdm.model_path)

    # The panel's Generate Motion (synchronous in the background), then the scripting API.
    scene.vmdm.num, scene.vmdm.steps = 1, 5
    t0 = time.time()
    op = bpy.ops.vmdm.generate_motion()
    rig = bpy.context.view_layer.objects.active
    keys = sum(len(fc.keyframe_points) for fc in compat.action_fcurves(rig)) if rig is not None else 0
    check("generate_operator_bakes", op == {"FINISHED"} and rig is not None and rig.type == "ARMATURE" and keys > 0,
          op=sorted(op), keys=keys, seconds=time.time() - t0)
    t0 = time.time()
    [motion] = api.generate(labels={"content": "walk"}, num=1, steps=5, seed=1)
    rig2 = api.create_smpl_rig()
    action = api.bake(motion, rig2)
    fcurves = compat.action_fcurves(rig2)
    keys = sum(len(fc.keyframe_points) for fc in fcurves)
    check("api_generate_and_bake", rig2.animation_data.action == action and keys >= motion.poses.shape[0] * 24,
          frames=int(motion.poses.shape[0]), fcurves=len(fcurves),
          keys=keys, seconds=time.time() - t0)
    # The separate-process engine (what Auto falls back to where the bundled _core cannot load, as in a
    # Blender on another Python): the extension's own bundle/bin/vmdm, nothing from the repository.
    engine = importlib.import_module(name + ".engine")
    bpy.context.preferences.addons[name].preferences.engine = "PROCESS"
    t0 = time.time()
    [motion] = api.generate(labels={"content": "walk"}, num=1, steps=5, seed=1)
    action = api.bake(motion, api.create_smpl_rig())
    cli = engine.find_cli()
    check("separate_process_engine_from_the_extension", runtime.engine_mode() == "PROCESS" and under(cli, ext_dir)
          and motion.poses.shape[0] > 0 and action is not None, cli=cli, seconds=time.time() - t0)
    check("nothing_else_on_sys_path", not leaks(), leaks=leaks())
except BaseException:
    result["error"] = traceback.format_exc()
with open(out_path, "w") as fh:
    json.dump(result, fh, indent=1)
print(json.dumps(result, indent=1))
sys.stdout.flush()
sys.stderr.flush()
os._exit(0)
