"""The geometry the add-on needs in Blender, without ``vmdm._core``: numpy only (Blender ships numpy).

When the engine runs in Blender's Python (runtime.engine_mode() "IN_BLENDER") the add-on uses
``vmdm``'s conversions, the C++ ones (SPEC §2: one implementation of each conversion).  When it
runs as a separate process (engine.py: another Python ABI, a library missing, or chosen in the
preferences), ``vmdm`` is never imported into Blender, and the few conversions that baking and
reading actions need come from here: :func:`runtime.geometry` hands out one or the other, with the
same names, so bake.py, rig.py and api.py have one code path.  tests/python/test_addon.py checks
these against the C++ ones.

- ``axes``: ``vmdm/axes.py`` itself (pure numpy), loaded from its file, not a copy;
- ``skeleton("smpl24")``: names, parents and rest joints from ``smpl24.json`` beside this file (what
  ``vmdm.skeleton("smpl24")`` gives, checked by the tests);
- ``axis_angle_to_matrix``, ``matrix_to_quaternion``, ``quaternion_to_matrix``,
  ``matrix_to_axis_angle``, ``quaternion_continuity``: (..., 3) / (..., 3, 3) / (..., 4) float64,
  quaternions (w, x, y, z) with w >= 0, axis-angle angles in [0, pi], as the core returns them;
- ``Motion``: poses, trans, fps, labels, source (the attributes bake.py reads of a ``vmdm.Motion``).
"""
import importlib.util
import json
import os
import sys
from dataclasses import dataclass, field

import numpy as np

_HERE = os.path.dirname(os.path.realpath(__file__))


# --- axes: the one Y-up <-> Z-up map, vmdm/axes.py, loaded without the vmdm package ---------------

def _axes_candidates():
    from . import runtime

    folders = [runtime.preferred_vmdm_path(), runtime.DEFAULT_VMDM_PATH, *sys.path]
    out = [os.path.join(f, "vmdm", "axes.py") for f in folders if f]
    out.append(os.path.join(runtime.REPO_DIR, "python", "vmdm", "axes.py"))  # the source tree
    return out


def _load_axes():
    for path in _axes_candidates():
        if os.path.isfile(path):
            spec = importlib.util.spec_from_file_location(f"{__package__ or 'vmdm_blender'}._vmdm_axes", path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)  # numpy only: it imports nothing of vmdm
            return module
    from .runtime import VmdmUnavailable

    raise VmdmUnavailable("Cannot find vmdm/axes.py (the package's Y-up <-> Z-up map) next to the vmdm engine; "
                          "set Preferences > Add-ons > vMDM > 'vmdm python path' to the build's python folder.")


class _LazyAxes:
    _module = None

    def __getattr__(self, name):
        if _LazyAxes._module is None:
            _LazyAxes._module = _load_axes()
        return getattr(_LazyAxes._module, name)


axes = _LazyAxes()


# --- skeleton -----------------------------------------------------------------------------------

@dataclass
class Skeleton:
    names: list
    parents: list
    rest_joints: np.ndarray  # (J, 3) metres, Y up


_skeleton = None


def skeleton(name="smpl24"):
    global _skeleton
    if name not in ("smpl24", "smpl"):
        raise ValueError(f"the add-on knows the smpl24 skeleton only, not '{name}'")
    if _skeleton is None:
        with open(os.path.join(_HERE, "smpl24.json")) as f:
            d = json.load(f)
        _skeleton = Skeleton(list(d["names"]), [int(p) for p in d["parents"]],
                             np.array(d["rest_joints"], dtype=np.float64))
    return _skeleton


# --- motions ------------------------------------------------------------------------------------

@dataclass
class Motion:
    """What the add-on reads of a ``vmdm.Motion``: poses (F, 24, 3) axis-angle, trans (F, 3) pelvis
    position (metres, Y up), fps, labels, source; ``seed`` and ``row`` are set by the engine."""
    poses: np.ndarray
    trans: np.ndarray
    fps: float = 30.0
    labels: dict = field(default_factory=dict)
    source: str = ""

    @property
    def num_frames(self):
        return int(self.trans.shape[0])


# --- rotation conversions -----------------------------------------------------------------------

def axis_angle_to_matrix(aa):
    """(..., 3) rotation vectors -> (..., 3, 3) (Rodrigues; the small-angle series near 0)."""
    aa = np.asarray(aa, dtype=np.float64)
    theta2 = np.sum(aa * aa, axis=-1)[..., None, None]
    theta = np.sqrt(theta2)
    small = theta2 < 1e-12
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    x, y, z = aa[..., 0], aa[..., 1], aa[..., 2]
    zero = np.zeros_like(x)
    K = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    return np.eye(3) + a * K + b * (K @ K)


def matrix_to_quaternion(R):
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (w, x, y, z), w >= 0 (Shepperd's method:
    the largest of the four diagonal combinations is the pivot)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    cand = np.stack([
        np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
        np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
        np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1)], -2)  # row k: 4 q_k q
    diag = np.stack([cand[..., 0, 0], cand[..., 1, 1], cand[..., 2, 2], cand[..., 3, 3]], -1)
    k = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q):
    """(..., 4) quaternions (w, x, y, z; normalised here) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def matrix_to_axis_angle(R):
    """(..., 3, 3) rotations -> (..., 3) rotation vectors, angle in [0, pi]."""
    q = matrix_to_quaternion(R)
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    w = q[..., :1]
    small = n < 1e-8
    scale = np.where(small, 2.0 / np.maximum(w, 1e-12), 2.0 * np.arctan2(n, w) / np.where(small, 1.0, n))
    return v * scale


def quaternion_continuity(q, time_dim=0):
    """(..., 4) quaternions with the sign of each chosen so that consecutive ones along
    ``time_dim`` have a non-negative dot product (QuaterNet); the first keeps its sign."""
    q = np.moveaxis(np.array(q, dtype=np.float64), time_dim, 0)
    for t in range(1, q.shape[0]):
        flip = np.sum(q[t] * q[t - 1], axis=-1, keepdims=True) < 0
        q[t] = np.where(flip, -q[t], q[t])
    return np.moveaxis(q, 0, time_dim)
