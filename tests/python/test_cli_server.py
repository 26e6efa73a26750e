"""`vmdm serve` and the `vmdm` launcher (cpp/cli/serve.cpp, cpp/cli/launcher/launcher.cpp).

A served `vmdm sample` must be indistinguishable from one run in its own process: the same motions,
output, messages and exit status, relative paths taken from the client's folder. Whatever the
server cannot or should not do (another build, busy, gone, malformed requests) ends with the
command run by the client itself, or with a clear message, and the server keeps serving.
"""
import os
import pathlib
import shutil
import signal
import socket
import stat
import struct
import subprocess
import tempfile
import time

import numpy as np
import pytest

from conftest import ROOT, VMDM

MODEL = ROOT / "models" / "default.pt"
pytestmark = pytest.mark.skipif(not MODEL.exists(), reason="needs models/default.pt")


class Server:
    def __init__(self, tmp, exe=None, sock=None, args=(), env=None):
        self.socket = sock or tmp / "s.sock"
        self.log_path = tmp / "serve.log"
        core = pathlib.Path(exe or VMDM).parent / "vmdm-core"
        self.log = open(self.log_path, "w")
        self.proc = subprocess.Popen([str(core), "serve", "--socket", str(self.socket), "--idle-exit", "10", *args],
                                     stdout=self.log, stderr=subprocess.STDOUT, env=env)
        for _ in range(300):
            if "serving" in self.log_path.read_text():
                return
            assert self.proc.poll() is None, self.log_path.read_text()
            time.sleep(0.05)
        raise AssertionError("vmdm serve did not start:\n" + self.log_path.read_text())

    def text(self):
        return self.log_path.read_text()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=60)
        self.log.close()


@pytest.fixture
def server(tmp_path):
    s = Server(tmp_path)
    yield s
    s.stop()
    assert not s.socket.exists(), "the server leaves no socket behind"


def run(args, sock, cwd, exe=None, timeout=300, env_extra=None, **kw):
    env = dict(os.environ, VMDM_SERVER=str(sock) if sock else "off", **(env_extra or {}))
    return subprocess.run([str(exe or VMDM), *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, **kw)


TINY_BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 10 0
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0
1 91 0 5 0 0
"""


def sample_args(out, *extra):
    return ["sample", "--model", MODEL, "--num", "2", "--steps", "8", "--seed", "5", "--no-progress", "--out", out, *extra]


def motions(path):
    with np.load(path) as z:
        return {k: z[k] for k in ("poses", "trans", "positions")}


def assert_same_motions(a, b, atol=1e-5):
    for k in a:
        np.testing.assert_allclose(a[k], b[k], atol=atol, err_msg=k)


def test_served_sample_is_the_local_one(server, tmp_path):
    served = run(sample_args("a.npz"), server.socket, tmp_path)  # relative --out: the client's folder
    assert served.returncode == 0, served.stderr
    assert "generated 2 motion(s) of 64 frames" in served.stdout and "wrote a.npz" in served.stdout
    assert "ran `vmdm sample" in server.text() and f"in {tmp_path}: exit 0" in server.text()
    local = run(sample_args("b.npz"), None, tmp_path)
    assert local.returncode == 0, local.stderr
    assert server.text().count("ran `vmdm sample") == 1, "VMDM_SERVER=off runs without the server"
    assert_same_motions(motions(tmp_path / "a.npz"), motions(tmp_path / "b.npz"))
    # the kept model is not changed by a bf16 request: fp32 after bf16 is still the local fp32 result
    # (a CPU without native bf16 refuses the request by name, and the server goes on)
    bf16_run = run(sample_args("c.npz", "--precision", "bf16"), server.socket, tmp_path)
    import vmdm
    if vmdm.has_fast_bf16():
        assert bf16_run.returncode == 0, bf16_run.stderr
    else:
        assert bf16_run.returncode != 0 and "no native bf16" in bf16_run.stderr, bf16_run.stderr
    assert run(sample_args("d.npz"), server.socket, tmp_path).returncode == 0
    assert server.text().count("ran `vmdm sample") == 3
    assert_same_motions(motions(tmp_path / "d.npz"), motions(tmp_path / "b.npz"))
    if vmdm.has_fast_bf16():
        bf16 = motions(tmp_path / "c.npz")["positions"]
        assert 0 < np.abs(bf16 - motions(tmp_path / "b.npz")["positions"]).mean() < 0.05


def test_the_clients_environment_and_umask_reach_the_command(server, tmp_path):
    # VMDM_PRESET_DIR is read by the command (a .bvh --keyframes is retargeted with the presets
    # found there): an unreadable preset in the client's folder shows in the served command's error.
    presets = tmp_path / "my-presets"
    presets.mkdir()
    (presets / "broken.json").write_text("{")
    (tmp_path / "tiny.bvh").write_text(TINY_BVH)
    args = sample_args("e.npz", "--keyframes", "tiny.bvh")
    env = dict(os.environ, VMDM_SERVER=str(server.socket), VMDM_PRESET_DIR=str(presets))
    served = subprocess.run([str(VMDM), *map(str, args)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert served.returncode == 1 and f"{presets}/broken.json: not valid JSON" in served.stderr, served.stderr
    assert server.text().count("ran `vmdm sample") == 1 and ": exit 1" in server.text()
    assert served.stderr == run(args, None, tmp_path, env_extra={"VMDM_PRESET_DIR": str(presets)}).stderr
    # the client's umask: the files the command writes have the client's mode
    for mask, mode in [(0o077, 0o600), (0o027, 0o640)]:
        out = tmp_path / f"mask-{mask:o}.npz"
        p = run(sample_args(out.name), server.socket, tmp_path, preexec_fn=lambda m=mask: os.umask(m))
        assert p.returncode == 0, p.stderr
        assert stat.S_IMODE(out.stat().st_mode) == mode, (oct(mask), oct(out.stat().st_mode))
    assert server.text().count("ran `vmdm sample") == 3


def test_errors_and_help_read_the_same_through_the_server(server, tmp_path):
    cases = [["sample", "--model", "missing.pt", "--out", "x.npz"],
             ["sample", "--model", MODEL, "--steps", "-1", "--out", "x.npz"],
             ["sample", "--model", MODEL, "--out", "x.txt"],
             ["sample", "--help"]]
    for args in cases:
        served, local = run(args, server.socket, tmp_path), run(args, None, tmp_path)
        assert (served.returncode, served.stdout, served.stderr) == (local.returncode, local.stdout, local.stderr), args
    assert server.text().count("ran `vmdm sample") == len(cases)
    assert "missing.pt" in run(cases[0], server.socket, tmp_path).stderr
    assert not (tmp_path / "x.npz").exists()


def test_other_commands_and_builds_run_locally(server, tmp_path):
    info = run(["info", MODEL], server.socket, tmp_path)
    assert info.returncode == 0 and "checksum verified" in info.stdout
    assert "ran `vmdm" not in server.text(), "only sample goes to the server"
    # another build (a copy of the binaries) is refused by the server and runs in its own process
    other = tmp_path / "other"
    other.mkdir()
    for name in ("vmdm", "vmdm-core"):
        shutil.copy2(VMDM.parent / name, other / name)
    p = run(sample_args("o.npz"), server.socket, tmp_path, exe=other / "vmdm")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "o.npz").exists()
    assert "refused a request: another build of vmdm" in server.text() and "ran `vmdm" not in server.text()


def test_no_server_stale_socket_and_bad_requests(tmp_path):
    # a socket file nobody listens on (a server that was killed): the client runs the command itself
    stale = tmp_path / "stale.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(stale))
    s.close()
    p = run(sample_args("a.npz"), stale, tmp_path)
    assert p.returncode == 0 and (tmp_path / "a.npz").exists(), p.stderr
    # a new server takes the stale socket over; a second one on the same socket is refused by name
    srv = Server(tmp_path, sock=stale)
    try:
        second = subprocess.run([str(VMDM.parent / "vmdm-core"), "serve", "--socket", str(srv.socket)],
                                capture_output=True, text=True, timeout=60)
        assert second.returncode == 1 and "another vmdm serve already listens on" in second.stderr
        # malformed requests are dropped and logged; the server goes on serving
        folder = os.open(tmp_path, os.O_RDONLY | os.O_DIRECTORY)
        for payload, with_fds in [(b"garbage", False), (struct.pack("<I", 5) + b"ab\0c\0", True),
                                  (struct.pack("<I", 1 << 30), True)]:
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(srv.socket))
            assert c.recv(1) == b"A"
            if with_fds:
                socket.send_fds(c, [payload], [0, 1, 2, folder])
            else:
                c.sendall(payload)
            c.settimeout(15)
            try:
                reply = c.recv(200)
            except ConnectionResetError:  # closed with our unread bytes
                reply = b""
            c.close()
            assert reply[:1] in (b"", b"R"), reply
        os.close(folder)
        log = srv.text()
        assert "dropped a request" in log and "refused a request" in log
        p = run(sample_args("b.npz"), srv.socket, tmp_path)
        assert p.returncode == 0 and "ran `vmdm sample" in srv.text()
    finally:
        srv.stop()


def test_busy_server_and_hang_up(server, tmp_path):
    # A long command holds the server; a second client meanwhile runs its command itself.
    long_args = ["sample", "--model", MODEL, "--num", "32", "--sampler", "ddpm", "--steps", "1000", "--out", "long.npz"]
    env = dict(os.environ, VMDM_SERVER=str(server.socket))
    long = subprocess.Popen([str(VMDM), *map(str, long_args)], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = long.stderr.readline()  # the progress bar's first line: the server has started the command
    assert line.startswith("sample ["), line
    t0 = time.monotonic()
    p = run(sample_args("short.npz"), server.socket, tmp_path)
    assert p.returncode == 0 and (tmp_path / "short.npz").exists(), p.stderr
    assert long.poll() is None, "the short command did not wait for the long one"
    # The long one's client dies (Ctrl-C at a terminal; SIGTERM here, since a shell without job
    # control starts background commands with SIGINT ignored): the server stops it at its next step
    long.send_signal(signal.SIGTERM)
    long.wait(timeout=30)
    for _ in range(300):
        if "(cancelled" in server.text():
            break
        time.sleep(0.1)
    assert "(cancelled" in server.text(), server.text()
    assert time.monotonic() - t0 < 120
    assert not (tmp_path / "long.npz").exists(), "a cancelled command writes nothing"
    assert server.text().count("ran `vmdm sample") == 1, "the short command was not served"
    p = run(sample_args("after.npz"), server.socket, tmp_path)
    assert p.returncode == 0 and server.text().count("ran `vmdm sample") == 2
    # stopping the server while it runs a command cancels the command: the client hears exit 1
    long = subprocess.Popen([str(VMDM), *map(str, long_args)], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert long.stderr.readline().startswith("sample [")
    server.proc.send_signal(signal.SIGTERM)
    server.proc.wait(timeout=60)
    status = long.wait(timeout=30)
    # Seen once in a CI run (issue 27): the server died here without unwinding; say how it ended.
    assert status == 1 and not (tmp_path / "long.npz").exists(), (
        f"client exit {status}, server exit {server.proc.returncode}; client stderr:\n{long.stderr.read()}\n"
        f"server log:\n{server.text()}")
    assert "sampling cancelled" in long.stderr.read()
    assert server.text().count("(cancelled") == 2 and "stopping" in server.text()


# ---- crashes and trust (issue 27) ----

CORE = VMDM.parent / "vmdm-core"
MAGIC = "vmdm-serve-2"


def build_identity(path):
    """What serve_protocol.h's file_identity() says of a file: the server's build check."""
    st = os.stat(path)
    return f"{st.st_dev}:{st.st_ino}:{st.st_size}:{st.st_mtime_ns // 10**9}.{st.st_mtime_ns % 10**9}"


def raw_request(sock_path, fields, folder):
    """Sends a hand-made request (the strings as given, with stdin, stdout, stderr and `folder`);
    returns the server's reply (b"" when it closed the connection)."""
    body = b"".join(f.encode() + b"\0" for f in fields)
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    c.settimeout(30)
    c.connect(str(sock_path))
    try:
        assert c.recv(1) == b"A"
        socket.send_fds(c, [struct.pack("<I", len(body))], [0, 1, 2, folder])
        c.sendall(body)
        reply = b""
        while chunk := c.recv(300):  # until the server closes: a served command has then finished
            reply += chunk
        return reply
    except (ConnectionResetError, BrokenPipeError):
        return b""
    finally:
        c.close()


def test_request_counts_that_would_wrap_are_refused(server, tmp_path):
    # argc "-2" went through std::stoul as 2^64 - 2; the size_t bounds wrapped and the argv copy
    # threw length_error outside any try: the server died. Every such count is refused now.
    ident = build_identity(CORE)
    argv = ["vmdm", "sample", "--help"]
    cases = {
        "negative argc": [MAGIC, ident, "22", "-2", *argv, "0"] + ["sample"] * 20,
        "argc 2^64-1": [MAGIC, ident, "22", str(2**64 - 1), *argv, "0"],
        "argc 2^64+3": [MAGIC, ident, "22", str(2**64 + 3), *argv, "0"],
        "argc with a sign": [MAGIC, ident, "22", "+3", *argv, "0"],
        "argc past the end": [MAGIC, ident, "22", "40", *argv, "0"],
        "negative envc": [MAGIC, ident, "22", "3", *argv, "-1", "A=1"],
        "envc 2^64-1": [MAGIC, ident, "22", "3", *argv, str(2**64 - 1), "A=1"],
        "envc too small": [MAGIC, ident, "22", "3", *argv, "0", "A=1"],
        "env without =": [MAGIC, ident, "22", "3", *argv, "1", "A"],
        "umask not octal": [MAGIC, ident, "9z", "3", *argv, "0"],
    }
    folder = os.open(tmp_path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        for name, fields in cases.items():
            reply = raw_request(server.socket, fields, folder)
            assert reply[:1] == b"R", (name, reply)
            assert server.proc.poll() is None, f"{name}: the server died:\n{server.text()}"
        # a well-formed hand-made request is served (so the cases above failed for their counts alone)
        env = [f"{k}={v}" for k, v in os.environ.items()]
        ok = [MAGIC, ident, "22", "3", *argv, str(len(env)), *env]
        assert raw_request(server.socket, ok, folder)[:1] == b"S"
    finally:
        os.close(folder)
    assert server.text().count("refused a request: a malformed") == len(cases) - 1
    assert "refused a request: environment entry 0 is not NAME=value" in server.text()
    p = run(sample_args("after.npz"), server.socket, tmp_path)
    assert p.returncode == 0 and server.text().count("ran `vmdm sample") == 2, p.stderr


def samples_file(path, **fields):
    """A "vmdm.samples" archive whose entries are `fields` (None leaves one out)."""
    arrays = dict(format=np.array("vmdm.samples"), poses=np.zeros((1, 4, 24, 3), np.float32),
                  trans=np.zeros((1, 4, 3), np.float32), fps=np.array(30.0))
    arrays.update(fields)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


BAD_SAMPLES = {  # name: (entries, the field the error must name)
    "short_trans": (dict(poses=np.zeros((1, 200000, 24, 3), np.float32), trans=np.zeros(1, np.float32)), "trans"),
    "trans_frames": (dict(trans=np.zeros((1, 3, 3), np.float32)), "trans"),
    "trans_motions": (dict(trans=np.zeros((2, 4, 3), np.float32)), "trans"),
    "no_trans": (dict(trans=None), "trans"),
    "poses_3d": (dict(poses=np.zeros((4, 24, 3), np.float32)), "poses"),
    "poses_joints": (dict(poses=np.zeros((1, 4, 7, 3), np.float32)), "poses"),
    "poses_no_frames": (dict(poses=np.zeros((1, 0, 24, 3), np.float32), trans=np.zeros((1, 0, 3), np.float32)), "poses"),
    "poses_strings": (dict(poses=np.array([[[["a", "b", "c"]] * 24] * 4])), "poses"),
    "fps_pair": (dict(fps=np.array([30.0, 30.0])), "fps"),
    "fps_zero": (dict(fps=np.array(0.0)), "fps"),
}


def test_malformed_samples_files_give_a_clean_error(server, tmp_path):
    # The review's file (poses (1, 200000, 24, 3), trans (1,)) made `vmdm sample --keyframes` exit
    # 139, and through the server it killed the server.
    # Every case through the server (the same loader, and the model stays loaded); a few also in a
    # process of their own (each loads LibTorch and the model), which must print the same.
    for name, (fields, field) in BAD_SAMPLES.items():
        bad = samples_file(tmp_path / f"bad_{name}.npz", **fields)
        args = ["sample", "--model", MODEL, "--keyframes", bad.name, "--steps", "2", "--no-progress", "--out", "o.npz"]
        served = run(args, server.socket, tmp_path)
        assert served.returncode == 1, (name, served.returncode, served.stderr)
        assert f"bad_{name}.npz: entry '{field}': expected" in served.stderr, (name, served.stderr)
        assert server.proc.poll() is None, f"{name}: the server died:\n{server.text()}"
        if name in ("short_trans", "poses_3d", "fps_pair"):
            local = run(args, None, tmp_path)
            assert (local.returncode, local.stderr) == (served.returncode, served.stderr), name
    assert server.text().count("ran `vmdm sample") == len(BAD_SAMPLES)
    assert not (tmp_path / "o.npz").exists()
    # a well-formed samples file still works as keyframes
    p = run(sample_args("k.npz"), server.socket, tmp_path)
    assert p.returncode == 0, p.stderr
    p = run(["sample", "--model", MODEL, "--keyframes", "k.npz", "--steps", "2", "--no-progress", "--out", "o.npz"],
            server.socket, tmp_path)
    assert p.returncode == 0 and (tmp_path / "o.npz").exists(), p.stderr


@pytest.mark.skipif(os.getuid() != 0, reason="needs root (a folder of another user)")
def test_serve_refuses_socket_folders_others_could_control(tmp_path):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(real)
    open_folder = tmp_path / "open"
    open_folder.mkdir()
    open_folder.chmod(0o750)
    # the fallback /tmp/vmdm-<uid>, made first by another user (mode 1777 lets us write in it)
    squatted = tmp_path / f"vmdm-{os.getuid()}"
    squatted.mkdir()
    squatted.chmod(0o1777)
    os.chown(squatted, 65534, 65534)
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    os.chown(theirs, 65534, 65534)
    cases = {"link": "is a symbolic link", "open": "has mode 750", squatted.name: "belongs to another user (uid 65534)",
             "theirs": "belongs to another user (uid 65534)"}
    for folder, why in cases.items():
        p = subprocess.run([str(CORE), "serve", "--socket", str(tmp_path / folder / "s.sock")], capture_output=True,
                           text=True, timeout=60)
        assert p.returncode == 1 and why in p.stderr and "pass --socket" in p.stderr, (folder, p.stderr)
        assert not (tmp_path / folder / "s.sock").exists()


@pytest.mark.skipif(os.getuid() != 0, reason="needs root (a folder of another user)")
def test_launcher_ignores_sockets_in_folders_others_could_control(tmp_path):
    home = tmp_path / "srv"
    home.mkdir(mode=0o700)
    srv = Server(tmp_path, sock=home / "s.sock")
    (tmp_path / "link").symlink_to(home)
    try:
        def served(sock):
            before = srv.text().count("ran `vmdm sample")
            p = run(["sample", "--help"], sock, tmp_path)
            assert p.returncode == 0 and "--keyframes" in p.stdout, p.stderr
            return srv.text().count("ran `vmdm sample") > before

        assert served(home / "s.sock")
        assert not served(tmp_path / "link" / "s.sock"), "a symlinked folder"
        home.chmod(0o755)
        assert not served(home / "s.sock"), "a folder open to others"
        home.chmod(0o700)
        os.chown(home, 65534, 65534)
        assert not served(home / "s.sock"), "a folder of another user"
        os.chown(home, 0, 0)
        assert served(home / "s.sock")
    finally:
        srv.stop()


CLIENT_AS_NOBODY = """
import socket, sys
c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
c.settimeout(20)
c.connect(sys.argv[1])
print(repr(c.recv(1)))
"""


@pytest.mark.skipif(os.getuid() != 0 or not shutil.which("setpriv"), reason="needs root and setpriv")
def test_a_client_of_another_user_is_refused(tmp_path):
    # The socket's folder and the socket are private (and pytest's folders are closed to others);
    # open a folder in /tmp to uid 65534 so that the server's own check is what is tested.
    folder = pathlib.Path(tempfile.mkdtemp(prefix="vmdm-test-", dir="/tmp"))
    srv = Server(tmp_path, sock=folder / "s.sock")
    try:
        folder.chmod(0o711)
        srv.socket.chmod(0o777)
        p = subprocess.run(["setpriv", "--reuid", "65534", "--regid", "65534", "--clear-groups", "/usr/bin/python3", "-c",
                            CLIENT_AS_NOBODY, str(srv.socket)], capture_output=True, text=True, timeout=60)
        folder.chmod(0o700)
        assert p.returncode == 0 and p.stdout.strip() == "b''", (p.stdout, p.stderr)
        assert "refused a client of another user (uid 65534)" in srv.text()
        assert run(sample_args("a.npz"), srv.socket, tmp_path).returncode == 0
        assert srv.text().count("ran `vmdm sample") == 1
    finally:
        srv.stop()
        shutil.rmtree(folder, ignore_errors=True)


def test_confined_clients_run_the_command_themselves(server, tmp_path):
    def ran_locally(prefix, what):
        before = server.text().count("ran `vmdm sample")
        env = dict(os.environ, VMDM_SERVER=str(server.socket))
        p = subprocess.run([*prefix, str(VMDM), "sample", "--help"], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 0 and "--keyframes" in p.stdout, p.stderr
        assert server.text().count("ran `vmdm sample") == before, f"{what}: served"
        assert f"refused a request: the client runs in another {what}; it runs the command itself" in server.text()

    checked = 0
    if subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0:
        ran_locally(["unshare", "-m"], "mount namespace")
        checked += 1
    # another cgroup (v1 pids controller, or v2): the client moves itself there before it starts vmdm
    for base in ("/sys/fs/cgroup/pids", "/sys/fs/cgroup/unified", "/sys/fs/cgroup"):
        group = pathlib.Path(base) / f"vmdm-test-{os.getpid()}"
        try:
            group.mkdir()
        except OSError:
            continue
        try:
            ran_locally(["sh", "-c", f'echo $$ > {group}/cgroup.procs && exec "$@"', "sh"], "cgroup")
            checked += 1
        finally:
            group.rmdir()
        break
    if not checked:
        pytest.skip("neither `unshare -m` nor a new cgroup is allowed here")
    # an unconfined client is still served
    assert run(sample_args("a.npz"), server.socket, tmp_path).returncode == 0
    assert server.text().count("ran `vmdm sample") == 1


def test_a_slow_client_is_dropped_at_the_request_deadline(tmp_path):
    # One deadline for the whole request: a client sending a byte a second used to hold the server
    # (each read waited up to 10 s anew).
    srv = Server(tmp_path, args=["--request-timeout", "2"])
    try:
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.connect(str(srv.socket))
        assert c.recv(1) == b"A"
        folder = os.open(tmp_path, os.O_RDONLY | os.O_DIRECTORY)
        t0 = time.monotonic()
        socket.send_fds(c, [struct.pack("<I", 64)], [0, 1, 2, folder])  # the length, then the body a byte a second
        os.close(folder)
        dropped = None
        for _ in range(15):
            time.sleep(1)
            try:
                c.send(b"\0")
            except (BrokenPipeError, ConnectionResetError):
                dropped = time.monotonic() - t0
                break
        c.close()
        assert dropped is not None and dropped < 6, dropped
        assert "dropped a request: the request was not complete within the deadline" in srv.text()
        p = run(sample_args("a.npz"), srv.socket, tmp_path)
        assert p.returncode == 0 and "ran `vmdm sample" in srv.text(), p.stderr
    finally:
        srv.stop()


def test_the_launcher_does_not_hang_on_a_server_that_stopped_accepting(server, tmp_path):
    server.proc.send_signal(signal.SIGSTOP)
    fillers = []
    try:
        for _ in range(200):  # fill the listen backlog: a further connect would wait
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.setblocking(False)
            fillers.append(c)
            if c.connect_ex(str(server.socket)) != 0:
                break
        t0 = time.monotonic()
        p = run(["sample", "--help"], server.socket, tmp_path, timeout=60)
        assert p.returncode == 0 and "--keyframes" in p.stdout, p.stderr
        assert time.monotonic() - t0 < 30
    finally:
        for c in fillers:
            c.close()
        server.proc.send_signal(signal.SIGCONT)
    assert "ran `vmdm" not in server.text()


def test_other_process_wide_settings_run_the_command_locally(server, tmp_path):
    # The server read these once, at its start: a served command would silently ignore the client's.
    for name, value in [("VMDM_GEMM_SERIAL_MFLOP", "0"), ("VMDM_CPU_ALLOCATOR", "system"), ("OMP_NUM_THREADS", "1"),
                        ("DNNL_VERBOSE", "0")]:
        p = run(["sample", "--help"], server.socket, tmp_path, env_extra={name: value})
        assert p.returncode == 0 and "--keyframes" in p.stdout, p.stderr
        assert f"refused a request: the client's values of {name} differ from the server's" in server.text(), name
    assert "ran `vmdm" not in server.text()
    # the same values as the server's (its environment is this test's) are served
    assert run(["sample", "--help"], server.socket, tmp_path).returncode == 0
    assert server.text().count("ran `vmdm sample") == 1


def test_a_server_with_other_settings_runs_nothing_for_a_default_client(tmp_path):
    srv = Server(tmp_path, env=dict(os.environ, VMDM_CPU_ALLOCATOR="system"))
    try:
        assert run(["sample", "--help"], srv.socket, tmp_path).returncode == 0
        assert "refused a request: the client's values of VMDM_CPU_ALLOCATOR differ" in srv.text() and "ran `vmdm" not in srv.text()
    finally:
        srv.stop()


def test_warm_up_output_is_not_a_predictable_name_in_tmp(tmp_path):
    # The warm-up sample wrote $TMPDIR/vmdm-serve-warm-up-<pid>.npz: anyone could make that name
    # first (here a folder), and the server failed to start. `exec` keeps the shell's pid.
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    log = tmp_path / "warm.log"
    script = f'mkdir "$TMPDIR/vmdm-serve-warm-up-$$.npz" && exec "$@"'
    with open(log, "w") as out:
        proc = subprocess.Popen(["sh", "-c", script, "sh", str(CORE), "serve", "--socket", str(tmp_path / "w.sock"),
                                 "--warm-up", str(MODEL), "--idle-exit", "1"], env=env, stdout=out, stderr=subprocess.STDOUT)
        try:
            for _ in range(600):
                if "serving" in log.read_text() or proc.poll() is not None:
                    break
                time.sleep(0.1)
            assert "warmed up with" in log.read_text() and proc.poll() is None, log.read_text()
            assert [p.name for p in tmp.iterdir()] == [f"vmdm-serve-warm-up-{proc.pid}.npz"], "its own folder is gone"
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=60)
