"""End to end on a tiny model: vmdm prepare -> train -> sample (CLI and Python), retarget, errors."""
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import vmdm
from conftest import BUILD_PY, TINY_MODEL_STEPS, run_vmdm

run = run_vmdm


def test_has_fast_bf16_answers_on_any_cpu():
    """A bool, also where oneDNN has no bf16 kernel at all (no AVX-512: it used to raise there),
    and never True without the CPU flags."""
    flags = set()
    for line in open("/proc/cpuinfo"):
        if line.startswith("flags"):
            flags.update(line.split(":", 1)[1].split())
    fast = vmdm.has_fast_bf16()
    assert isinstance(fast, bool)
    if not flags & {"avx512_bf16", "amx_bf16"}:
        assert not fast


def test_train_writes_checkpoint_log_and_plot(tiny_model):
    run_dir = tiny_model.parent
    rows = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, TINY_MODEL_STEPS + 1))
    assert {"diffusion", "pos", "vel", "foot", "total"} <= set(rows[0])
    assert (run_dir / "loss.png").stat().st_size > 1000


def test_python_sampling_labels_determinism_and_progress(tiny_model):
    m = vmdm.load_model(tiny_model)
    assert m.representation == "rp6jr"
    assert "walk" in m.labels["content"] and "tired" in m.labels["style"]
    calls = []
    motions = m.sample(num=3, labels={"content": "walk", "style": "tired"}, steps=8, seed=7, guidance=2.0,
                       progress=lambda done, total: calls.append((done, total)))
    assert len(motions) == 3 and calls[-1] == (8, 8)
    mo = motions[0]
    assert mo.poses.shape == (64, 24, 3) and mo.trans.shape == (64, 3) and mo.fps == 30
    assert mo.labels == {"content": "walk", "style": "tired"}
    np.testing.assert_allclose(mo.positions, vmdm.fk(mo.poses, mo.trans), atol=1e-5)
    again = m.sample(num=3, labels={"content": "walk", "style": "tired"}, steps=8, seed=7, guidance=2.0)
    np.testing.assert_array_equal(again[0].poses, mo.poses)
    other = m.sample(num=1, labels={"content": "walk"}, steps=8, seed=8)
    assert not np.allclose(other[0].poses, mo.poses)
    assert m.sample(num=1, steps=4, frames=32)[0].num_frames == 32


def test_unknown_label_lists_the_valid_ones(tiny_model):
    m = vmdm.load_model(tiny_model)
    with pytest.raises(ValueError, match="bow, bye"):
        m.sample(labels={"content": "swim"}, steps=2)
    with pytest.raises(ValueError, match="content, style"):
        m.sample(labels={"mood": "happy"}, steps=2)


def test_cancel_from_another_thread_and_gil_released(tiny_model):
    m = vmdm.load_model(tiny_model)
    token = vmdm.CancelToken()
    ticks = []

    def other():  # runs while the sampler holds no GIL
        t0 = time.time()
        while time.time() - t0 < 0.5:
            ticks.append(1)
            time.sleep(0.01)
        token.cancel()

    th = threading.Thread(target=other)
    th.start()
    with pytest.raises(vmdm.SamplingCancelled):
        m.sample(num=64, sampler="ddpm", cancel=token)  # seconds of work even on a fast machine
    th.join()
    assert len(ticks) > 10


def test_cli_sample_npz_and_bvh(tiny_model, tmp_path):
    p = run("sample", "--model", tiny_model, "--out", tmp_path / "s.npz", "--num", "2", "--steps", "5",
            "--label", "content=run", "--seed", "3", "--no-progress")
    assert "generated 2 motion(s)" in p.stdout
    z = np.load(tmp_path / "s.npz")
    assert z["poses"].shape == (2, 64, 24, 3) and z["positions"].shape == (2, 64, 24, 3)
    assert json.loads(str(z["labels"])) == {"content": "run"}
    assert json.loads(str(z["settings"]))["steps"] == 5
    run("sample", "--model", tiny_model, "--out", tmp_path / "s.bvh", "--num", "2", "--steps", "3", "--no-progress")
    bvh = vmdm.read_bvh(tmp_path / "s_001.bvh")
    assert bvh["world_positions"].shape == (64, 24, 3)
    bad = run("sample", "--model", tiny_model, "--out", tmp_path / "x.npz", "--label", "content=swim", check=False)
    assert bad.returncode != 0 and "this model knows" in bad.stderr


def test_cli_seeds_share_no_motion_and_a_row_is_made_again_alone(tiny_model, tmp_path):
    """`vmdm sample --seed 1` and `--seed 2` share no motion (row i of seed s used to be row i - 1
    of seed s + 1), and `--num 1 --first-row I` remakes motion I of a batch alone."""
    def poses(*args):
        out = tmp_path / "s.npz"
        run("sample", "--model", tiny_model, "--out", out, "--steps", "4", "--no-foot-lock", "--no-progress", *args)
        with np.load(out) as z:
            return z["poses"]
    one, two = poses("--num", "6", "--seed", "1"), poses("--num", "6", "--seed", "2")
    gaps = np.abs(one[:, None] - two[None, :]).reshape(36, -1).max(-1)
    assert gaps.min() > 1e-3, "a motion of seed 1 is also one of seed 2"
    np.testing.assert_allclose(poses("--num", "1", "--seed", "1", "--first-row", "4")[0], one[4], atol=1e-4)


def test_bad_checkpoints_are_clear_errors(tmp_path):
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(vmdm.CheckpointError, match="junk.pt"):
        vmdm.load_model(tmp_path / "junk.pt")
    p = run("sample", "--model", tmp_path / "junk.pt", "--out", tmp_path / "o.npz", check=False)
    assert p.returncode != 0 and "junk.pt" in p.stderr


def test_retarget_cli_and_python(shared_dir, tmp_path):
    clip = shared_dir / "data" / "bandai-namco" / "dataset-1" / "data" / "dataset-1_walk_normal_001.bvh"
    p = run("retarget", "--input", clip, "--preset", "bandai-namco", "--out", tmp_path / "w.npz")
    assert "bone-direction error" in p.stdout
    z = np.load(tmp_path / "w.npz")
    motion, report = vmdm.retarget(clip, "bandai-namco", report=True)
    np.testing.assert_allclose(z["poses"], motion.poses, atol=1e-5)
    assert max(report["limb_angle_deg"].values()) < 5.0
    bad = run("retarget", "--input", clip, "--preset", "nope", "--out", tmp_path / "x.npz", check=False)
    assert bad.returncode != 0 and "bandai-namco" in bad.stderr


def test_every_command_has_help():
    for cmd in ([], ["prepare"], ["train"], ["sample"], ["serve"], ["retarget"], ["info"], ["bench"], ["bench", "train"]):
        p = run(*cmd, "--help")
        assert "Usage" in p.stdout or "usage" in p.stdout.lower()


SIGNAL_STORM = r"""
import os, signal, subprocess, sys
import vmdm
handled = []
signal.signal(signal.SIGUSR1, lambda *a: handled.append(1))  # a Python handler, like its Ctrl-C one
m = vmdm.load_model(sys.argv[1])
storm = subprocess.Popen(["/bin/sh", "-c", f"while kill -USR1 {os.getpid()} 2>/dev/null; do :; done"])
try:
    for seed in range(3):
        out = m.sample(num=32, steps=10, seed=seed)
        assert len(out) == 32
finally:
    storm.kill()
print("handled", len(handled))
"""


def test_a_handled_signal_during_sampling_leaves_the_heap_intact(root_dir, tmp_path):
    """Debian's oneDNN 2.6 aims rsp at a heap buffer inside its generated GEMM kernels, so a signal
    whose handler ran there (Python's Ctrl-C handler, Blender's, a profiler's, `vmdm serve`'s
    SIGTERM) corrupted the heap: this script aborted in free() within seconds, or hung. sample() now keeps
    handled signals off the threads that compute (runtime.h, DeferHandledSignals)."""
    model = root_dir / "models" / "default.pt"
    if not model.exists():
        pytest.skip("needs models/default.pt")
    script = tmp_path / "storm.py"
    script.write_text(SIGNAL_STORM)
    env = dict(os.environ, PYTHONPATH=str(BUILD_PY))
    p = subprocess.run([sys.executable, str(script), str(model)], capture_output=True, text=True, timeout=240, env=env)
    assert p.returncode == 0, f"exit {p.returncode}:\n{p.stderr[-2000:]}"
    assert int(p.stdout.split()[-1]) > 0, "the handler ran (on another thread, or after each call)"
