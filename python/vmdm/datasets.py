"""Dataset converters that are simpler in Python: HumanAct12's pickle.

``humanact12poses.pkl`` (as distributed with ACTOR / MDM) is a pickled dict::

    {"poses": [ (F, 72) float axis-angle SMPL poses, ... ],
     "joints3D": [ (F, 24, 3) joint positions, ... ],      # optional here
     "y": [ action id 0..11, ... ]}

Unpickling runs code chosen by the file, so it goes through :class:`RestrictedUnpickler`, which
admits only numpy's array/dtype/scalar reconstruction functions and plain builtin containers and
raises ``pickle.UnpicklingError`` for anything else (``os.system``, ``builtins.eval``, ...).

:func:`convert_humanact12` writes the clips as a vMDM motion collection (.npz, keys in
``cpp/include/vmdm/data/motion_io.h``), which ``vmdm prepare --source humanact12`` reads::

    /usr/bin/python3 -m vmdm.datasets humanact12 --input humanact12poses.pkl --out clips.npz

Axes: HumanAct12 was captured in camera coordinates, whose "up" is not vMDM's +Y. The up axis
is detected from the data (``up="auto"``): the axis among +-X, +-Y, +-Z along which the head sits
highest above the ankles on average, and the whole clip (root rotation, root position, joints)
is turned by the rotation that takes it to +Y. ``up`` may also name the axis ("y", "-y", "z",
"-z", "x", "-x"). The root position is the pelvis of ``joints3D`` (zero when the file has none).
"""
import argparse
import json
import pickle
import sys

import numpy as np

HUMANACT12_ACTIONS = (
    "warm_up", "walk", "run", "jump", "drink", "lift_dumbbell",
    "sit", "eat", "turn_steering_wheel", "phone", "boxing", "throw",
)

# What a pickle of numpy arrays in plain containers needs, and nothing that can run commands.
_ALLOWED_GLOBALS = frozenset(
    [(m, "_reconstruct") for m in ("numpy.core.multiarray", "numpy._core.multiarray")]
    + [(m, "scalar") for m in ("numpy.core.multiarray", "numpy._core.multiarray")]
    + [(m, "_frombuffer") for m in ("numpy.core.numeric", "numpy._core.numeric")]
    + [("numpy", "ndarray"), ("numpy", "dtype")]
    + [("_codecs", "encode")]  # protocol-2 pickles store bytes as _codecs.encode(text, 'latin1')
    + [("collections", "OrderedDict")]
    + [("builtins", n) for n in ("list", "dict", "tuple", "set", "frozenset", "int", "float",
                                 "complex", "bool", "str", "bytes", "bytearray", "slice", "range")]
    + [("__builtin__", n) for n in ("list", "dict", "tuple", "set", "frozenset", "int", "float",
                                    "complex", "bool", "str", "bytes", "bytearray", "slice")]
)


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that only rebuilds numpy arrays, numpy scalars/dtypes and builtin values."""

    def find_class(self, module, name):
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"refusing to load global '{module}.{name}': this file may only hold numpy arrays "
            "and plain builtin values (restricted unpickler)")

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("refusing persistent references in a restricted pickle")


def restricted_load(path):
    """Unpickles a file with :class:`RestrictedUnpickler`."""
    with open(path, "rb") as f:
        return RestrictedUnpickler(f, encoding="latin1").load()


def restricted_loads(data):
    import io
    return RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()


# rotation taking each axis to +Y (columns act on column vectors)
_UP_ROTATIONS = {
    "y": np.eye(3),
    "-y": np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float),   # Rx(180)
    "z": np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float),     # Rx(-90): (x, y, z) -> (x, z, -y)
    "-z": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float),    # Rx(90)
    "x": np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float),     # Rz(90)
    "-x": np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float),    # Rz(-90)
}
_HEAD, _ANKLES = 15, (7, 8)


def detect_up(joints):
    """The axis name ("y", "-z", ...) along which the head is highest above the ankles, (..., 24, 3)."""
    j = np.asarray(joints, float).reshape(-1, joints.shape[-2], 3)
    up = (j[:, _HEAD] - j[:, list(_ANKLES)].mean(1)).mean(0)
    k = int(np.argmax(np.abs(up)))
    return ("-" if up[k] < 0 else "") + "xyz"[k]


def _rotate_root(poses, R):
    """Left-multiplies every frame's root rotation (axis-angle, (F, 24, 3)) by R."""
    from . import _core  # C++ conversions: one implementation of each (SPEC §2)
    root = _core.axis_angle_to_matrix(np.ascontiguousarray(poses[:, 0], dtype=np.float64))
    poses = poses.copy()
    poses[:, 0] = _core.matrix_to_axis_angle(np.einsum("ij,fjk->fik", R, root))
    return poses


def convert_humanact12(pkl_path, out_path, fps=20.0, up="auto"):
    """humanact12poses.pkl -> vMDM motion collection .npz. Returns the number of clips."""
    data = restricted_load(pkl_path)
    if not isinstance(data, dict) or "poses" not in data or "y" not in data:
        raise ValueError(f"{pkl_path}: expected a dict with 'poses' and 'y' (humanact12poses.pkl)")
    poses_list, actions = data["poses"], data["y"]
    joints_list = data.get("joints3D")
    if len(poses_list) != len(actions) or (joints_list is not None and len(joints_list) != len(poses_list)):
        raise ValueError(f"{pkl_path}: 'poses', 'y' and 'joints3D' must have one entry per clip")
    if up not in ("auto", *_UP_ROTATIONS):
        raise ValueError(f"up must be 'auto' or one of {sorted(_UP_ROTATIONS)}, got {up!r}")
    lengths, all_poses, all_trans, labels, sources = [], [], [], [], []
    for i, p in enumerate(poses_list):
        p = np.asarray(p, dtype=np.float64)
        if p.ndim == 2 and p.shape[1] == 72:
            p = p.reshape(-1, 24, 3)
        if p.ndim != 3 or p.shape[1:] != (24, 3):
            raise ValueError(f"{pkl_path}: clip {i}: expected poses (F, 72), got {p.shape}")
        F = p.shape[0]
        joints = None
        if joints_list is not None:
            joints = np.asarray(joints_list[i], dtype=np.float64)
            if joints.shape != (F, 24, 3):
                raise ValueError(f"{pkl_path}: clip {i}: expected joints3D ({F}, 24, 3), got {joints.shape}")
        axis = up
        if axis == "auto":
            if joints is None:
                from . import fk
                joints = fk(p, np.zeros((F, 3)))
            axis = detect_up(joints)
        R = _UP_ROTATIONS[axis]
        trans = joints[:, 0] if joints is not None and joints_list is not None else np.zeros((F, 3))
        all_poses.append(_rotate_root(p, R))
        all_trans.append(trans @ R.T)
        a = int(np.asarray(actions[i]).reshape(-1)[0])
        labels.append(json.dumps({"action": HUMANACT12_ACTIONS[a] if 0 <= a < len(HUMANACT12_ACTIONS) else str(a)}))
        sources.append(f"{pkl_path}#{i}")
        lengths.append(F)
    C = len(lengths)
    if C == 0:
        raise ValueError(f"{pkl_path}: no clips")
    tmp = str(out_path) + ".tmp.npz"
    np.savez(tmp,
             format=np.array("vmdm.motions"),
             lengths=np.array(lengths, dtype=np.int64),
             fps=np.full(C, float(fps)),
             poses=np.concatenate(all_poses).astype(np.float32),
             trans=np.concatenate(all_trans).astype(np.float32),
             skeleton=np.array("smpl24"),
             labels=np.array(labels),
             sources=np.array(sources))
    import os
    os.replace(tmp, out_path)  # atomic: readers never see half a file
    return C


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python3 -m vmdm.datasets",
                                     description="Dataset converters for vmdm prepare.")
    sub = parser.add_subparsers(dest="command", required=True)
    h = sub.add_parser("humanact12", help="humanact12poses.pkl -> motion collection .npz")
    h.add_argument("--input", required=True, help="humanact12poses.pkl")
    h.add_argument("--out", required=True, help=".npz to write")
    h.add_argument("--fps", type=float, default=20.0, help="frame rate of the clips (default 20)")
    h.add_argument("--up", default="auto", help="up axis of the data: auto (detected), y, -y, z, -z, x, -x")
    args = parser.parse_args(argv)
    try:
        n = convert_humanact12(args.input, args.out, fps=args.fps, up=args.up)
    except (OSError, ValueError, pickle.UnpicklingError) as e:
        print(f"vmdm.datasets humanact12: error: {e}", file=sys.stderr)
        return 1
    print(f"vmdm.datasets humanact12: {n} clips -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
