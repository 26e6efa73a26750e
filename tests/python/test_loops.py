"""Loops (Model.generate_loop, vmdm/loop.py) and root trajectories (vmdm/root.py).

The seams are judged with the measure of the long motions' window seams (vmdm.seams, as
bench/control_quality.py), against the 95th percentile of the same quantities at every frame of
the bench's real clips (Bandai-Namco walks and runs)."""
import importlib.util

import numpy as np
import pytest

import vmdm
from conftest import ROOT
from vmdm.loop import _yaw
from vmdm.root import root_trajectory, to_root_frame
from vmdm.seams import jump_p95, jumps, loop_seam_jumps

IN_PLACE_LABELS = ("bye", "wave-both-hands", "dance-short", "respond")


def _bench():
    spec = importlib.util.spec_from_file_location("control_quality", ROOT / "bench" / "control_quality.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def real_p95(shared_dir):
    """(velocity, acceleration) jump p95 of the bench's real clips."""
    bench = _bench()
    data = shared_dir / "data" / "bandai-namco" / "dataset-1" / "data"
    names = sorted(p.name for p in data.glob("*walk*.bvh"))[:12] + sorted(p.name for p in data.glob("*run*.bvh"))[:6]
    clips = [bench.resample(c, 30.0) for c in bench.real_clips(shared_dir, names)]
    return jump_p95(c.positions for c in clips if c.num_frames >= 120)


@pytest.fixture(scope="module")
def default_model(root_dir):
    return vmdm.load_model(root_dir / "models" / "default.pt")


def test_loops_close_within_the_real_p95(default_model, real_p95):
    """Walk (travelling) and an in-place label: at the wrap (last frame -> first, one cycle's
    travel on) and at both ends of the inpainted gap, the velocity and acceleration jumps at the
    first frame after the seam are at most the real clips' p95; the loop travels uniformly (walk)
    or stays on its spot, and faces the same way at both ends."""
    p95_v, p95_a = real_p95
    content = default_model.labels["content"]
    in_place = next(c for c in IN_PLACE_LABELS if c in content)
    print(f"real p95: velocity jump {p95_v * 1e3:.2f} mm/frame^2, acceleration jump {p95_a * 1e3:.2f} mm/frame^3")
    for label, travelling in (("walk", True), (in_place, False)):
        loops = default_model.generate_loop(0, labels={"content": label}, travelling=travelling, steps=20, seed=0,
                                            num=4)
        for i, L in enumerate(loops):
            assert L.num_frames == default_model.meta["window"] and L.loop
            wrap = loop_seam_jumps(L.positions, L.travel)
            v, a = jumps(L.positions)
            g0, e = L.regenerated[0], L.regenerated[-1] + 1  # first generated frame, first kept one after
            seams = {"wrap": (wrap["velocity"], wrap["acceleration"]), "gap start": (v[g0], a[g0]),
                     "gap end": (v[e], a[e])}
            print(f"{label} loop {i}: travel {np.linalg.norm(L.travel):.2f} m/cycle; "
                  + "; ".join(f"{k} v {x * 1e3:.2f} a {y * 1e3:.2f} mm" for k, (x, y) in seams.items()))
            for name, (x, y) in seams.items():
                assert x <= p95_v, (label, i, name, "velocity", x, p95_v)
                assert y <= p95_a, (label, i, name, "acceleration", y, p95_a)
            yaw = _yaw(L.poses)
            assert abs(np.rad2deg(yaw[-1] + (yaw[1] - yaw[0]) - yaw[0])) < 15  # facing back where it started
            if travelling:
                assert np.linalg.norm(L.travel) > 0.5 and abs(L.travel[1]) < 1e-9
            else:
                assert np.allclose(L.travel, 0.0)
                next_step = np.linalg.norm(L.trans[0, [0, 2]] - L.trans[-1, [0, 2]])
                assert next_step < 0.05  # back on its spot


def test_loop_arguments(default_model):
    with pytest.raises(ValueError, match="at least 8 frames"):
        default_model.generate_loop(4)
    with pytest.raises(ValueError, match="gap"):
        default_model.generate_loop(32, gap=40)
    long = default_model.generate_loop(90, labels={"content": "walk"}, steps=5, seed=1)[0]  # beyond the window
    assert long.num_frames == 90 and np.isfinite(long.positions).all()


def test_root_trajectory_and_root_frame_give_the_motion_back():
    """to_root_frame is the motion relative to the root: turning it back and adding the root's
    floor position gives the pelvis back; smoothing keeps a straight line straight (no bent ends)."""
    rng = np.random.default_rng(0)
    F = 60
    poses = rng.normal(scale=0.1, size=(F, 24, 3))
    poses[:, 0] = [0.0, 0.3, 0.0] + rng.normal(scale=0.05, size=(F, 3))  # facing about 17 deg off +Z
    trans = np.column_stack([0.02 * np.arange(F), 0.9 + 0.01 * np.sin(np.arange(F)), 0.03 * np.arange(F)])
    floor, yaw = root_trajectory(poses, trans)
    assert np.allclose(floor, trans[:, [0, 2]])
    local_poses, local_trans = to_root_frame(poses, trans, floor, yaw)
    assert np.allclose(local_trans[:, [0, 2]], 0.0, atol=1e-9)  # the pelvis stands on its root
    assert np.allclose(_yaw(local_poses), 0.0, atol=1e-9)        # and faces the root's way
    smooth_floor, smooth_yaw = root_trajectory(poses, trans, sigma=6.0)
    assert np.abs(smooth_floor - trans[:, [0, 2]]).max() < 1e-6  # a straight line stays as it is, ends too
    assert np.ptp(smooth_yaw) < np.ptp(yaw)
    back_poses, back_trans = to_root_frame(local_poses, local_trans, -smooth_floor * 0, -yaw)
    assert np.allclose(back_trans[:, [0, 2]] + floor, trans[:, [0, 2]], atol=1e-9)
    assert np.allclose(vmdm.fk(back_poses, back_trans + np.column_stack([floor[:, 0], 0 * yaw, floor[:, 1]])),
                       vmdm.fk(poses, trans), atol=1e-6)
