"""Finding the ``vmdm`` module and models at run time (no bpy.types here, no vmdm import at load).

The add-on must register and draw its panel even when ``vmdm`` cannot be imported, so that the
panel can say what is wrong; everything that needs ``vmdm`` calls :func:`get_vmdm` when it runs.

Where ``vmdm`` comes from, in order:
0. the extension's own ``bundle/python`` (the zip ``make extension`` builds, scripts/build_extension.py:
   the module with its libraries and ``bundle/models/default.pt``), first when present: it was built
   with this add-on and is the only one an installed extension can rely on;
1. the add-on preference "vmdm python path", when set to something other than its default
   (the preference exists when the add-on is enabled through Preferences > Add-ons);
2. the environment variable ``VMDM_PYTHON_PATH``;
3. ``<repo>/build/python``, found relative to this folder (``<repo>/addon/vmdm_blender``; symlinks
   are resolved, so a symlink in Blender's add-on folder works), the preference's default;
4. whatever is already importable (``PYTHONPATH``).
The folder is put at the front of ``sys.path``.  A compiled module cannot be reloaded: after
pointing the preference elsewhere, restart Blender.

Where the engine runs (:func:`engine_mode`): "IN_BLENDER" (``vmdm`` imported into Blender's Python,
sampling in a thread) or "PROCESS" (engine.py: ``vmdm sample`` as a child process, nothing of
``vmdm`` imported).  The preference "Engine" (Auto / In Blender / Separate Process) chooses, else
``$VMDM_ENGINE`` (auto, blender, process); Auto is In Blender when ``vmdm`` imports, else a
separate process.  :func:`geometry` gives the conversions for either (vmdm's, or npgeom.py's).
"""
import os
import sys
import threading

ADDON_DIR = os.path.dirname(os.path.realpath(__file__))
REPO_DIR = os.path.dirname(os.path.dirname(ADDON_DIR))
BUNDLE_DIR = os.path.join(ADDON_DIR, "bundle")  # inside the extension zip only
BUNDLED_VMDM_PATH = os.path.join(BUNDLE_DIR, "python")
BUNDLED = os.path.isdir(BUNDLED_VMDM_PATH)
DEFAULT_VMDM_PATH = BUNDLED_VMDM_PATH if BUNDLED else os.path.join(REPO_DIR, "build", "python")
DEFAULT_MODEL_PATH = os.path.join(BUNDLE_DIR if BUNDLED else REPO_DIR, "models", "default.pt")
BONE_MAP_DIR = os.path.join(ADDON_DIR, "bone_maps")

ADDON_PACKAGE = __package__ or "vmdm_blender"


class VmdmUnavailable(RuntimeError):
    """The vmdm module (or a model) is not there; the message says what to do."""


def preferred_vmdm_path():
    """The folder that should hold the ``vmdm`` package (see the module docstring)."""
    if BUNDLED:
        return BUNDLED_VMDM_PATH
    try:
        import bpy

        addon = bpy.context.preferences.addons.get(ADDON_PACKAGE)
        path = addon.preferences.vmdm_python_path if addon is not None and addon.preferences is not None else ""
        if path and os.path.normpath(bpy.path.abspath(path)) != os.path.normpath(DEFAULT_VMDM_PATH):
            return bpy.path.abspath(path)
    except (ImportError, AttributeError):
        pass
    return os.environ.get("VMDM_PYTHON_PATH") or DEFAULT_VMDM_PATH


_import_failure = {}  # path -> message: a failed import is not retried on every panel redraw


def get_vmdm():
    """Imports ``vmdm`` (raises VmdmUnavailable with a message fit for the panel)."""
    if "vmdm" in sys.modules:
        return sys.modules["vmdm"]
    path = os.path.normpath(preferred_vmdm_path())
    if path in _import_failure:
        raise VmdmUnavailable(_import_failure[path])
    if os.path.isdir(path) and path not in sys.path:
        sys.path.insert(0, path)
    try:
        import vmdm
    except Exception as e:  # ImportError, or an OSError from a missing shared library
        where = path if os.path.isdir(path) else f"{path} (does not exist)"
        hint = ("This extension's module is built for Linux x86-64 (glibc 2.35+, libstdc++ of GCC 12+) and "
                "Blender 4.2-5.0 (Python 3.11)." if BUNDLED else
                "Build the project (make) or set Preferences > Add-ons > vMDM > 'vmdm python path' to the "
                "build's python folder.")
        msg = f"Cannot import the vmdm module: {e}. Looked in {where}. {hint}"
        _import_failure[path] = msg
        raise VmdmUnavailable(msg) from None
    return vmdm


def forget_import_failure():
    """Called when the preference changes, so the next use tries again."""
    _import_failure.clear()


ENGINE_ENV = {"auto": "AUTO", "blender": "IN_BLENDER", "in_blender": "IN_BLENDER", "process": "PROCESS"}


def preferred_engine():
    """"AUTO", "IN_BLENDER" or "PROCESS": the preference when not Auto, else $VMDM_ENGINE, else Auto."""
    try:
        import bpy

        addon = bpy.context.preferences.addons.get(ADDON_PACKAGE)
        choice = getattr(addon.preferences, "engine", "AUTO") if addon is not None and addon.preferences else "AUTO"
        if choice != "AUTO":
            return choice
    except (ImportError, AttributeError):
        pass
    value = os.environ.get("VMDM_ENGINE", "auto").strip().lower() or "auto"
    if value not in ENGINE_ENV:
        raise VmdmUnavailable(f"VMDM_ENGINE='{value}': expected auto, blender or process")
    return ENGINE_ENV[value]


def engine_mode():
    """"IN_BLENDER" or "PROCESS" (see the module docstring)."""
    choice = preferred_engine()
    if choice != "AUTO":
        return choice
    if "vmdm" in sys.modules:
        return "IN_BLENDER"
    try:
        get_vmdm()
    except VmdmUnavailable:
        return "PROCESS"
    return "IN_BLENDER"


def out_of_process():
    return engine_mode() == "PROCESS"


def geometry():
    """The conversions, skeleton, axes and Motion class the add-on uses in Blender: ``vmdm``
    itself in Blender's Python, npgeom.py (numpy only) when the engine runs out of process."""
    if out_of_process():
        from . import npgeom

        return npgeom
    vmdm = get_vmdm()
    import vmdm.axes  # noqa: F401  (vmdm.axes as an attribute)

    return vmdm


def cancel_token():
    """A cancel token for the engine in use."""
    if out_of_process():
        from . import engine

        return engine.CancelToken()
    return get_vmdm().CancelToken()


def cancelled_errors():
    """The exceptions a cancelled sampling raises (either engine's)."""
    from . import engine

    vmdm = sys.modules.get("vmdm")
    return (engine.SamplingCancelled,) + ((vmdm.SamplingCancelled,) if vmdm is not None else ())


def vmdm_status():
    """(ok, message) for the panel."""
    try:
        if out_of_process():
            from . import engine

            cli = engine.find_cli()
            why = "" if preferred_engine() == "PROCESS" else f" ({_import_failure.get(os.path.normpath(preferred_vmdm_path()), 'vmdm does not import here')})"
            return True, f"vMDM engine: separate process, {cli}{why}"
        vmdm = get_vmdm()
    except VmdmUnavailable as e:
        return False, str(e)
    return True, f"vmdm {getattr(vmdm, '__version__', '?')}"


# --- models ------------------------------------------------------------------------------------

def resolve_precision(precision="auto"):
    """The precision to sample at: "auto" is "bf16" where the CPU multiplies bfloat16 natively
    (AVX-512-BF16 or AMX, as ``vmdm.has_fast_bf16()`` finds; about twice as fast there) and "fp32"
    elsewhere, where bf16 would be refused; "fp32" and "bf16" are kept as asked."""
    if precision != "auto":
        return precision
    if out_of_process():
        from . import engine

        return engine.resolve_precision(precision)
    return "bf16" if get_vmdm().has_fast_bf16() else "fp32"


def _file_key(path):
    st = os.stat(path)
    return (os.path.realpath(path), st.st_mtime_ns, st.st_size)


_meta_cache = {}


def model_meta(path):
    """The checkpoint's meta data (labels, fps, window, ...), read without loading weights; cached
    per file version because the label dropdowns ask for it on every redraw."""
    if not path or not os.path.isfile(path):
        raise VmdmUnavailable(f"No model file at '{path}'. Train one with 'vmdm train' (its checkpoint.pt) "
                              f"or set the model path; the bundled default is {DEFAULT_MODEL_PATH}.")
    key = _file_key(path)
    if key not in _meta_cache:
        try:
            if out_of_process():
                from . import engine

                _meta_cache[key] = engine.read_model_meta(path)
            else:
                _meta_cache[key] = get_vmdm()._core.read_model_meta(path)
        except VmdmUnavailable:
            raise
        except Exception as e:  # CheckpointError and friends: not a model file
            raise VmdmUnavailable(f"'{path}' is not a vMDM model: {e}") from None
    return _meta_cache[key]


_model_cache = {}
_model_lock = threading.Lock()  # the modal Generate loads models from its worker thread


def load_model(path):
    """A loaded ``vmdm.Model``, kept while the file is unchanged (one model at a time)."""
    model_meta(path)  # clear errors for missing or foreign files
    key = _file_key(path)
    with _model_lock:
        if key not in _model_cache:
            _model_cache.clear()
            _model_cache[key] = get_vmdm().load_model(path)
        return _model_cache[key]


def verify_model(path):
    """The whole model file read and checked (every weight's checksum), by the engine in use."""
    model_meta(path)
    if out_of_process():
        from . import engine

        engine.verify_model(path)
    else:
        load_model(path)


def clear_caches():
    _meta_cache.clear()
    with _model_lock:
        _model_cache.clear()
    forget_import_failure()
