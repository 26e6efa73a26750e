#!/usr/bin/python3
"""Builds the Blender 4.2+ extension zip for linux-x64 (`make extension`): the add-on with the
compiled ``vmdm`` module, the shared libraries it needs and the default model inside.

    scripts/build_extension.py [--build build] [--out out/extension] [--blender-python PY]

The zip is made by Blender's own extension builder (``blender_ext.py build --split-platforms``, the
code behind ``blender --command extension build``, from the bpy 5.0 wheel, which runs without
Blender; scripts/setup_bpy.sh 5.0 installs it) and checked by its validator, from a staged copy:

    vmdm_blender/                       the add-on (addon/vmdm_blender), manifest + platforms
    vmdm_blender/bundle/python/vmdm/    the vmdm package with _core (runtime.py looks here first)
    vmdm_blender/bundle/lib/            libvmdm_core, LibTorch and what it needs, RPATH $ORIGIN
    vmdm_blender/bundle/bin/            the vmdm CLI (launcher + vmdm-core), RPATH $ORIGIN/../lib: the
                                        add-on's separate-process engine where _core cannot load
    vmdm_blender/bundle/models/default.pt

The library closure is walked with ``readelf`` and resolved as ``ldd`` resolves it here. A
dependency the object does not bind a single symbol from (``ldd -u -r``: Debian's libtorch_cpu
links OpenCV, FFmpeg, ZeroMQ, LevelDB, LMDB, OpenCL and libtorch.so links to nothing it uses) is
removed from the copy's DT_NEEDED with patchelf instead of being bundled, which cuts the closure
from ~280 libraries to a few dozen. Not bundled (BASE below): glibc's libraries, the dynamic
loader, libstdc++ and libgcc_s, which every Linux has and which Blender itself links from the
system. Every bundled object gets an RPATH relative to $ORIGIN (DT_RPATH, as auditwheel does, so
that LD_LIBRARY_PATH cannot swap a library); the check at the end runs ``ldd`` in an empty
environment on each of them and fails if anything resolves outside the bundle other than BASE, or
is not found.
"""
import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import time
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PLATFORM = "linux-x64"

# What every glibc Linux provides and Blender's own binaries link from the system (not bundled).
BASE = {
    "libc.so.6", "libm.so.6", "libdl.so.2", "libpthread.so.0", "librt.so.1", "libutil.so.1",
    "libresolv.so.2", "ld-linux-x86-64.so.2", "linux-vdso.so.1", "libstdc++.so.6", "libgcc_s.so.1",
}


def run(cmd, **kw):
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw).stdout


def needed(path):
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", run(["readelf", "-d", path]))


def resolved(path):
    """{soname: path} as the loader resolves the closure of `path` here."""
    out = {}
    for line in run(["ldd", path]).splitlines():
        m = re.match(r"\s*(\S+) => (\S+)", line)
        if m:
            if m.group(2) == "not":
                sys.exit(f"build_extension: {m.group(1)} (needed by {path}) is not found")
            out[m.group(1)] = m.group(2)
    return out


def unused(path):
    """Direct dependencies `path` binds no symbol from (ldd -u -r exits 1 when it lists some)."""
    p = subprocess.run(["ldd", "-u", "-r", path], capture_output=True, text=True)
    return {os.path.basename(line.strip()) for line in p.stdout.splitlines()[1:] if line.strip()}


def version_needs(path):
    """Sonames `path` requires symbol versions from (.gnu.version_r): removing such a DT_NEEDED
    trips ld.so's assertion in _dl_check_map_versions, e.g. libpthread.so.0, whose symbols moved
    into libc.so.6 in glibc 2.34, so that ldd -u calls it unused."""
    return set(re.findall(r"File: (\S+)", run(["readelf", "-V", "-W", path])))


def bundle_libraries(roots, lib_dir):
    """Copies each of `roots` ((source, destination, rpath)) and their closure into lib_dir;
    returns {name: (source, pruned, destination)}."""
    libs = {}
    queue = list(roots)
    while queue:
        src, dst, rpath = queue.pop(0)
        shutil.copyfile(src, dst)  # the real file (symlinks followed), named by its soname
        os.chmod(dst, 0o755)
        drop = unused(src) - BASE - version_needs(src)
        where = resolved(src)
        keep = [n for n in needed(src) if n not in drop]
        libs[os.path.basename(dst)] = (os.path.realpath(src), sorted(drop), dst)
        for name in sorted(drop):
            run(["patchelf", "--remove-needed", name, dst])
        run(["patchelf", "--remove-rpath", dst])
        run(["patchelf", "--force-rpath", "--set-rpath", rpath, dst])
        for name in keep:
            if name in BASE or name in libs or any(q[1].endswith("/" + name) for q in queue):
                continue
            if name not in where:
                sys.exit(f"build_extension: cannot resolve {name} needed by {src}")
            queue.append((where[name], os.path.join(lib_dir, name), "$ORIGIN"))
    return libs


def check_closure(bundle_dir):
    """ldd in an empty environment: every dependency of every bundled object inside the bundle or BASE."""
    bundle_dir = os.path.realpath(bundle_dir)
    objects = sorted(glob.glob(os.path.join(bundle_dir, "lib", "*.so*")) +
                     glob.glob(os.path.join(bundle_dir, "python", "vmdm", "*.so")) +
                     glob.glob(os.path.join(bundle_dir, "bin", "*")))
    bad = []
    for obj in objects:
        out = subprocess.run(["/usr/bin/ldd", obj], capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"}).stdout
        for line in out.splitlines():
            m = re.match(r"\s*(\S+) => (.*?) \(0x", line) or re.match(r"\s*(\S+) => (not found)", line)
            if not m:
                continue
            name, path = m.groups()
            inside = os.path.realpath(path).startswith(bundle_dir + os.sep)
            if not inside and name not in BASE:
                bad.append(f"{os.path.basename(obj)}: {name} => {path}")
        rp = run(["patchelf", "--print-rpath", obj]).strip()
        if not rp.startswith("$ORIGIN"):
            bad.append(f"{os.path.basename(obj)}: rpath {rp!r}")
    if bad:
        sys.exit("build_extension: resolves outside the extension:\n  " + "\n  ".join(bad))
    return len(objects)


def system_requirements(objects):
    """The newest glibc / libstdc++ symbol versions the bundle asks of the system ({"GLIBC": "2.35", ...})."""
    newest = {}
    for obj in objects:
        for tag, version in re.findall(r"\((GLIBC|GLIBCXX|CXXABI)_([0-9.]+)\)", run(["objdump", "-T", obj])):
            key = tuple(map(int, version.split(".")))
            if key > newest.get(tag, ((),))[0]:
                newest[tag] = (key, version)
    return {tag: version for tag, (_, version) in sorted(newest.items())}


def find_blender_ext(python):
    site = os.path.join(os.path.dirname(os.path.dirname(python)), "lib")
    tools = sorted(glob.glob(os.path.join(site, "python3.*", "site-packages", "bpy", "*", "scripts", "addons_core",
                                          "bl_pkg", "cli", "blender_ext.py")))
    return tools[-1] if tools else None


def stage_manifest(src, dst):
    """The add-on's manifest with `platforms` declared (the source add-on stays platform-neutral)."""
    lines = open(src).read().splitlines(keepends=True)
    first_table = next(i for i, line in enumerate(lines) if line.startswith("["))
    lines.insert(first_table, f'platforms = ["{PLATFORM}"]  # added by scripts/build_extension.py\n\n')
    with open(dst, "w") as fh:
        fh.writelines(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build"), help="the CMake build folder")
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "extension"), help="where the zip goes")
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "default.pt"))
    ap.add_argument("--blender-python", default=None,
                    help="python of a bpy 5.0 or 4.5 venv (default: .cache/venv-bpy-5.0, then 4.5)")
    ap.add_argument("--keep-stage", action="store_true", help="keep the staged folder (OUT/stage)")
    args = ap.parse_args()
    args.build, args.out, args.model = map(os.path.abspath, (args.build, args.out, args.model))
    t0 = time.time()

    candidates = [args.blender_python] if args.blender_python else [
        os.path.join(ROOT, ".cache", f"venv-bpy-{s}", "bin", "python") for s in ("5.0", "4.5")]
    python = next((p for p in candidates if p and os.path.exists(p) and find_blender_ext(p)), None)
    if python is None:
        sys.exit("build_extension: no bpy venv with Blender's extension builder; run scripts/setup_bpy.sh 5.0")
    blender_ext = find_blender_ext(python)

    cores = glob.glob(os.path.join(args.build, "python", "vmdm", "_core*.so"))
    if len(cores) != 1:
        sys.exit(f"build_extension: no single _core*.so in {args.build}/python/vmdm (build first: make)")
    with open(cores[0], "rb") as fh:
        if fh.read(4) != b"\x7fELF":
            sys.exit(f"build_extension: {cores[0]} is not a shared object yet (is the build being linked?)")
    for tool in ("readelf", "objdump", "patchelf", "ldd"):
        if shutil.which(tool) is None:
            sys.exit(f"build_extension: {tool} not found (scripts/install_deps.sh installs patchelf)")

    stage = os.path.join(args.out, "stage")
    shutil.rmtree(stage, ignore_errors=True)
    addon = os.path.join(stage, "vmdm_blender")
    shutil.copytree(os.path.join(ROOT, "addon", "vmdm_blender"), addon,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "bundle"))
    stage_manifest(os.path.join(ROOT, "addon", "vmdm_blender", "blender_manifest.toml"),
                   os.path.join(addon, "blender_manifest.toml"))
    bundle = os.path.join(addon, "bundle")
    py_dir = os.path.join(bundle, "python", "vmdm")
    lib_dir = os.path.join(bundle, "lib")
    os.makedirs(py_dir)
    os.makedirs(lib_dir)
    os.makedirs(os.path.join(bundle, "models"))
    src_py = os.path.join(args.build, "python", "vmdm")
    for name in sorted(os.listdir(src_py)):
        if name.endswith(".py"):
            shutil.copyfile(os.path.join(src_py, name), os.path.join(py_dir, name))
    # The CLI too (bundle/bin: the launcher and vmdm-core beside it, as in build/bin): the add-on's
    # separate-process engine runs it where the bundled _core cannot load (another Python).
    bin_dir = os.path.join(bundle, "bin")
    os.makedirs(bin_dir)
    roots = [(cores[0], os.path.join(py_dir, os.path.basename(cores[0])), "$ORIGIN/../../lib")]
    for exe in ("vmdm", "vmdm-core"):
        src = os.path.join(args.build, "bin", exe)
        if not os.path.isfile(src):
            sys.exit(f"build_extension: {src} not found (build first: make)")
        roots.append((src, os.path.join(bin_dir, exe), "$ORIGIN/../lib"))
    libs = bundle_libraries(roots, lib_dir)
    shutil.copyfile(args.model, os.path.join(bundle, "models", "default.pt"))
    checked = check_closure(bundle)
    smoke = subprocess.run(  # the bundle loads in an empty environment, from nowhere else
        [sys.executable, "-I", "-c", "import sys; sys.path.insert(0, sys.argv[1]); import vmdm; "
         "assert vmdm.__file__.startswith(sys.argv[1]), vmdm.__file__; "
         "print(vmdm.__version__, len(vmdm._core.read_model_meta(sys.argv[2])))",
         os.path.join(bundle, "python"), os.path.join(bundle, "models", "default.pt")],
        capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"}, cwd="/")
    if smoke.returncode != 0:
        sys.exit("build_extension: the bundled vmdm does not import:\n" + smoke.stdout[-2000:] + smoke.stderr[-2000:])
    smoke = subprocess.run([os.path.join(bin_dir, "vmdm"), "info", os.path.join(bundle, "models", "default.pt")],
                           capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"}, cwd="/")
    if smoke.returncode != 0:
        sys.exit("build_extension: the bundled vmdm CLI does not run:\n" + smoke.stdout[-2000:] + smoke.stderr[-2000:])

    os.makedirs(args.out, exist_ok=True)
    for old in glob.glob(os.path.join(args.out, "vmdm_blender-*.zip")):
        os.remove(old)
    build = subprocess.run([python, blender_ext, "build", "--source-dir", addon, "--output-dir", args.out,
                            "--split-platforms"], capture_output=True, text=True)
    if build.returncode != 0:
        sys.exit("build_extension: Blender's builder failed:\n" + build.stdout[-3000:] + build.stderr[-3000:])
    [zip_path] = glob.glob(os.path.join(args.out, f"vmdm_blender-*-{PLATFORM.replace('-', '_')}.zip"))
    check = subprocess.run([python, blender_ext, "validate", zip_path], capture_output=True, text=True)
    if check.returncode != 0 or "Success" not in check.stdout:
        sys.exit("build_extension: Blender's validator refused the zip:\n" + check.stdout[-3000:] + check.stderr[-3000:])

    with zipfile.ZipFile(zip_path) as zf:
        unpacked = sum(i.file_size for i in zf.infolist())
        count = len(zf.infolist())
    lib_bytes = sum(os.path.getsize(os.path.join(lib_dir, n)) for n in os.listdir(lib_dir))
    for name, (src, drop, dst) in sorted(libs.items()):
        size = os.path.getsize(dst)
        print(f"  {name:40s} {size / 2**20:7.1f} MiB  from {src}" + (f"  (dropped unused: {', '.join(drop)})"
                                                                     if drop else ""))
    print(f"build_extension: {len(libs)} shared objects ({lib_bytes / 2**20:.0f} MiB in bundle/lib), ldd-checked "
          f"{checked} in an empty environment: nothing outside the extension but {', '.join(sorted(BASE))}")
    needs = system_requirements(glob.glob(os.path.join(lib_dir, "*")) + glob.glob(os.path.join(py_dir, "*.so")) +
                                glob.glob(os.path.join(bin_dir, "*")))
    print("build_extension: asks of the system " + ", ".join(f"{k} {v}" for k, v in needs.items()) +
          " (glibc and libstdc++'s symbol versions)")
    print(f"build_extension: Blender's builder ({os.path.relpath(blender_ext, ROOT)}) and validator: OK")
    print(f"build_extension: {zip_path}: {os.path.getsize(zip_path) / 2**20:.0f} MiB, {count} files, "
          f"{unpacked / 2**20:.0f} MiB installed ({time.time() - t0:.0f} s)")
    if not args.keep_stage:
        shutil.rmtree(stage)


if __name__ == "__main__":
    main()
