"""vMDM: human-motion diffusion with a C++ core.

A thin layer over the pybind11 module ``vmdm._core``: numpy arrays in and out, one implementation
of every conversion (the C++ one). Conventions (SPEC §2): metres, Y up, facing +Z; quaternions
(w, x, y, z); 6D = first two matrix rows; Euler = Blender 'XYZ' (R = Rz Ry Rx).
"""
import numpy as np

from . import _core
from ._core import (  # noqa: F401  (re-exported API)
    Skeleton,
    FOOT_JOINTS,
    has_fast_bf16,
    cpu_allocator_stats,
    release_cached_memory,
    skeleton,
    axis_angle_to_matrix,
    axis_angle_to_quaternion,
    axis_angle_to_rotation_6d,
    axis_angle_to_euler_xyz,
    quaternion_to_matrix,
    quaternion_to_axis_angle,
    quaternion_to_rotation_6d,
    quaternion_to_euler_xyz,
    rotation_6d_to_matrix,
    rotation_6d_to_axis_angle,
    rotation_6d_to_quaternion,
    rotation_6d_to_euler_xyz,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    matrix_to_rotation_6d,
    matrix_to_euler_xyz,
    euler_xyz_to_matrix,
    euler_xyz_to_axis_angle,
    euler_xyz_to_quaternion,
    euler_xyz_to_rotation_6d,
    quaternion_normalize,
    quaternion_continuity,
    matrix_project_to_rotation,
    convert_rotation,
    canonicalize,
    canonicalize_positions,
    representations,
    feature_dim,
    encode,
    gaussian_smooth,
    smoothness,
    mirror_positions,
    mirror_rotations,
    mirror_trans,
    mirror_contacts,
    foot_skating,
    stance_drift,
    pelvis_speed,
    parse_label_schedule,
)

from ._core import CancelToken, CheckpointError, MotionFileError, SamplingCancelled  # noqa: F401
from .model import Model, load_model  # noqa: F401
from .motion import Motion, read_bvh, retarget, write_bvh  # noqa: F401

__version__ = _core.__version__

ROTATION_FORMATS = ("axis_angle", "quaternion", "rotation_6d", "matrix", "euler_xyz")


def fk(poses, trans, skeleton="smpl24", return_rotations=False):
    """Forward kinematics.

    poses: (..., J, 3) local axis-angle; trans: (..., 3) pelvis world position.
    Returns positions (..., J, 3), and the global rotations (..., J, 3, 3) if ``return_rotations``.
    """
    positions, rotations = _core.fk(poses, trans, skeleton)
    return (positions, rotations) if return_rotations else positions


def decode(rep, features, skeleton="smpl24"):
    """Features (..., F, D) of representation ``rep`` -> dict with ``positions`` (..., F, J, 3) and
    ``trans``; rotation representations also give ``poses`` (axis-angle) and ``local_rotations``."""
    return _core.decode(rep, features, skeleton)


def ik(positions, skeleton="smpl24", refine=0):
    """Joint positions (..., J, 3) -> dict(poses, trans, positions (FK of the solution), residual).

    Closed form (Kabsch for branching joints, swing from the parent for the rest; see ik.h), then
    ``refine`` gradient steps through FK."""
    return _core.ik(positions, skeleton, refine)


def foot_lock(poses, trans, fps, skeleton="smpl24", max_height=0.05, max_speed=0.5, min_frames=3, blend_frames=4,
              max_vertical_speed=0.10, contacts=None):
    """Pins sliding feet (foot contact IK; see foot_lock.h).

    poses (N, F, J, 3) or (F, J, 3) axis-angle, trans (N, F, 3) or (F, 3). A toe in contact by
    :func:`foot_contacts` (lower than ``max_height`` above the clip's floor, vertically slower than
    ``max_vertical_speed``; or ``contacts`` (..., F, 4) as given, e.g. predicted) and horizontally
    slower than ``max_speed`` (m/s) for at least ``min_frames`` frames is held at one place, faded
    in and out over ``blend_frames``; a two-bone IK moves hip, knee and ankle, nothing else changes.
    Returns dict(poses, trans, positions, contact (..., F, 2) bool, contacts, clamped_frames,
    slide_before, slide_after)."""
    return _core.foot_lock(poses, trans, fps, skeleton, max_height, max_speed, min_frames, blend_frames,
                           max_vertical_speed, _flags(contacts))


def foot_contacts(positions, fps, max_height=0.05, max_vertical_speed=0.10):
    """Foot contacts (..., F, 4) bool (left/right ankle, left/right toe) of positions (N, F, J, 3) or
    (F, J, 3): low above the clip's floor and vertically still. The one rule that ``vmdm prepare``,
    the foot-skating metric and foot locking use."""
    return _core.foot_contacts(positions, fps, max_height, max_vertical_speed)


def root_follow_feet(poses, trans, fps, skeleton="smpl24", contacts=None, weight=None):
    """The trans (..., F, 3) with the root's horizontal path moved so that toes planted on two
    consecutive frames do not move (the step before foot locking; foot_lock.h). ``weight`` (F) or
    (N, F) in [0, 1] scales the correction per frame (0 keeps the root as it is)."""
    return _core.root_follow_feet(poses, trans, fps, skeleton, _flags(contacts), weight)


def _flags(contacts):
    """Contact flags (bool or 0/1) as the float array the core reads, or None."""
    return None if contacts is None else np.asarray(contacts, dtype=np.float32)


def mirror(motion):
    """The left-right mirror of a :class:`vmdm.Motion` (SMPL-24 or HumanML3D-22): x -> -x, left and
    right joints swapped, labels kept (the augmentation of ``vmdm train --mirror``)."""
    skel = "smpl24" if motion.poses.shape[1] == 24 else "humanml22"
    out = Motion(poses=_core.mirror_rotations(motion.poses, skel), trans=_core.mirror_trans(motion.trans),
                 fps=motion.fps, labels=dict(motion.labels or {}), source=getattr(motion, "source", ""))
    return out


def load_evaluator(path):
    """The evaluator of ``vmdm eval`` (from ``vmdm train-evaluator``) as a classifier:
    ``load_evaluator(p).classify(positions)`` with canonical windows (N, window, J, 3) returns
    {head: [predicted class per window]}; ``.heads`` lists each head's classes."""
    return _core.Evaluator.load(str(path))


def read_asf_amc(asf, amc, fps=120.0, length_scale=None):
    """Reads a CMU ASF/AMC pair into a dict on its own skeleton (metres, Y up)."""
    return _core.read_asf_amc(str(asf), str(amc), fps, length_scale)
