"""``Motion``: an SMPL-skeleton motion with numpy arrays (SPEC §3), and file helpers."""
import json
from dataclasses import dataclass, field

import numpy as np

from . import _core


@dataclass
class Motion:
    """poses (F, J, 3) local axis-angle, trans (F, 3) pelvis position (metres, Y up), fps, labels.

    ``positions`` (F, J, 3) is FK(poses, trans); it is computed on first use when not given.
    """

    poses: np.ndarray
    trans: np.ndarray
    fps: float = 30.0
    labels: dict = field(default_factory=dict)
    _positions: np.ndarray = None
    source: str = ""

    @property
    def num_frames(self):
        return int(self.trans.shape[0])

    @property
    def positions(self):
        if self._positions is None:
            skel = "humanml22" if self.poses.shape[1] == 22 else "smpl24"
            self._positions = _core.fk(self.poses, self.trans, skel)[0]
        return self._positions

    @classmethod
    def from_dict(cls, d):
        return cls(poses=np.asarray(d["poses"]), trans=np.asarray(d["trans"]), fps=float(d["fps"]),
                   labels=dict(d.get("labels", {})), _positions=d.get("positions"), source=d.get("source", ""))

    def save_npz(self, path):
        """Writes the motion-file keys of motion_io.h (format "vmdm.motion")."""
        skel = "humanml22" if self.poses.shape[1] == 22 else "smpl24"
        np.savez(path, format=np.array("vmdm.motion"), poses=self.poses.astype(np.float32),
                 trans=self.trans.astype(np.float32), positions=self.positions.astype(np.float32),
                 fps=np.float64(self.fps), skeleton=np.array(skel), labels=np.array(json.dumps(self.labels)),
                 source=np.array(self.source))

    def save_bvh(self, path):
        """SMPL-24 BVH in centimetres (Blender: import with scale 0.01)."""
        write_bvh(path, self.poses, self.trans, self.fps)

    def __repr__(self):
        return f"<vmdm.Motion {self.num_frames} frames @ {self.fps:g} fps, labels={self.labels}>"


def read_bvh(path, length_scale=None):
    """Reads any BVH into a dict on its own skeleton (names, parents, offsets, local_rotations,
    root_positions, world_positions, fps ...): metres, Y up. See ``retarget`` for SMPL."""
    return _core.read_bvh(str(path), length_scale)


def write_bvh(path, poses, trans, fps, units_per_metre=100.0):
    """Writes an SMPL-24 motion (poses (F, 24, 3), trans (F, 3)) as BVH, atomically."""
    return _core.write_bvh(str(path), np.asarray(poses, dtype=np.float64), np.asarray(trans, dtype=np.float64),
                           float(fps), units_per_metre)


def retarget(path, preset, asf=None, report=False):
    """Retargets a BVH (or an AMC with ``asf``) onto SMPL-24 with a preset (name or .json path).

    Returns a ``Motion``; with ``report=True`` a (Motion, report dict) pair (bone-direction errors
    per limb, flips, foot contact).
    """
    d = _core.retarget_file(str(path), preset, str(asf) if asf else "", report)
    motion = Motion.from_dict(d)
    return (motion, d["report"]) if report else motion
