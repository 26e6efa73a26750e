"""vmdm train --distributed (c10d: TCPStore + ProcessGroupGloo): 1, 2 and 4 processes with the same
global batch and seed train the same loss curve and, at step 1, the same averaged gradient as one
process (VMDM_DEBUG_GRADIENTS); ranks started with different options or data refuse to train; a
killed rank makes the others fail fast and --resume (with another world size) continues; the same
run across two network namespaces."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from conftest import VMDM


def _distributed_backends():
    """The backends this build has, from `vmdm --version` ("... distributed: gloo nccl)")."""
    try:
        out = subprocess.run([str(VMDM), "--version"], capture_output=True, text=True, timeout=60).stdout
    except OSError:
        return set()
    return set(out.rsplit("distributed: ", 1)[-1].rstrip(")\n").split()) if "distributed: " in out else set()


# CPU ranks talk over Gloo. Debian's LibTorch build always has it (a build without it fails these
# tests); a CUDA LibTorch that ships no Gloo headers (PyPI's torch) is NCCL only: nothing to run on the CPU.
_BACKENDS = _distributed_backends()
pytestmark = pytest.mark.skipif("nccl" in _BACKENDS and "gloo" not in _BACKENDS,
                                reason="SKIPPED: this build's distributed training is NCCL only (no Gloo): GPUs needed")

STEPS = 60          # the must-show is 50 steps; 60 leaves room for the kill/resume test
GLOBAL_BATCH = 8
ARGS = ["--rep", "jp", "--preset", "tiny", "--no-plot", "--global-batch", str(GLOBAL_BATCH), "--max-windows", "256",
        "--no-progress", "--dist-timeout", "60"]
# Adam over 60 steps amplifies the float rounding of a different summation order a little; a
# different seed moves the curve by far more than this (checked below).
RTOL = 2e-3


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(world, data, out, steps, extra=(), addr="127.0.0.1", port=None, prefix=(), resume=False, rank_extra=None,
           rank_data=None, env_extra=None):
    """Starts `world` ranks torchrun-style; returns the Popen objects (rank order). rank_extra /
    rank_data: {rank: more arguments / another data file} for that rank only."""
    port = port or free_port()
    procs = []
    for rank in range(world):
        # with a prefix (one network namespace per rank) every rank is alone on its "host"
        local_rank, local_world = (0, 1) if prefix else (rank, world)
        env = dict(os.environ, MASTER_ADDR=addr, MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                   LOCAL_RANK=str(local_rank), LOCAL_WORLD_SIZE=str(local_world), VMDM_NUM_THREADS="1", **(env_extra or {}))
        cmd = list(prefix[rank]) if prefix else []  # e.g. ip netns exec NAME (the environment passes through)
        rank_data_file = (rank_data or {}).get(rank, data)
        cmd += [str(VMDM), "train", "--distributed", "--data", str(rank_data_file), "--out", str(out), "--steps", str(steps),
                "--checkpoint-every", "5", "--stats-json", str(out.parent / f"{out.name}_rank{rank}.json"), *ARGS, *extra,
                *(rank_extra or {}).get(rank, [])]
        if resume:
            cmd.append("--resume")
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    return procs


def wait_all(procs, timeout=120):
    outs = []
    for p in procs:
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise
        outs.append((p.returncode, out, err))
    return outs


def run(world, data, out, steps=STEPS, **kw):
    outs = wait_all(launch(world, data, out, steps, **kw))
    for rank, (rc, o, e) in enumerate(outs):
        assert rc == 0, f"rank {rank} of {world} failed ({rc}):\n{o}\n{e}"
    return read_log(out)


def read_log(out):
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    return {r["step"]: r for r in rows}


def assert_same_curve(a, b, steps):
    for s in steps:
        for k in ("total", "diffusion", "pos", "vel", "foot"):
            assert a[s][k] == pytest.approx(b[s][k], rel=RTOL, abs=1e-6), f"step {s} {k}: {a[s][k]} vs {b[s][k]}"


@pytest.fixture(scope="module")
def reference(bandai_data, tmp_path_factory):
    """One process, global batch 8, STEPS steps."""
    out = tmp_path_factory.mktemp("dist_ref") / "w1"
    return run(1, bandai_data, out)


@pytest.mark.parametrize("world", [2, 4])
def test_world_size_reproduces_the_single_process_curve(bandai_data, reference, tmp_path, world):
    out = tmp_path / f"w{world}"
    log = run(world, bandai_data, out)
    assert sorted(log) == list(range(1, STEPS + 1))  # rank 0 alone wrote the log: one line per step
    assert_same_curve(log, reference, range(1, STEPS + 1))
    stats = json.loads((tmp_path / f"w{world}_rank0.json").read_text())["distributed"]
    assert stats["world_size"] == world and stats["per_rank_batch"] == GLOBAL_BATCH // world
    assert stats["backend"] == "gloo" and stats["buckets"] >= 1
    assert (out / "checkpoint.pt").is_file()


def read_gradients(path):
    """A VMDM_DEBUG_GRADIENTS dump: ({parameter: local gradient}, {parameter: averaged gradient})."""
    z = np.load(path)
    local = {k[len("local."):]: z[k] for k in z.files if k.startswith("local.")}
    averaged = {k[len("averaged."):]: z[k] for k in z.files if k.startswith("averaged.")}
    return local, averaged


def test_two_ranks_average_to_the_single_process_gradient(bandai_data, tmp_path):
    """After step 1, the averaged .grad of 2 ranks equals one process's .grad on the same global
    batch, and each rank's own gradient (its shard) is not it: the shards differ and are averaged."""
    dumps = {}
    for world in (1, 2):
        d = tmp_path / f"grads{world}"
        run(world, bandai_data, tmp_path / f"g{world}", steps=1, env_extra={"VMDM_DEBUG_GRADIENTS": str(d)})
        dumps[world] = [read_gradients(d / f"rank{r}.npz") for r in range(world)]
    single_local, single_avg = dumps[1][0]
    assert len(single_local) > 10 and single_local.keys() == single_avg.keys()
    for name, g in single_local.items():
        np.testing.assert_array_equal(single_avg[name], g)  # one rank: the average is its own gradient
    (local0, avg0), (local1, avg1) = dumps[2]
    scale = max(np.abs(g).max() for g in single_local.values())
    for name, g in single_local.items():
        for avg in (avg0, avg1):  # every rank holds the same averaged gradient ...
            np.testing.assert_allclose(avg[name], g, rtol=1e-3, atol=1e-5 * scale, err_msg=name)
        # ... the mean of the two shards' gradients
        np.testing.assert_allclose((local0[name] + local1[name]) / 2, avg0[name], rtol=1e-4, atol=1e-6 * scale, err_msg=name)
    # the shards differ: no rank's own gradient is the average
    for local in (local0, local1):
        assert max(np.abs(local[n] - single_local[n]).max() for n in single_local) > 1e-2 * scale


def failing_ranks(procs):
    outs = wait_all(procs)
    assert all(rc != 0 for rc, _, _ in outs), outs
    return [err for _, _, err in outs]


def test_ranks_started_with_different_options_refuse_to_train(bandai_data, tmp_path):
    errs = failing_ranks(launch(2, bandai_data, tmp_path / "lr", 2, rank_extra={1: ["--lr", "2e-4"]}))
    for err in errs:
        assert "different training settings" in err and "lr" in err, err
    errs = failing_ranks(launch(2, bandai_data, tmp_path / "lambda", 2, rank_extra={0: ["--lambda-vel", "0.5"]}))
    assert all("lambda_vel" in err for err in errs), errs


def test_ranks_given_different_data_of_the_same_shape_refuse_to_train(bandai_data, tmp_path):
    z = dict(np.load(bandai_data))
    rng = np.random.default_rng(0)  # same shapes, labels and windows; other motion (not a mere shift, which
    for k in ("trans", "positions"):  # normalisation would cancel)
        z[k] = (z[k] + rng.normal(0, 0.01, z[k].shape)).astype(np.float32)
    other = tmp_path / "other.npz"
    np.savez(other, **z)
    errs = failing_ranks(launch(2, bandai_data, tmp_path / "data", 2, rank_data={1: other}))
    for err in errs:
        assert "different training data" in err, err


def test_a_different_seed_moves_the_curve_beyond_the_tolerance(bandai_data, reference, tmp_path):
    log = run(2, bandai_data, tmp_path / "seed1", steps=10, extra=["--seed", "1"])
    diffs = [abs(log[s]["total"] - reference[s]["total"]) / abs(reference[s]["total"]) for s in range(1, 11)]
    assert max(diffs) > 20 * RTOL


def test_killed_rank_fails_the_job_fast_and_resume_with_another_world_size_continues(bandai_data, reference, tmp_path):
    out = tmp_path / "killed"
    procs = launch(2, bandai_data, out, steps=100000)
    log = out / "log.jsonl"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (log.is_file() and len(log.read_text().splitlines()) >= 12):
        assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        time.sleep(0.05)
    procs[1].send_signal(signal.SIGKILL)
    killed_at = time.monotonic()
    try:
        _, err = procs[0].communicate(timeout=30)
    except subprocess.TimeoutExpired:
        procs[0].kill()
        pytest.fail("rank 0 still running 30 s after rank 1 was killed")
    waited = time.monotonic() - killed_at
    procs[1].communicate()
    assert procs[0].returncode != 0
    assert waited < 30
    assert "lost the process group" in err and "--resume" in err, err
    # The last checkpoint is at a multiple of 5 below STEPS; resume it with 4 ranks (same global batch).
    resumed = run(4, bandai_data, out, resume=True)
    assert sorted(resumed) == list(range(1, STEPS + 1))
    assert_same_curve(resumed, reference, range(1, STEPS + 1))


def _sh(*cmd):
    return subprocess.run(cmd, capture_output=True, text=True)


@pytest.fixture
def two_namespaces():
    """Two network namespaces joined by a veth pair: 10.231.7.1 and 10.231.7.2."""
    tag = uuid.uuid4().hex[:6]
    a, b = f"vmdm_a_{tag}", f"vmdm_b_{tag}"
    va, vb = f"vma{tag}", f"vmb{tag}"
    steps = [["ip", "netns", "add", a], ["ip", "netns", "add", b],
             ["ip", "link", "add", va, "type", "veth", "peer", "name", vb],
             ["ip", "link", "set", va, "netns", a], ["ip", "link", "set", vb, "netns", b],
             ["ip", "-n", a, "addr", "add", "10.231.7.1/24", "dev", va], ["ip", "-n", b, "addr", "add", "10.231.7.2/24", "dev", vb],
             ["ip", "-n", a, "link", "set", va, "up"], ["ip", "-n", b, "link", "set", vb, "up"],
             ["ip", "-n", a, "link", "set", "lo", "up"], ["ip", "-n", b, "link", "set", "lo", "up"]]
    try:
        for cmd in steps:
            try:
                r = _sh(*cmd)
            except FileNotFoundError:
                pytest.skip("SKIPPED: iproute2 (ip) is not installed")
            if r.returncode != 0:
                pytest.skip(f"SKIPPED: cannot make network namespaces here ({' '.join(cmd)}: {r.stderr.strip()})")
        # a TCP connection from a to b over the veth pair (no ping needed)
        server = subprocess.Popen(["ip", "netns", "exec", b, sys.executable, "-c",
                                   "import socket; s = socket.socket(); s.bind(('10.231.7.2', 29518)); s.listen(1); "
                                   "s.settimeout(10); s.accept()[0].close()"])
        client = _sh("ip", "netns", "exec", a, sys.executable, "-c",
                     "import socket, time\nfor _ in range(50):\n    try:\n        socket.create_connection(('10.231.7.2', 29518), 1).close(); break\n"
                     "    except OSError: time.sleep(0.1)\nelse:\n    raise SystemExit(1)")
        server.wait(timeout=15)
        if client.returncode != 0:
            pytest.skip("SKIPPED: the veth pair between the namespaces does not pass TCP traffic")
        yield a, b
    finally:
        _sh("ip", "netns", "del", a)
        _sh("ip", "netns", "del", b)


def test_two_network_namespaces(bandai_data, reference, tmp_path, two_namespaces):
    a, b = two_namespaces
    out = tmp_path / "netns"
    prefix = [["ip", "netns", "exec", a], ["ip", "netns", "exec", b]]
    log = run(2, bandai_data, out, steps=20, addr="10.231.7.1", port=29517, prefix=prefix)
    assert_same_curve(log, reference, range(1, 21))
    stats = json.loads((tmp_path / "netns_rank1.json").read_text())["distributed"]
    assert stats["world_size"] == 2
