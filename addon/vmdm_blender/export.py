"""FBX and .blend output, written atomically (a temporary file beside the target, then rename).

FBX settings are chosen to survive other tools (Unity, Unreal, Maya, MotionBuilder):
* ``add_leaf_bones=False``: no extra "_end" bones that would not match the rig on re-import;
* ``bake_anim_use_nla_strips=False``, ``bake_anim_use_all_actions=False``: exactly one take, the
  armature's current action over the scene's frame range (the generated variations that are not
  assigned are not written as extra takes).  The take is named after that action, so game engines
  list motions by name: Blender's exporter names this one take after the *scene*, so the scene is
  renamed to the action for the export and back afterwards (:func:`_take_named`).  No option
  combination does it: ``bake_anim_use_all_actions`` writes one take per action that fits the rig
  (every variation), named "RIG|ACTION"; ``bake_anim_use_nla_strips`` names takes after NLA strips
  but moves each to start at time 0 and drops the rig's own action;
* ``bake_anim_simplify_factor=0``: every frame is keyed, nothing is "simplified" away;
* axes: ``axis_up='Y'``, ``axis_forward='-Z'`` (the exporter's default).  Blender's (x, y, z) is
  written as (x, z, -y); composed with vMDM -> Blender (x, y, z) -> (x, -z, y), the file holds
  vMDM's own axes: Y up, the character facing +Z, its left at +X.  Units: Blender's metres with the
  exporter's default unit handling (``apply_scale_options='FBX_SCALE_NONE'``, UnitScaleFactor from
  the scene), so other tools read the rig at its real size.

The rig's mannequin (mannequin.py) goes into an FBX only when asked (``mannequin=True``: a mesh
skinned to the armature, one cluster per bone); other meshes parented to the rig always go.  A
.blend copy keeps the mannequins unless ``mannequin=False``.

Atomic writes: the file is written as ``.NAME.tmp-PID-N.EXT`` beside the target, fsynced and
renamed over it (with ``overwrite=False`` it is hard-linked to the target instead, which fails if
the target appeared meanwhile: a user's file is never replaced). When writing fails (a full disk,
an exporter error) the temporary file is removed, the previous file stays as it was, and the error
names the target: ``OSError(ENOSPC, "cannot write PATH: No space left on device ...")`` for a full
disk. :func:`remove_stale_temp_files` removes what a killed writer left behind.
"""
import errno
import itertools
import os
import re

import bpy

FBX_SETTINGS = dict(
    use_selection=True,
    object_types={"ARMATURE", "MESH"},
    add_leaf_bones=False,
    bake_anim=True,
    bake_anim_use_nla_strips=False,
    bake_anim_use_all_actions=False,
    bake_anim_force_startend_keying=True,
    bake_anim_step=1.0,
    bake_anim_simplify_factor=0.0,
    axis_forward="-Z",
    axis_up="Y",
    primary_bone_axis="Y",
    secondary_bone_axis="X",
    use_armature_deform_only=False,
    armature_nodetype="NULL",
    apply_scale_options="FBX_SCALE_NONE",
    path_mode="AUTO",
)


_counter = itertools.count()


def _temp_path(path):
    d, base = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(base)
    return os.path.join(d, f".{stem}.tmp-{os.getpid()}-{next(_counter)}{ext}")


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temp_files(path):
    """Removes the temporary files of ``path`` (see _temp_path; Blender's own ``@`` files for .blend
    too) whose writer process is gone, e.g. killed during a write. Returns the removed paths."""
    d, base = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(base)
    pattern = re.compile(r"\." + re.escape(stem) + r"\.tmp-(\d+)(?:-\d+)?" + re.escape(ext) + r"@?")
    removed = []
    try:
        names = os.listdir(d)
    except FileNotFoundError:
        return removed
    for name in names:
        m = pattern.fullmatch(name)
        if m and not _pid_alive(int(m.group(1))):
            try:
                os.remove(os.path.join(d, name))
                removed.append(os.path.join(d, name))
            except FileNotFoundError:
                pass
    return removed


def _fsync_path(p, directory=False):
    fd = os.open(p, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _commit(tmp, path, overwrite=True):
    """Makes the written temporary file ``tmp`` the file ``path``: fsync, then rename (or, without
    ``overwrite``, a hard link that fails when ``path`` exists, so nothing is ever replaced)."""
    _fsync_path(tmp)
    if overwrite:
        os.replace(tmp, path)
    else:
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise FileExistsError(errno.EEXIST, f"cannot write {path}: it exists (overwrite replaces it)") from None
        except OSError as e:  # file systems without hard links
            if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
                raise
            if os.path.exists(path):
                raise FileExistsError(errno.EEXIST, f"cannot write {path}: it exists (overwrite replaces it)") from None
            os.replace(tmp, path)
        else:
            os.remove(tmp)
    _fsync_path(os.path.dirname(os.path.abspath(path)) or ".", directory=True)


def _no_space(e):
    while e is not None:
        if getattr(e, "errno", None) == errno.ENOSPC or "No space left on device" in str(e) or "Errno 28" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


def _write_error(path, e):
    """The error to raise when writing ``path`` failed with ``e``: it names the target file."""
    if isinstance(e, OSError) and str(path) in str(e):
        return e
    if _no_space(e):
        return OSError(errno.ENOSPC, f"cannot write {path}: No space left on device (the previous file, if any, "
                                     "is unchanged)")
    if isinstance(e, OSError):
        return OSError(e.errno, f"cannot write {path}: {e.strerror or e}")
    return RuntimeError(f"cannot write {path}: {e}")


def _discard(tmp):
    for p in (tmp, tmp + "@"):  # Blender saves a .blend as PATH@ first
        try:
            os.remove(p)
        except FileNotFoundError:
            pass


class _take_named:
    """Context manager: ``scene`` is named ``name`` while it is open (the FBX exporter names its one
    take after the scene); a scene that has that name meanwhile gets a temporary one.  Both names
    come back on exit, whatever happened."""

    def __init__(self, scene, name):
        self.scene, self.name, self.renamed = scene, name, []

    def __enter__(self):
        if not self.name or self.scene.name == self.name:
            return self
        other = bpy.data.scenes.get(self.name)
        if other is not None:
            self.renamed.append((other, other.name))
            other.name = f"{self.name}.vmdm-tmp-{os.getpid()}"
        self.renamed.insert(0, (self.scene, self.scene.name))
        self.scene.name = self.name
        return self

    def __exit__(self, *exc):
        for sc, name in self.renamed:  # ours first: it frees the other scene's name
            sc.name = name
        return False


def export_fbx(path, rig, frame_range=None, mannequin=False, overwrite=True, root_motion="NONE", engine="DEFAULT",
               root_smooth=None, **overrides):
    """Writes ``rig`` (with its child meshes, its mannequin only with ``mannequin``) and its
    current action to ``path`` as one take named after the action, atomically (see the module's notes; ``overwrite=False``: fail
    with FileExistsError rather than replace a file that exists).

    frame_range: (first, last); default the assigned action's range.  ``root_motion`` "NONE",
    "IN_PLACE" or "ROOT_BONE" and ``engine`` "DEFAULT", "UNREAL" or "UNITY" (root_motion.py; an
    SMPL rig only): a temporary engine rig is written instead, with the trajectory filtered over
    ``root_smooth`` seconds (None: root_motion.DEFAULT_SMOOTH_S), and removed after.
    ``overrides`` change FBX_SETTINGS (e.g. ``global_scale``).  Returns the path."""
    if rig is None or rig.type != "ARMATURE":
        raise ValueError("export needs an armature")
    if root_motion != "NONE" or engine != "DEFAULT":
        return _export_engine_fbx(path, rig, frame_range, mannequin, overwrite, root_motion, engine, root_smooth,
                                  overrides)
    return _export_fbx(path, rig, frame_range, mannequin, overwrite, overrides)


def _export_engine_fbx(path, rig, frame_range, mannequin, overwrite, mode, engine, smooth, overrides):
    """export_fbx through a temporary engine rig (root_motion.engine_rig) named as ``rig`` (which
    is renamed meanwhile), its take named after ``rig``'s action."""
    from . import root_motion
    from .mannequin import is_mannequin

    root_motion.check(mode, engine)
    meshes = [c for c in rig.children if c.type == "MESH" and (mannequin or not is_mannequin(c))]
    name, take = rig.name, rig.animation_data.action.name if rig.animation_data and rig.animation_data.action else None
    smooth = root_motion.DEFAULT_SMOOTH_S if smooth is None else smooth
    rig.name = f"{name}.vmdm-export-{os.getpid()}"
    obj = None
    try:
        obj, _ = root_motion.engine_rig(rig, mode, engine, smooth=smooth, meshes=meshes, name=name)
        settings = dict(root_motion.ENGINE_FBX[engine][1], use_custom_props=True, **overrides)
        return _export_fbx(path, obj, frame_range, True, overwrite, settings, take=take)
    finally:
        if obj is not None:
            root_motion.remove_engine_rig(obj)
        rig.name = name


def _export_fbx(path, rig, frame_range, mannequin, overwrite, overrides, take=None):
    from .mannequin import is_mannequin

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    scene = bpy.context.scene
    view_layer = bpy.context.view_layer
    action = rig.animation_data.action if rig.animation_data else None
    if frame_range is None and action is not None:
        frame_range = tuple(int(round(x)) for x in action.frame_range)
    kept = ([o for o in bpy.context.selected_objects], view_layer.objects.active, scene.frame_start, scene.frame_end)
    tmp = _temp_path(path)
    try:
        for o in kept[0]:
            o.select_set(False)
        for o in [rig] + [c for c in rig.children if c.type == "MESH" and (mannequin or not is_mannequin(c))]:
            o.select_set(True)
        view_layer.objects.active = rig
        if frame_range is not None:
            scene.frame_start, scene.frame_end = frame_range
        settings = dict(FBX_SETTINGS, **overrides)
        try:
            with _take_named(scene, take or (action.name if action is not None else None)):
                result = bpy.ops.export_scene.fbx(filepath=tmp, **settings)
            if "FINISHED" not in result:
                raise RuntimeError(f"FBX export of '{rig.name}' failed")
            with open(tmp, "rb") as f:  # an exporter that reported success but wrote no whole header
                if f.read(18) != b"Kaydara FBX Binary":
                    raise RuntimeError("the exporter wrote no FBX")
            _commit(tmp, path, overwrite)
        except FileExistsError:
            raise
        except Exception as e:
            raise _write_error(path, e) from e
    finally:
        _discard(tmp)
        for o in bpy.context.selected_objects:
            o.select_set(False)
        for o in kept[0]:
            o.select_set(True)
        view_layer.objects.active = kept[1]
        scene.frame_start, scene.frame_end = kept[2], kept[3]
    return path


def save_blend(path, compress=True, mannequin=True, overwrite=True):
    """Saves a copy of the current file to ``path`` (the open file keeps its own name), atomically
    as export_fbx; without ``mannequin``, the copy leaves out the rigs' mannequins (they stay in
    the open file)."""
    from .mannequin import is_mannequin

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = _temp_path(path)
    # Objects in no collection are not written: unlink the mannequins for the save, then put them back.
    unlinked = [] if mannequin else [(o, list(o.users_collection)) for o in bpy.data.objects if is_mannequin(o)]
    try:
        for obj, collections in unlinked:
            for c in collections:
                c.objects.unlink(obj)
        try:
            result = bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, compress=compress, check_existing=False)
            if "FINISHED" not in result or not os.path.exists(tmp):
                raise RuntimeError("Blender did not save the file")
            _commit(tmp, path, overwrite)
        except FileExistsError:
            raise
        except Exception as e:
            raise _write_error(path, e) from e
    finally:
        for obj, collections in unlinked:
            for c in collections:
                c.objects.link(obj)
        _discard(tmp)
    return path
