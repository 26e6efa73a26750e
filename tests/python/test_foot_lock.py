"""vmdm.foot_lock: numpy in and out, sliding stance toes pinned, bad input refused."""
import os
import subprocess
import tempfile

import numpy as np
import pytest

import vmdm
from conftest import ROOT, VMDM

LEG_JOINTS = [1, 2, 4, 5, 7, 8]


def walking(frames=60, creep=0.1, dtype=np.float64):
    """Legs alternate stance and swing while the pelvis creeps forward, so stance toes slide."""
    t = np.arange(frames)

    def swing(start, length):
        phase = (t - start) / length
        return np.where((phase >= 0) & (phase < 1), np.sin(np.pi * phase), 0.0)

    sl, sr = swing(30, 15), swing(8, 15) + swing(53, 15)
    poses = np.zeros((frames, 24, 3))
    poses[:, 1, 0], poses[:, 4, 0], poses[:, 7, 0] = -0.15 - 0.6 * sl, 0.3 + 1.2 * sl, -0.15
    poses[:, 2, 0], poses[:, 5, 0], poses[:, 8, 0] = -0.15 - 0.6 * sr, 0.3 + 1.2 * sr, -0.15
    poses[:, 0, 1] = 0.05 * np.sin(t / 10)
    poses[:, 16, 2] = -1.2 + 0.2 * np.sin(t / 7)
    trans = np.stack([np.zeros(frames), np.full(frames, 0.9), creep * t / 30], -1)
    return poses.astype(dtype), trans.astype(dtype)


def locked_drift(positions, contact):
    """Largest horizontal distance of a locked toe from the first frame of its segment."""
    worst = 0.0
    for side, toe in enumerate((10, 11)):
        start = None
        for f in range(len(contact)):
            if not contact[f, side]:
                start = None
                continue
            start = f if start is None else start
            worst = max(worst, np.linalg.norm(positions[f, toe, [0, 2]] - positions[start, toe, [0, 2]]))
    return worst


def test_pins_sliding_toes_and_changes_only_the_legs():
    poses, trans = walking()
    before = vmdm.fk(poses, trans)
    r = vmdm.foot_lock(poses, trans, 30.0)
    assert r["poses"].shape == poses.shape and r["contact"].shape == (60, 2) and r["contact"].dtype == bool
    assert r["contacts"] >= 3 and r["clamped_frames"] == 0
    assert locked_drift(before, r["contact"]) > 0.03
    assert locked_drift(r["positions"], r["contact"]) < 0.002
    assert r["slide_after"] < 0.02 * r["slide_before"]
    others = [j for j in range(24) if j not in LEG_JOINTS]
    np.testing.assert_array_equal(r["poses"][:, others], poses[:, others])
    np.testing.assert_array_equal(r["trans"], trans)
    np.testing.assert_allclose(r["positions"], vmdm.fk(r["poses"], r["trans"]), atol=1e-12)


def test_batches_and_keeps_float32():
    poses, trans = walking(dtype=np.float32)
    r = vmdm.foot_lock(poses[None].repeat(2, 0), trans[None].repeat(2, 0), 30.0, blend_frames=2)
    assert r["poses"].dtype == np.float32 and r["poses"].shape == (2, 60, 24, 3)
    np.testing.assert_array_equal(r["poses"][0], r["poses"][1])
    assert np.isfinite(r["positions"]).all()


def test_refuses_bad_input():
    poses, trans = walking(20)
    with pytest.raises(ValueError, match="fps"):
        vmdm.foot_lock(poses, trans, 0.0)
    with pytest.raises(ValueError, match=r"24, 3"):
        vmdm.foot_lock(poses[:, :23], trans, 30.0)
    with pytest.raises(ValueError, match=r"foot_lock\(trans\)"):
        vmdm.foot_lock(poses, trans[:10], 30.0)
    with pytest.raises(ValueError, match="min_frames"):
        vmdm.foot_lock(poses, trans, 30.0, min_frames=0)
    with pytest.raises(TypeError, match=r"foot_lock\(poses\)"):
        vmdm.foot_lock(None, trans, 30.0)


def test_sampling_locks_feet_by_default():
    """Model.sample and `vmdm sample` pin feet in contact unless told not to: the locked motion is
    vmdm.foot_lock of the unlocked one (same noise) after vmdm.root_follow_feet moved its root (or
    not, with root_follow=False), and the CLI's --no-foot-lock is foot_lock=False."""
    model_path = ROOT / "models" / "default.pt"
    if not model_path.exists():
        pytest.skip("needs models/default.pt")
    model = vmdm.load_model(model_path)
    kw = dict(num=4, labels={"content": "walk"}, steps=10, seed=3)
    locked, raw = model.sample(**kw), model.sample(foot_lock=False, **kw)
    legs_only = model.sample(root_follow=False, **kw)
    moved = 0.0
    for a, b, c in zip(locked, raw, legs_only):
        np.testing.assert_array_equal(c.trans, b.trans)  # without the root correction the root stays
        expected = vmdm.foot_lock(b.poses, b.trans, b.fps, max_speed=1.0)
        np.testing.assert_allclose(c.poses, expected["poses"], atol=1e-9)
        trans = vmdm.root_follow_feet(b.poses, b.trans, b.fps)
        np.testing.assert_allclose(a.trans, trans, atol=1e-9)
        np.testing.assert_array_equal(a.trans[:, 1], b.trans[:, 1])  # only the horizontal path moves
        moved = max(moved, float(np.abs(a.trans - b.trans).max()))
        expected = vmdm.foot_lock(b.poses, trans, b.fps, max_speed=1.0)
        np.testing.assert_allclose(a.poses, expected["poses"], atol=1e-9)
        np.testing.assert_allclose(a.positions, expected["positions"], atol=1e-9)
        upper = [j for j in range(24) if j not in LEG_JOINTS]
        np.testing.assert_array_equal(a.poses[:, upper], b.poses[:, upper])
    assert moved > 0.01, "generated walks' planted feet slide, so the root correction moves the root"
    assert any(vmdm.foot_lock(b.poses, b.trans, b.fps, max_speed=1.0)["contacts"] > 0 for b in raw), "walks have contacts"
    with tempfile.TemporaryDirectory() as d:
        for flag, want in (([], locked), (["--no-foot-lock"], raw)):
            out = f"{d}/s.npz"
            subprocess.run([str(VMDM), "sample", "--model", str(model_path), "--num", "4", "--label", "content=walk",
                            "--steps", "10", "--seed", "3", "--no-progress", "--out", out, *flag], check=True,
                           capture_output=True, env=dict(os.environ, VMDM_SERVER="off"))
            with np.load(out) as z:
                np.testing.assert_allclose(z["poses"], np.stack([m.poses for m in want]), atol=1e-5)


def test_one_contact_rule_in_prepare_the_metric_and_the_lock(bandai_data):
    """The contacts `vmdm prepare` stores, the ones the foot-skating metric counts and the ones the
    foot lock pins all come from vmdm.foot_contacts, on real windows."""
    with np.load(bandai_data) as z:
        positions, stored, poses, trans = z["positions"][:40], z["contacts"][:40], z["poses"][:40], z["trans"][:40]
    detected = vmdm.foot_contacts(positions, 30.0)
    assert detected.shape == stored.shape == (40, 64, 4)
    np.testing.assert_array_equal(detected, stored.astype(bool))
    assert 0.1 < detected.mean() < 0.9
    toes = detected[:, :-1, 2:]  # the metric: toe events over frames t -> t + 1
    assert vmdm.foot_skating(positions, 30.0)["contact_fraction"] == pytest.approx(toes.mean())
    # a stricter rule changes all three together
    strict = vmdm.foot_contacts(positions, 30.0, max_vertical_speed=0.03)
    assert strict.sum() < detected.sum()
    assert vmdm.foot_skating(positions, 30.0, max_vertical_speed=0.03)["contact_fraction"] == pytest.approx(strict[:, :-1, 2:].mean())
    # the lock pins only contacts by that rule (slower than max_speed, at least 3 frames)
    r = vmdm.foot_lock(poses, trans, 30.0, max_speed=10.0, blend_frames=0)
    fk = vmdm.fk(poses.astype(np.float64), trans.astype(np.float64))
    rule = vmdm.foot_contacts(fk, 30.0)[..., 2:]
    assert r["contact"].any() and not (r["contact"] & ~rule).any()
    given = vmdm.foot_lock(poses, trans, 30.0, max_speed=10.0, blend_frames=0, contacts=np.zeros_like(detected))
    assert not given["contact"].any()  # given contacts (none) replace the rule
