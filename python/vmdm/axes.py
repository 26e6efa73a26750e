"""The one place where vMDM's Y-up world meets Blender's Z-up world (SPEC §2).

vMDM: right-handed, Y up, character facing +Z, left = +X.  Blender: right-handed, Z up, front view
looks along +Y, so a character facing Blender's -Y faces the camera.  The map is
(x, y, z) -> (x, -z, y): a proper rotation (+90 degrees about X), so rotations conjugate by it.
"""
import numpy as np

# Rows map vMDM coordinates to Blender coordinates.
YUP_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def points_to_blender(p):
    """(..., 3) vMDM points or directions -> Blender coordinates."""
    p = np.asarray(p, dtype=np.float64)
    return p @ YUP_TO_BLENDER.T


def points_from_blender(p):
    """(..., 3) Blender points -> vMDM coordinates."""
    p = np.asarray(p, dtype=np.float64)
    return p @ YUP_TO_BLENDER


def rotations_to_blender(R):
    """(..., 3, 3) rotation matrices in vMDM axes -> the same rotations in Blender axes (C R C^T)."""
    R = np.asarray(R, dtype=np.float64)
    return YUP_TO_BLENDER @ R @ YUP_TO_BLENDER.T
