"""The engine as a separate process: ``vmdm sample`` (the CLI, ``build/bin/vmdm``) writes an npz that
the add-on reads with numpy, so nothing of ``vmdm`` (LibTorch, the compiled ``_core``) is loaded into
Blender.  Used when ``vmdm._core`` cannot be imported (Blender 5.1+ runs Python 3.13, the module is
built for 3.11; a library missing) or when the preferences say so (runtime.engine_mode()).

Every sampling function of api.py (generate, inbetween, follow_path, edit) has its counterpart
here, with the same keywords; api.py hands the call over when the mode is "PROCESS", so the
operators, ``vmdm_blender.api`` and batch baking do not change.  What the in-Blender path passes
to ``vmdm.Model`` reaches the CLI as its flags (the same C++ code samples either way, so a seed
gives the same motion in both modes, to float32 rounding of the npz):

    labels -> --label k=v, num, seed, first_row, sampler, steps, eta, guidance, smooth (None: the
    model's), frames, precision ("auto" resolved here), foot_lock -> --no-foot-lock, overlap,
    resample, schedule -> --schedule (frames), key poses -> --keyframes NPZ --key-frames,
    path -> --path NPY, edit -> --keep-joints NAMES --source NPZ.

Progress: the CLI's bar on stderr ("sample [###...] 3/10 steps"), parsed line by line.  Cancel:
the child's process group gets SIGTERM (a served command stops at its next step).  Errors: the
CLI's own message ("vmdm sample: error: ...") becomes the exception's; a child killed by a signal
(a crash) is an error report, and Blender carries on.

Not here: loops (``Model.generate_loop`` is Python on top of the core; ``vmdm sample`` has no loop
option), BVH import (``vmdm.retarget``).

The model's meta data (labels, fps, window: the panel's dropdowns) is read from the checkpoint's
``data.pkl`` with ``pickletools`` (the opcodes are listed, nothing is unpickled).

The CLI is found (find_cli): the preference "vmdm executable", ``$VMDM_CLI``, the extension's
``bundle/bin/vmdm`` (in the extension) or ``<repo>/build/bin/vmdm``, then ``vmdm`` on PATH.
With the preference "Keep Engine Loaded" the add-on starts its own
``vmdm serve`` (a private socket, ``--idle-exit``; stopped with the add-on or Blender), so that
later generations skip the CLI's ~1 s start-up.
"""
import atexit
import json
import math
import os
import pickletools
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import zipfile

import numpy as np

from . import npgeom, runtime

SERVER_IDLE_MINUTES = 30


class SamplingCancelled(RuntimeError):
    """The child was stopped by a cancel (Esc, the panel's Cancel)."""


class EngineError(RuntimeError):
    """``vmdm sample`` failed: its own message, or how it died."""


class CancelToken:
    """As ``vmdm.CancelToken`` (``cancel()``, ``cancelled``), and it stops the running child."""

    def __init__(self):
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._proc = None

    @property
    def cancelled(self):
        return self._event.is_set()

    def cancel(self):
        self._event.set()
        with self._lock:
            if self._proc is not None:
                _terminate(self._proc)

    def _attach(self, proc):
        with self._lock:
            self._proc = proc
            if self._event.is_set():
                _terminate(proc)

    def _detach(self):
        with self._lock:
            self._proc = None


def _terminate(proc):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)  # its own session: the launcher and whatever it runs
        except (ProcessLookupError, PermissionError):
            pass


# --- finding the CLI -------------------------------------------------------------------------------

# In the extension its own bundle/bin/vmdm (built with this add-on, beside its libraries), else the checkout's.
DEFAULT_CLI = os.path.join(runtime.BUNDLE_DIR, "bin", "vmdm") if runtime.BUNDLED else \
    os.path.join(runtime.REPO_DIR, "build", "bin", "vmdm")


def _preference(name, default=None):
    try:
        import bpy

        addon = bpy.context.preferences.addons.get(runtime.ADDON_PACKAGE)
        if addon is not None and addon.preferences is not None:
            return getattr(addon.preferences, name, default)
    except (ImportError, AttributeError):
        pass
    return default


def _restore_exec_bits(folder):
    """Blender's extension installer unpacks the zip with Python's zipfile, which drops the mode
    bits, so the bundled ``bin/vmdm`` and ``bin/vmdm-core`` arrive as plain files (0644).  They are
    ours (inside the installed extension): give them back u+x, g+x, o+x where r is set."""
    try:
        names = os.listdir(folder)
    except OSError:
        return
    for name in names:
        path = os.path.join(folder, name)
        try:
            mode = os.stat(path).st_mode
            if os.path.isfile(path) and not mode & 0o100:
                os.chmod(path, mode | ((mode & 0o444) >> 2))
        except OSError:
            pass  # a read-only install: find_cli reports the path it could not run


def find_cli():
    """The ``vmdm`` executable (see the module docstring); raises runtime.VmdmUnavailable."""
    pref = _preference("vmdm_cli", "")
    tried = []
    for path in (pref, os.environ.get("VMDM_CLI"), DEFAULT_CLI, shutil.which("vmdm")):
        if not path:
            continue
        try:
            import bpy

            path = bpy.path.abspath(path)
        except (ImportError, AttributeError):
            pass
        if path == DEFAULT_CLI and runtime.BUNDLED:
            _restore_exec_bits(os.path.dirname(path))
        if os.path.isfile(path) and os.access(path, os.X_OK):
            return path
        tried.append(path)
    raise runtime.VmdmUnavailable(
        "Cannot find the vmdm executable for the separate-process engine (tried "
        f"{', '.join(tried) or 'nothing'}). Build the project (make), or set Preferences > Add-ons > vMDM > "
        "'vmdm executable' (or $VMDM_CLI) to build/bin/vmdm.")


# --- model meta data without the core --------------------------------------------------------------

def read_model_meta(path):
    """The checkpoint's meta data as ``vmdm._core.read_model_meta`` gives it (representation,
    objective, window, fps, smooth_sigma, labels {field: [values]}, ...), read from the JSON
    string stored under "meta" in the archive's data.pkl (pickletools lists the opcodes; nothing
    is unpickled).  Raises ValueError for anything else."""
    try:
        with zipfile.ZipFile(path) as z:
            names = [n for n in z.namelist() if n.endswith("data.pkl") and n.count("/") == 1]
            if not names:
                raise ValueError("no data.pkl")
            data = z.read(names[0])
        text, key = None, None
        for _, arg, _ in pickletools.genops(data):
            if isinstance(arg, str):
                if key == "meta":
                    text = arg
                    break
                key = arg
        if text is None:
            raise ValueError("not a vMDM checkpoint (no meta entry)")
        j = json.loads(text)
    except (zipfile.BadZipFile, OSError, ValueError, KeyError) as e:
        raise ValueError(f"not a readable vMDM checkpoint ({e})") from None
    if not isinstance(j, dict) or j.get("format") != "vmdm.checkpoint":
        raise ValueError("not a vMDM checkpoint (its meta has another format)")
    try:
        return dict(representation=j["representation"], objective=j["objective"],
                    loss_weighting=j.get("loss_weighting", "paper"), skeleton=j["skeleton"], window=int(j["window"]),
                    fps=float(j["fps"]), step=int(j.get("step", 0)), smooth_sigma=float(j.get("smooth_sigma", 0.0)),
                    contact_channels=int(j.get("contact_channels", 0)),
                    labels={f: list(v) for f, v in zip(j.get("label_fields", []), j.get("vocabularies", []))},
                    net=json.dumps(j.get("net", {})))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"checkpoint meta is incomplete: {e}") from None


def verify_model(path):
    """The whole file checked by the engine (``vmdm info``: checksum of every weight); raises EngineError."""
    proc = subprocess.run([find_cli(), "info", path], capture_output=True, text=True, env=_child_env(), timeout=120)
    if proc.returncode != 0:
        raise EngineError(_error_message(proc.stderr.splitlines(), proc.returncode))
    return proc.stdout


_bf16 = None


def has_fast_bf16():
    """What ``vmdm.has_fast_bf16()`` answers, from the CPU's flags (AVX-512-BF16 or AMX-BF16)."""
    global _bf16
    if _bf16 is None:
        try:
            with open("/proc/cpuinfo") as f:
                flags = set(next((line for line in f if line.startswith("flags")), "").split())
            _bf16 = bool(flags & {"avx512_bf16", "amx_bf16"})
        except OSError:
            _bf16 = False
    return _bf16


def resolve_precision(precision):
    if precision != "auto":
        return precision
    return "bf16" if has_fast_bf16() else "fp32"


def parse_schedule(text, fps, frames=None, labels=None):
    """The panel's schedule, "SECONDS:field=value[;field=value],...", as [(frame, {field: value})]
    (as api.parse_schedule).  Only the syntax is read here; its order and range are checked by
    ``vmdm sample --schedule`` (the core's rules), which reports them in frames."""
    out = []
    example = "e.g. 0:content=walk,4:content=run"
    for entry in str(text).split(","):
        time, colon, rest = entry.partition(":")
        try:
            seconds = float(time.strip())
            if not colon or not (seconds >= 0 and math.isfinite(seconds)):
                raise ValueError
        except ValueError:
            raise ValueError(f"label schedule entry '{entry}': expected SECONDS:field=value[;field=value], "
                             f"{example}") from None
        entry_labels = {}
        for kv in rest.split(";"):
            key, eq, value = kv.partition("=")
            if not eq or not key.strip() or not value.strip():
                raise ValueError(f"label schedule entry '{entry}': '{kv}' is not field=value ({example})")
            entry_labels[key.strip()] = value.strip()
        out.append((int(math.floor(seconds * fps + 0.5)), {**(labels or {}), **entry_labels}))
    return out


# --- running vmdm sample -------------------------------------------------------------------------------

_PROGRESS = re.compile(r"\b(\d+)/(\d+) (steps|windows)\b")


def _child_env():
    env = dict(os.environ)
    socket = _server.socket if _server.running() else None
    if socket:
        env["VMDM_SERVER"] = socket
    return env


def _error_message(lines, returncode):
    lines = [line.strip() for line in lines if line.strip() and not _PROGRESS.search(line)
             and not line.startswith("Run with --help")]  # CLI11's hint after a bad flag
    for line in reversed(lines):
        if "error:" in line:
            return line.split("error:", 1)[1].strip()
    if returncode is not None and returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return (f"the vMDM engine process died ({name}); Blender is unaffected"
                + (f". Its last words: {lines[-1]}" if lines else ""))
    return (lines[-1] if lines else "no message") + f" (vmdm sample exited with status {returncode})"


def sample(model_path, args, files=None, progress=None, cancel=None):
    """Runs ``vmdm sample --model MODEL --out OUT.npz ARGS`` (``files``: {name: writer(path)} for its
    input files, written to a private temporary folder first, then ``{name}`` in args is their
    path) and returns the motions of OUT.npz ([npgeom.Motion]).  progress(done, total) as the
    CLI's bar counts; cancel an engine.CancelToken."""
    cli = find_cli()
    model_path = os.path.abspath(model_path)  # the child runs in its own temporary folder
    if keep_loaded():
        start_server(model_path)  # the first call waits for its warm-up; later ones find it serving
    tmp = tempfile.mkdtemp(prefix="vmdm-engine-")
    try:
        paths = {}
        for name, write in (files or {}).items():
            paths[name] = os.path.join(tmp, name)
            write(paths[name])
        out = os.path.join(tmp, "out.npz")
        for name, path in paths.items():
            args = [a.replace("{" + name + "}", path) for a in args]
        argv = [cli, "sample", "--model", model_path, "--out", out] + list(args)
        if cancel is not None and cancel.cancelled:
            raise SamplingCancelled("sampling cancelled")
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, errors="replace", env=_child_env(), cwd=tmp, start_new_session=True)
        if cancel is not None:
            cancel._attach(proc)
        lines = []
        drain = threading.Thread(target=lambda: proc.stdout.read(), daemon=True)
        drain.start()
        try:
            for line in proc.stderr:  # universal newlines: the bar's "\r" ends a line too
                m = _PROGRESS.search(line)
                if m:
                    if progress is not None:
                        progress(int(m.group(1)), int(m.group(2)))
                else:
                    lines.append(line)
                    del lines[:-50]
            rc = proc.wait()
            drain.join(5)
        finally:
            if cancel is not None:
                cancel._detach()
            if proc.poll() is None:
                _terminate(proc)
                proc.wait()
            proc.stdout.close()
            proc.stderr.close()
        if cancel is not None and cancel.cancelled:
            raise SamplingCancelled("sampling cancelled")
        if rc != 0:
            raise EngineError(_error_message(lines, rc))
        return read_samples(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def read_samples(path):
    """The motions of a ``vmdm sample`` npz (format vmdm.samples) as [npgeom.Motion]."""
    with np.load(path, allow_pickle=False) as f:
        if str(f["format"]) != "vmdm.samples":
            raise EngineError(f"'{path}' is not a vmdm sample file")
        poses = np.asarray(f["poses"], dtype=np.float64)
        trans = np.asarray(f["trans"], dtype=np.float64)
        fps = float(f["fps"])
        labels = json.loads(str(f["labels"]))
    return [npgeom.Motion(poses=poses[i], trans=trans[i], fps=fps, labels=dict(labels), source="vmdm sample")
            for i in range(poses.shape[0])]


def _motion_writer(poses, trans, fps, labels=None, source=""):
    """A writer of a motion file (format vmdm.motion) for --keyframes / --source."""
    def write(path):
        poses64 = np.ascontiguousarray(poses, dtype=np.float64)
        np.savez(path, format=np.array("vmdm.motion"), poses=poses64, trans=np.ascontiguousarray(trans, dtype=np.float64),
                 fps=np.float64(fps), skeleton=np.array("smpl24"), labels=np.array(json.dumps(labels or {})),
                 source=np.array(source))
    return write


def _sampling_args(labels, num=1, seed=0, first_row=0, sampler="ddim", steps=50, eta=0.0, guidance=1.0, smooth=None,
                   precision="auto", foot_lock=True, overlap=16, resample=1, root_follow=True):
    args = ["--num", str(int(num)), "--seed", str(int(seed)), "--first-row", str(int(first_row)), "--sampler", sampler,
            "--steps", str(int(steps)), "--eta", repr(float(eta)), "--guidance", repr(float(guidance)),
            "--precision", resolve_precision(precision), "--overlap", str(int(overlap)), "--resample", str(int(resample))]
    if smooth is not None:
        args += ["--smooth", repr(float(smooth))]
    if not foot_lock:
        args.append("--no-foot-lock")
    if not root_follow:
        args.append("--no-root-follow")
    for k, v in (labels or {}).items():
        args += ["--label", f"{k}={v}"]
    return args


def _mark(motions, sampling):
    for i, m in enumerate(motions):
        m.seed, m.row = sampling.get("seed", 0), sampling.get("first_row", 0) + i
    return motions


def _vocabulary(model_path):
    from types import SimpleNamespace

    return SimpleNamespace(labels=runtime.model_meta(model_path)["labels"])


def generate(model_path, labels=None, frames=0, progress=None, cancel=None, schedule=None, loop=False,
             travelling=True, **sampling):
    """api.generate in a separate process (the same keywords)."""
    from .api import check_labels

    if loop:
        raise ValueError("Loop needs the in-Blender engine (vmdm sample has no loop option); turn Loop off, or set "
                         "Preferences > Add-ons > vMDM > Engine to In Blender where vmdm imports")
    model = _vocabulary(model_path)
    labels = check_labels(model, labels)
    args = _sampling_args(labels, **sampling)
    window = int(runtime.model_meta(model_path)["window"])
    if frames and frames > 0:
        args += ["--frames", str(int(frames))]
    if schedule:
        schedule = [(int(f), check_labels(model, lab)) for f, lab in schedule]
        args += ["--schedule", ",".join(f"{f}:" + ";".join(f"{k}={v}" for k, v in lab.items()) for f, lab in schedule)]
        if not frames:
            args += ["--frames", str(window)]
    return _mark(sample(model_path, args, progress=progress, cancel=cancel), sampling)


def controlled(method, model_path, labels, sampling, *args, progress=None, cancel=None, frames=0, **kw):
    """api._controlled in a separate process: method "inbetween" (key_poses, key_trans, key_frames),
    "follow_path" (path) or "edit" (source motion, keep_joints)."""
    from .api import check_labels

    labels = check_labels(_vocabulary(model_path), labels)
    argv, files = _sampling_args(labels, **sampling), {}
    if method == "inbetween":
        key_poses, key_trans, key_frames = args
        key_frames = [int(f) for f in key_frames]
        if not key_frames or any(f < 0 for f in key_frames) or any(b <= a for a, b in zip(key_frames, key_frames[1:])):
            raise ValueError("keyframes: frame indices must be >= 0 and increasing")
        n = key_frames[-1] + 1  # a motion file whose frame f is the key at output frame f
        idx = np.searchsorted(key_frames, np.arange(n), side="right") - 1
        poses = np.asarray(key_poses, dtype=np.float64)[np.maximum(idx, 0)]
        trans = np.asarray(key_trans, dtype=np.float64)[np.maximum(idx, 0)]
        fps = runtime.model_meta(model_path)["fps"]
        files["keys.npz"] = _motion_writer(poses, trans, fps, source="Blender keyed poses")
        argv += ["--keyframes", "{keys.npz}", "--key-frames", ",".join(map(str, key_frames))]
    elif method == "follow_path":
        (path,) = args
        path = np.asarray(path, dtype=np.float64)
        files["path.npy"] = lambda p: np.save(p, path)
        argv += ["--path", "{path.npy}"]
    elif method == "edit":
        source, keep_joints = args
        if not isinstance(keep_joints, str):
            names = npgeom.skeleton().names
            keep_joints = ",".join(names[int(j)] for j in keep_joints)
        files["source.npz"] = _motion_writer(source.poses, source.trans, source.fps, source.labels, source.source)
        argv += ["--keep-joints", keep_joints, "--source", "{source.npz}"]
        frames = frames or source.num_frames
    else:
        raise ValueError(f"unknown control method '{method}'")
    if kw:
        raise TypeError(f"unexpected keywords for {method}: {', '.join(kw)}")
    if frames and frames > 0:
        argv += ["--frames", str(int(frames))]
    return _mark(sample(model_path, argv, files, progress=progress, cancel=cancel), sampling)


# --- the resident server (preference "Keep Engine Loaded") ----------------------------------------------

class _Server:
    """The add-on's own ``vmdm serve`` on a private socket: started on demand, stopped at exit."""

    def __init__(self):
        self.proc, self.socket, self.folder, self.model = None, None, None, None

    def running(self):
        return self.proc is not None and self.proc.poll() is None

    def ensure(self, model_path=None):
        if self.running():
            return self.socket
        self.stop()
        self.folder = tempfile.mkdtemp(prefix="vmdm-serve-")  # mode 700, ours
        self.socket = os.path.join(self.folder, "server.sock")
        argv = [find_cli(), "serve", "--socket", self.socket, "--idle-exit", str(SERVER_IDLE_MINUTES)]
        if model_path and os.path.isfile(model_path):
            argv += ["--warm-up", model_path]
        env = dict(os.environ, VMDM_SERVER=self.socket)
        self.log = os.path.join(self.folder, "server.log")
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env,
                                         start_new_session=True)
        self.model = model_path
        return self.socket

    def wait_ready(self, timeout=30.0):
        """Until the server serves (its warm-up done: it logs "serving ...") or has died."""
        import time

        deadline = time.monotonic() + timeout
        while self.running() and time.monotonic() < deadline:
            with open(self.log, errors="replace") as log:
                if "serving `vmdm sample`" in log.read():
                    return True
            time.sleep(0.02)
        return False

    def stop(self):
        if self.proc is not None:
            _terminate(self.proc)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self.folder:
            shutil.rmtree(self.folder, ignore_errors=True)
        self.proc, self.socket, self.folder = None, None, None


_server = _Server()
atexit.register(_server.stop)


def keep_loaded():
    """The preference "Keep Engine Loaded", else $VMDM_ENGINE_SERVE (1/0)."""
    pref = _preference("keep_engine_loaded", None)
    if pref:
        return True
    return os.environ.get("VMDM_ENGINE_SERVE", "0").strip() not in ("", "0", "no", "off", "false")


def start_server(model_path=None, wait=True):
    """Starts the add-on's resident ``vmdm serve`` (if not running); returns its socket."""
    socket = _server.ensure(model_path)
    if wait:
        _server.wait_ready()
    return socket


def stop_server():
    _server.stop()


def server_running():
    return _server.running()
