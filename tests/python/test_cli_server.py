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
import struct
import subprocess
import time

import numpy as np
import pytest

from conftest import ROOT, VMDM

MODEL = ROOT / "models" / "default.pt"
pytestmark = pytest.mark.skipif(not MODEL.exists(), reason="needs models/default.pt")


class Server:
    def __init__(self, tmp, exe=None, sock=None):
        self.socket = sock or tmp / "s.sock"
        self.log_path = tmp / "serve.log"
        core = pathlib.Path(exe or VMDM).parent / "vmdm-core"
        self.log = open(self.log_path, "w")
        self.proc = subprocess.Popen([str(core), "serve", "--socket", str(self.socket), "--idle-exit", "10"],
                                     stdout=self.log, stderr=subprocess.STDOUT)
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


def run(args, sock, cwd, exe=None, timeout=300, **kw):
    env = dict(os.environ, VMDM_SERVER=str(sock) if sock else "off")
    return subprocess.run([str(exe or VMDM), *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, **kw)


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
    assert run(sample_args("c.npz", "--precision", "bf16"), server.socket, tmp_path).returncode == 0
    assert run(sample_args("d.npz"), server.socket, tmp_path).returncode == 0
    assert server.text().count("ran `vmdm sample") == 3
    assert_same_motions(motions(tmp_path / "d.npz"), motions(tmp_path / "b.npz"))
    bf16 = motions(tmp_path / "c.npz")["positions"]
    assert 0 < np.abs(bf16 - motions(tmp_path / "b.npz")["positions"]).mean() < 0.05
    # the client's environment reaches the command (VMDM_NUM_THREADS is read per command)
    env = dict(os.environ, VMDM_SERVER=str(server.socket), VMDM_NUM_THREADS="1")
    p = subprocess.run([str(VMDM), *map(str, sample_args("e.npz"))], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert p.returncode == 0 and server.text().count("ran `vmdm sample") == 4
    assert_same_motions(motions(tmp_path / "e.npz"), motions(tmp_path / "b.npz"), atol=1e-4)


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
        for payload, with_fds in [(b"garbage", False), (struct.pack("<I", 5) + b"ab\0c\0", True),
                                  (struct.pack("<I", 1 << 30), True)]:
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(srv.socket))
            assert c.recv(1) == b"A"
            if with_fds:
                socket.send_fds(c, [payload], [0, 1, 2])
            else:
                c.sendall(payload)
            c.settimeout(15)
            try:
                reply = c.recv(200)
            except ConnectionResetError:  # closed with our unread bytes
                reply = b""
            c.close()
            assert reply[:1] in (b"", b"R"), reply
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
    assert long.wait(timeout=30) == 1 and not (tmp_path / "long.npz").exists()
    assert "sampling cancelled" in long.stderr.read()
    assert server.text().count("(cancelled") == 2 and "stopping" in server.text()
