"""A training killed with SIGKILL at random moments (some during a checkpoint write) resumes from
its last complete checkpoint and reproduces the uninterrupted loss curve, leaving no temp file."""
import json
import os
import random
import signal
import subprocess
import time

from conftest import VMDM, run_vmdm

STEPS = 120
TRAIN_ARGS = ["--rep", "rp6jr", "--preset", "tiny", "--batch", "8", "--steps", str(STEPS),
              "--checkpoint-every", "3", "--no-progress"]


def losses(log):
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    return [r["step"] for r in rows], [r["total"] for r in rows]


def temp_files(run):
    return sorted(n for n in os.listdir(run) if ".tmp-" in n) if run.is_dir() else []


def test_sigkill_at_random_moments_then_resume_reproduces_the_curve(bandai_data, tmp_path):
    full, split = tmp_path / "full", tmp_path / "split"
    run_vmdm("train", "--data", bandai_data, "--out", full, *TRAIN_ARGS)
    cmd = [str(VMDM), "train", "--data", str(bandai_data), "--out", str(split), "--resume", *TRAIN_ARGS]
    rng = random.Random(7)
    kills, kills_during_write, attempts = 0, 0, 0
    while kills < 10 and attempts < 40:
        attempts += 1
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if kills % 3 == 2:
            # Wait for a checkpoint write to be under way (its temp file exists), then kill.
            deadline = time.monotonic() + 20
            while proc.poll() is None and time.monotonic() < deadline:
                if temp_files(split):
                    proc.send_signal(signal.SIGKILL)
                    break
        else:
            time.sleep(rng.uniform(0.3, 2.5))
            proc.send_signal(signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
        if proc.returncode != -signal.SIGKILL:
            assert proc.returncode == 0, err.decode()[-2000:]
            # It finished before the kill: start over so that every kill lands inside a run.
            for f in split.iterdir():
                f.unlink()
            continue
        kills += 1
        kills_during_write += bool(temp_files(split))
        # Whatever the kill interrupted, the checkpoint on disk is complete (or not there yet).
        if (split / "checkpoint.pt").exists():
            info = run_vmdm("info", split / "checkpoint.pt", check=False)
            assert info.returncode == 0, info.stderr
    assert kills >= 10, f"only {kills} kills landed in {attempts} attempts"
    assert kills_during_write >= 1, "no kill landed during a checkpoint write"
    run_vmdm("train", "--data", bandai_data, "--out", split, "--resume", *TRAIN_ARGS)
    assert temp_files(split) == [], "a killed writer's temp file was left behind"
    steps_full, loss_full = losses(full / "log.jsonl")
    steps_split, loss_split = losses(split / "log.jsonl")
    assert steps_split == list(range(1, STEPS + 1))
    assert steps_full == steps_split
    assert loss_split == loss_full  # bit for bit: every random draw comes from (seed, step)


def test_resume_removes_temp_files_of_dead_writers_only(bandai_data, tmp_path):
    """A kill during a checkpoint write or a log truncation leaves `<file>.tmp-<pid>-<n>`; the next
    run removes those whose writer process is gone, and never a live writer's."""
    run = tmp_path / "run"
    args = ["--rep", "jp", "--preset", "tiny", "--batch", "8", "--no-progress", "--no-plot"]
    run_vmdm("train", "--data", bandai_data, "--out", run, "--steps", "2", *args)
    dead = 2 ** 22 + 7  # above Linux's pid_max default: no such process
    stale = [run / f"checkpoint.pt.tmp-{dead}-0", run / f"log.jsonl.tmp-{dead}-1"]
    live = run / f"log.jsonl.tmp-{os.getpid()}-0"
    for f in stale + [live]:
        f.write_bytes(b"half-written")
    run_vmdm("train", "--data", bandai_data, "--out", run, "--steps", "3", "--resume", *args)
    assert temp_files(run) == [live.name]
    assert len(losses(run / "log.jsonl")[0]) == 3
