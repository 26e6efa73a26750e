"""Sampling with known values (vmdm/diffusion/control.h): long motions in windows, label schedules,
keyframes, root paths and partial-body edits, from Python and from `vmdm sample`."""
import dataclasses
import json

import numpy as np
import pytest

import vmdm
from conftest import run_vmdm
from vmdm import _core


@pytest.fixture(scope="module")
def model(tiny_model):
    return vmdm.load_model(tiny_model)


@pytest.fixture(scope="module")
def source(model):
    """A 120-frame motion to take keys, paths and joints from."""
    return model.generate_long(120, labels={"content": "walk"}, steps=4, seed=11)[0]


def test_long_motion_is_made_in_overlapping_windows(tiny_model, tmp_path):
    out = tmp_path / "long.npz"
    p = run_vmdm("sample", "--model", tiny_model, "--out", out, "--frames", 200, "--steps", 4,
                 "--schedule", "0:content=walk,100:content=run;style=tired", "--no-progress")
    assert "200 frames" in p.stdout
    d = np.load(out)
    assert d["poses"].shape == (1, 200, 24, 3) and np.isfinite(d["positions"]).all()
    settings = json.loads(str(d["settings"]))
    # window 64, overlap 16: starts every 48 frames, the last pulled back to end at frame 200
    assert settings["window_starts"] == [0, 48, 96, 136]


def test_windows_of_the_default_model_join_without_jumps(root_dir):
    """With a trained model, the pelvis and joint speeds at a window seam are like those inside windows."""
    model = vmdm.load_model(root_dir / "models" / "default.pt")
    m = model.generate_long(300, schedule=[(0, {"content": "walk"}), (150, {"content": "run"})], steps=20, seed=2)[0]
    assert m.num_frames == 300
    speed = np.linalg.norm(np.diff(m.positions, axis=0), axis=-1).mean(-1)  # mean joint speed, m/frame
    jump = np.abs(np.diff(speed))                                           # change of speed frame to frame
    seams = [63, 111, 159, 207, 255]                                        # frames 64, 112, ... start windows
    inside = np.delete(jump, seams)
    print("speed change at seams", jump[seams], "inside p95", np.percentile(inside, 95))
    assert np.median(jump[seams]) < 2 * np.percentile(inside, 95)
    # Second and third differences of the joint positions (the bench's velocity and acceleration jumps)
    # at the first generated frame of every window stay within the motion's own 95th percentile.
    p = m.positions
    vel = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1).mean(-1)                    # frame t = index + 1
    acc = np.linalg.norm(p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3], axis=-1).mean(-1)      # frame t = index + 1
    first = [s + 1 for s in seams]
    for name, j in (("velocity", vel), ("acceleration", acc)):
        at_seams, rest = j[[t - 1 for t in first]], np.delete(j, [t - 1 for t in first])
        print(name, "jumps at seams", at_seams, "inside p95", np.percentile(rest, 95))
        assert at_seams.max() <= np.percentile(rest, 95)
    h = m.trans[:, 1]
    print("pelvis height: first 2 s", h[:60].mean(), "walk 3-5 s", h[90:150].mean(), "run, last 2 s", h[-60:].mean())
    assert abs(h[90:150].mean() - h[:60].mean()) < 0.05  # no sinking or floating away while walking
    assert abs(h[-60:].mean() - h[:60].mean()) < 0.2     # running carries the pelvis differently, not away


def test_long_motion_with_steady_labels_keeps_its_height(root_dir):
    """Each window continues from the last frames of the one before; a height mismatch there fades out
    instead of being carried on, so 20 s of one gait stay at the height they started at."""
    model = vmdm.load_model(root_dir / "models" / "default.pt")
    for m in model.generate_long(600, labels={"content": "walk", "style": "normal"}, steps=20, seed=4, num=2):
        h = m.trans[:, 1]
        blocks = h[: 600 // 60 * 60].reshape(-1, 60).mean(1)
        print("2 s block heights", np.round(blocks, 3))
        assert np.abs(blocks - blocks[0]).max() < 0.03


def test_schedule_and_control_arguments_give_clear_errors(tiny_model, tmp_path):
    out = tmp_path / "x.npz"
    cases = [
        (["--schedule", "5:content=walk"], "must start at frame 0"),
        (["--schedule", "0content=walk"], "expected FRAME:field=value"),
        (["--schedule", "0:content=swim"], "unknown content 'swim'"),
        (["--keep-joints", "legs"], "--keep-joints and --source go together"),
        (["--key-frames", "0,5"], "--key-frames needs --keyframes"),
        (["--frames", "100", "--overlap", "64"], "--overlap must be in [1, 63]"),
    ]
    for args, message in cases:
        p = run_vmdm("sample", "--model", tiny_model, "--out", out, "--steps", 2, "--no-progress", *args, check=False)
        assert p.returncode != 0 and message in p.stderr, (args, p.stderr)
    path = tmp_path / "path.txt"
    path.write_text("0 0 0\n10 1 oops\n")
    p = run_vmdm("sample", "--model", tiny_model, "--out", out, "--path", path, "--no-progress", check=False)
    assert p.returncode != 0 and "line 2" in p.stderr
    with pytest.raises(ValueError, match="unknown joint or group 'tail'"):
        _core.joints_from_names("legs,tail")
    assert _core.joints_from_names("left_knee,right_knee") == [4, 5]


def test_label_schedules_follow_one_set_of_rules(root_dir):
    """One parser (C++, vmdm.parse_label_schedule) for `vmdm sample --schedule`, Model.generate_long and
    the Blender panel (seconds): entries strictly increasing from 0, each inside the motion. (The C++
    parser once sorted the entries and took ones past the end; the add-on had rules of its own.)"""
    assert vmdm.parse_label_schedule("0:content=walk, 120:content=run;style=tired,") == [
        (0, {"content": "walk"}), (120, {"content": "run", "style": "tired"})]
    assert vmdm.parse_label_schedule("0:content=walk,1.5:content=run", frames=90, fps=30) == [
        (0, {"content": "walk"}), (45, {"content": "run"})]
    refused = [
        ("0:content=walk,120:content=run,60:content=kick", 0, 0,
         "label schedule entry '60:content=kick': frames must increase (frame 60 follows frame 120)"),
        ("0:content=walk,120:content=run", 100, 0,
         "label schedule entry '120:content=run': frame 120 is past the motion's end (100 frames)"),
        ("0:content=walk,4:content=run", 90, 30, "'4:content=run': 4 s (frame 120) is past the motion's end (3 s)"),
        ("0:content=walk,0.01:content=run", 0, 30, "times must increase, at least one frame apart"),
        ("5:content=walk", 0, 0, "must start at frame 0"),
        ("0:content=", 0, 0, "'content=' is not field=value"),
        ("0.5:content=walk", 0, 0, "expected FRAME:field=value"),
    ]
    for text, frames, fps, message in refused:
        with pytest.raises(ValueError) as info:
            vmdm.parse_label_schedule(text, frames=frames, fps=fps)
        assert message in str(info.value), (text, str(info.value))
    model = vmdm.load_model(root_dir / "models" / "default.pt")  # fails before sampling: fast
    with pytest.raises(ValueError, match="frames must increase"):
        model.generate_long(200, schedule=[(0, {"content": "walk"}), (120, {"content": "run"}), (60, {"content": "walk"})])
    with pytest.raises(ValueError, match=r"'150:content=run': frame 150 is past the motion's end \(100 frames\)"):
        model.generate_long(100, schedule=[(0, {"content": "walk"}), (150, {"content": "run"})])


# Keys, path points and kept joints are known values: sampling puts them back at the end, so
# finding them in the result proves nothing. What inpainting does shows in the free values next to
# them: a free frame beside a key must step into it like any other frame of the motion, where an
# unconditioned sample with the known values pasted in jumps. These use the bundled model (the
# tiny one moves too little to tell a seam from its motion).

@pytest.fixture(scope="module")
def trained(root_dir):
    return vmdm.load_model(root_dir / "models" / "default.pt")


@pytest.fixture(scope="module")
def walks(trained):
    """Three one-window walks of the bundled model, to take keys, paths and joints from."""
    return trained.sample(num=3, frames=64, labels={"content": "walk"}, steps=6, seed=11)


def _frame_steps(positions):
    """(F - 1,) mean joint displacement from each frame to the next, metres."""
    return np.linalg.norm(np.diff(positions, axis=0), axis=-1).mean(-1)


KEY_FRAMES = [0, 30, 63]
STEPS_AT_KEYS = [29, 30, 62]  # the steps 29->30, 30->31 and 62->63: free frame to key, key to free frame


def _check_keys_joined(positions, source, pasted_onto):
    """The steps at the keys are ordinary steps of `positions`; pasting the keys onto the
    unconditioned `pasted_onto` makes jumps there (the measure tells a seam from motion)."""
    assert np.linalg.norm(positions[KEY_FRAMES] - source.positions[KEY_FRAMES], axis=-1).max() < 2e-3
    steps = _frame_steps(positions)
    typical = np.median(steps)
    print("steps at the keys", np.round(steps[STEPS_AT_KEYS], 4), "typical", round(typical, 4))
    assert (steps[STEPS_AT_KEYS] < 2.0 * typical).all(), (steps[STEPS_AT_KEYS], typical)
    naive = pasted_onto.positions.copy()
    naive[KEY_FRAMES] = source.positions[KEY_FRAMES]
    naive_steps = _frame_steps(naive)
    print("pasted onto a free sample", np.round(naive_steps[STEPS_AT_KEYS], 4), "typical", round(np.median(naive_steps), 4))
    # above the 2x bound the joined motion keeps: the measure separates a seam from a join
    assert naive_steps[STEPS_AT_KEYS[:2]].min() > 2.5 * np.median(naive_steps)


def test_inbetweening_steps_smoothly_into_the_keys(trained, walks):
    source = walks[0]
    out = trained.inbetween(source.poses[KEY_FRAMES], source.trans[KEY_FRAMES], KEY_FRAMES, labels={"content": "walk"},
                            steps=6, seed=3)[0]
    assert out.num_frames == 64
    _check_keys_joined(out.positions, source, walks[1])


def test_keyframes_from_a_bvh_vmdm_wrote(root_dir, walks, tmp_path):
    """`vmdm sample --keyframes FILE.bvh` on a BVH that vmdm wrote: the smpl preset is found by itself,
    and the free frames join the keys as in Python."""
    bvh, out = tmp_path / "keys.bvh", tmp_path / "keyed.npz"
    source = walks[0]
    source.save_bvh(bvh)
    run_vmdm("sample", "--model", root_dir / "models" / "default.pt", "--out", out, "--keyframes", bvh,
             "--key-frames", ",".join(map(str, KEY_FRAMES)), "--label", "content=walk", "--steps", 6, "--seed", 3,
             "--no-progress")
    positions = np.load(out)["positions"][0]
    assert positions.shape[0] == 64
    _check_keys_joined(positions, source, walks[1])


def test_path_following_joins_the_free_frames(trained, walks, tiny_model, tmp_path):
    """Where the path has a gap, the pelvis leaves the path and comes back to it at its own pace."""
    t = np.arange(64) / 30.0
    path = np.stack([0.9 * t, 0.3 * np.sin(t)], 1)  # along +x, where a free walk (facing +z) does not go
    path[25:35] = np.nan  # free frames
    out = trained.follow_path(path, labels={"content": "walk"}, steps=6, seed=1)[0]
    given = ~np.isnan(path[:, 0])
    assert np.linalg.norm(out.trans[given][:, [0, 2]] - path[given], axis=1).max() < 1e-3  # known: put back
    steps = np.linalg.norm(np.diff(out.trans[:, [0, 2]], axis=0), axis=1)
    at_gap, typical = steps[[24, 34]], np.median(steps)  # path -> free, free -> path
    print("pelvis steps at the gap", np.round(at_gap, 4), "typical", round(typical, 4))
    assert (at_gap < 2.5 * typical).all(), (at_gap, typical)
    naive = walks[1].trans[:, [0, 2]].copy()
    naive[given] = path[given]
    naive_steps = np.linalg.norm(np.diff(naive, axis=0), axis=1)
    assert naive_steps[[24, 34]].min() > 4.0 * np.median(naive_steps)
    # the same from the CLI, with a text path of "frame x z" rows: the same motion
    text = tmp_path / "path.txt"
    text.write_text("".join(f"{f} {x} {z}\n" for f, (x, z) in enumerate(path) if not np.isnan(x)))
    npz = tmp_path / "path_out.npz"
    run_vmdm("sample", "--model", tiny_model, "--out", npz, "--path", text, "--steps", 4, "--seed", 1, "--no-progress")
    cli = np.load(npz)["trans"][0]
    assert cli.shape == (64, 3)
    tiny = vmdm.load_model(tiny_model).follow_path(path, steps=4, seed=1)[0]
    np.testing.assert_allclose(cli, tiny.trans, atol=1e-4)


def test_path_following_plants_the_feet(root_dir, tmp_path):
    """The root is given, so the legs must keep up; feet that stay low but slide are pinned by foot
    locking (on by default, --no-foot-lock / foot_lock=False leaves them as sampled)."""
    model = vmdm.load_model(root_dir / "models" / "default.pt")
    t = np.arange(150) / 30.0
    path = np.stack([1.1 * t, 0.4 * np.sin(0.8 * t)], 1)
    kw = dict(labels={"content": "walk"}, steps=20, seed=6, num=2)
    locked, free = model.follow_path(path, **kw), model.follow_path(path, foot_lock=False, **kw)
    skate = [np.mean([_core.foot_skating(m.positions[None], 30.0)["speed"] for m in ms]) for ms in (locked, free)]
    print("foot skating locked / free", skate)
    assert skate[0] < 0.9 * skate[1]  # the metric also counts fast swings skimming the floor, left alone
    for a, b in zip(locked, free):  # the root and the upper body are untouched
        np.testing.assert_array_equal(a.trans, b.trans)
        np.testing.assert_allclose(a.positions[:, 12:], b.positions[:, 12:], atol=1e-9)
    np.save(tmp_path / "path.npy", path)
    for flag, expect in (([], True), (["--no-foot-lock"], False)):
        out = tmp_path / f"p{len(flag)}.npz"
        run_vmdm("sample", "--model", root_dir / "models" / "default.pt", "--out", out, "--path", tmp_path / "path.npy",
                 "--steps", 4, "--no-progress", *flag)
        assert json.loads(str(np.load(out)["settings"]))["foot_lock"] is expect


def _arm_leg_swing_correlation(p):
    """Correlation over time of the left wrist's and the right ankle's forward offsets from the pelvis
    (forward: the pelvis's facing, from the hips): a walk swings each arm with the opposite leg (~0.9)."""
    across = p[:, 1] - p[:, 2]  # left hip - right hip
    forward = np.cross(across, [0.0, 1.0, 0.0])
    forward[:, 1] = 0
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    if np.sum(np.diff(p[:, 0], axis=0) * forward[1:]) < 0:
        forward = -forward
    wrist = np.sum((p[:, 20] - p[:, 0]) * forward, 1)
    ankle = np.sum((p[:, 8] - p[:, 0]) * forward, 1)
    return np.corrcoef(wrist, ankle)[0, 1]


def test_partial_body_edit_moves_with_the_kept_joints(trained, walks):
    """The kept legs are pasted back after sampling; what inpainting must do is make the regenerated
    upper body go with them: the arms swing against the legs of the source's walk. Another walk's
    upper body put on the same legs (a paste) swings at its own phase."""
    legs = _core.joints_from_names("legs")
    for i, source in enumerate(walks):
        out = trained.edit(source, "legs", labels={"content": "walk"}, steps=6, seed=5)[0]
        assert out.num_frames == source.num_frames
        np.testing.assert_allclose(out.positions[:, legs], source.positions[:, legs], atol=2e-3)
        edited = _arm_leg_swing_correlation(out.positions)
        other = walks[(i + 1) % len(walks)]
        poses = other.poses.copy()
        poses[:, legs] = source.poses[:, legs]
        pasted = _arm_leg_swing_correlation(vmdm.fk(poses, source.trans))
        print(f"arm/leg swing correlation: source {_arm_leg_swing_correlation(source.positions):.2f}, "
              f"edited {edited:.2f}, pasted {pasted:.2f}")
        assert edited > 0.7
        assert edited > pasted + 0.1


def test_control_input_errors(model, source):
    with pytest.raises(ValueError, match="past the motion's"):
        model.inbetween(source.poses[[0, 90]], source.trans[[0, 90]], [0, 90], frames=60, steps=2)
    with pytest.raises(ValueError, match="increasing"):
        model.inbetween(source.poses[[5, 2]], source.trans[[5, 2]], [5, 2], steps=2)
    with pytest.raises(ValueError, match="floor positions"):
        model.follow_path(np.zeros((10, 3)), steps=2)
    fast = dataclasses.replace(source, fps=60.0)  # a source at another rate must be resampled first
    with pytest.raises(ValueError, match="60.* fps, the model at 30"):
        model.edit(fast, "legs", steps=2)
