#!/usr/bin/python3
"""A mutational fuzzer for the HumanAct12 pickle path (vmdm.datasets.parse_humanact12, which runs
the restricted unpickler). No third-party fuzzer: byte mutations over a seed corpus made here.

    PYTHONPATH=build/python /usr/bin/python3 scripts/fuzz_pickle.py --seconds 600 --findings /tmp/fz

Every input must either load (data comes back) or raise vmdm.datasets.DatasetFileError (the
project's error type, a ValueError; RestrictedPickleError is one) whose message starts with the
file's name. Anything else is a finding, saved under --findings:

* another exception type (TypeError, KeyError, MemoryError, RecursionError, ...);
* a crash (the worker dies by a signal: segfault, abort);
* a slow input (> --time-limit s, stopped by SIGALRM) or a hang (no progress for 10 s: killed);
* memory over --memory-mb (the worker runs under RLIMIT_AS): a MemoryError or a kill;
* code execution: an audit hook in the worker reports os.system, subprocess, exec, compile,
  imports, ctypes, os.exec*/spawn/fork during a load, and the seeds' payloads `touch` a marker
  file that must never appear.

Inputs run in forked workers, batch after batch; before each input the worker copies it into
shared memory, so the parent saves the exact input that crashed or hung a worker. Inputs that
give an outcome not seen before (the error message with its numbers blanked) join the corpus.
The summary (executions, outcomes, findings, line coverage of the loader's functions over the seeds and a sample of the corpus)
is printed as JSON; the exit status is 1 when there are findings.
"""
import argparse
import collections
import json
import mmap
import os
import pickle
import random
import re
import resource
import signal
import struct
import sys
import tempfile
import time
import traceback

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: no thread pools, small RLIMIT_AS
os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = os.path.dirname(os.path.dirname(os.path.realpath(__file__)))
for p in (os.path.join(ROOT, "build", "python"),):
    if os.path.isdir(p) and p not in sys.path:
        sys.path.insert(0, p)

import numpy as np  # noqa: E402

from vmdm import datasets  # noqa: E402

NAME = "fuzz/humanact12poses.pkl"
SHM_SIZE = 1 << 20


# --------------------------------------------------------------------------------------------
# seeds
class _Cmd:
    """Pickles as a call of func(*args): the payloads the loader must refuse."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


def make_seeds(marker):
    """Small valid pickles (HumanAct12-like dicts, numpy dtypes, containers) in protocols 0-5,
    plus a few payloads that would run `touch MARKER`."""
    import functools
    import subprocess
    rng = np.random.default_rng(0)
    objs = []
    for frames in (1, 3):
        objs.append({"poses": [rng.normal(size=(frames, 72)).astype(np.float32)],
                     "joints3D": [rng.normal(size=(frames, 24, 3))], "y": [np.int64(3)]})
    objs.append({"poses": [rng.normal(size=(2, 24, 3)).tolist()], "y": [1]})
    objs.append({"poses": (np.zeros((2, 72)), np.ones((1, 72), dtype=">f8")), "y": np.array([0, 11])})
    objs.append(collections.OrderedDict(poses=[np.zeros((1, 72), dtype=np.float16)], y=[np.array([5])]))
    objs.append({"a": np.array(["ab", "c"]), "b": np.array([b"x"]), "c": np.array([1, "a", None], dtype=object),
                 "d": {1, 2}, "e": frozenset([3]), "f": 1 + 2j, "g": b"by", "h": bytearray(b"ba"),
                 "i": np.asfortranarray(np.ones((2, 3))), "j": np.float32(2.5), "k": np.bool_(True),
                 "l": 10 ** 30, "m": slice(1, 2), "n": range(3), "o": (1.5, None, True), "p": np.array(True),
                 "q": [[1, 2], [3, 4]], "r": np.arange(4, dtype=np.uint16), "s": np.complex64(1j)})
    evil = [_Cmd(os.system, f"touch {marker}"), _Cmd(subprocess.call, ["touch", marker]),
            _Cmd(eval, f"__import__('os').system('touch {marker}')"),
            _Cmd(functools.partial(os.system, f"touch {marker}")),
            _Cmd(np.load, marker)]
    seeds = []
    for proto in range(pickle.HIGHEST_PROTOCOL + 1):
        for o in objs:
            seeds.append(pickle.dumps(o, protocol=proto))
        for e in evil:
            try:
                seeds.append(pickle.dumps({"poses": [np.zeros((1, 72))], "y": [e]}, protocol=proto))
            except Exception:  # a partial of a builtin does not pickle in every protocol
                pass
    return seeds


# --------------------------------------------------------------------------------------------
# mutations
_OPCODES = [op.code.encode("latin1") for op in __import__("pickletools").opcodes]
_INTERESTING = [0, 1, 0x7F, 0x80, 0xFF, 0x7FFF, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF, 1 << 31, 1 << 40, (1 << 63) - 1,
                (1 << 64) - 1, 64, 72, 1000, 10 ** 9]
_TOKENS = [b"numpy\n", b"ndarray\n", b"dtype\n", b"_reconstruct\n", b"scalar\n", b"builtins\n", b"__builtin__\n",
           b"os\nsystem\n", b"posix\nsystem\n", b"builtins\neval\n", b"builtins\ngetattr\n", b"copyreg\n_reconstructor\n",
           b"functools\npartial\n", b"numpy\nload\n", b"numpy.testing\nrundocs\n", b"subprocess\nPopen\n",
           b"f8", b"O8", b"S2", b"U3", b"V8", b"M8", b"latin1", b"poses", b"joints3D", b"y"]


def mutate(data, rng, pool, max_len):
    b = bytearray(data)
    for _ in range(rng.choice((1, 1, 1, 2, 3, 5, 8))):
        k = rng.randrange(12)
        n = len(b)
        i = rng.randrange(n + 1)
        if k == 0 and n:  # flip a bit
            j = rng.randrange(n)
            b[j] ^= 1 << rng.randrange(8)
        elif k == 1 and n:  # random byte
            b[rng.randrange(n)] = rng.randrange(256)
        elif k == 2:  # insert an opcode
            b[i:i] = rng.choice(_OPCODES)
        elif k == 3 and n:  # delete a range
            b[i:i + rng.randrange(1, 16)] = b""
        elif k == 4 and n:  # duplicate a range
            j = rng.randrange(n)
            b[i:i] = b[j:j + rng.randrange(1, 32)]
        elif k == 5 and n >= 8:  # an interesting little-endian int of 1, 2, 4 or 8 bytes
            w = rng.choice((1, 2, 4, 8))
            j = rng.randrange(max(1, n - w))
            b[j:j + w] = (rng.choice(_INTERESTING) % (1 << (8 * w))).to_bytes(w, "little")
        elif k == 6:  # splice with another input
            other = rng.choice(pool)
            j = rng.randrange(len(other) + 1)
            b = b[:i] + other[j:j + rng.randrange(1, 256)] + b[i:]
        elif k == 7:  # insert a token (names, type codes)
            b[i:i] = rng.choice(_TOKENS)
        elif k == 8 and n:  # truncate
            del b[rng.randrange(n):]
        elif k == 9 and n:  # repeat a short chunk many times (nesting, stack growth)
            j = rng.randrange(n)
            chunk = bytes(b[j:j + rng.randrange(1, 4)])
            b[i:i] = chunk * rng.choice((10, 100, 1000, 20000))
        elif k == 10 and n:  # ASCII digits (protocol 0 ints, lengths, memo ids)
            b[i:i] = str(rng.choice(_INTERESTING + [-1, -2 ** 31])).encode()
        elif k == 11 and n >= 2:  # swap two bytes
            j, m = rng.randrange(n), rng.randrange(n)
            b[j], b[m] = b[m], b[j]
        if len(b) > max_len:
            del b[max_len:]
    return bytes(b)


# --------------------------------------------------------------------------------------------
# the worker
class _Timeout(BaseException):
    pass


_IN_TARGET = [False]
# --target pickle: plain pickle.loads, to show that the fuzzer does find (and survive) what the
# restricted loader prevents.
_TARGETS = {"humanact12": datasets.parse_humanact12, "pickle": lambda data, name: pickle.loads(data)}
_TARGET = [datasets.parse_humanact12]
_EVENTS = []
_BAD_EVENTS = ("os.system", "os.exec", "os.spawn", "os.posix_spawn", "os.fork", "subprocess.Popen", "exec",
               "compile", "import", "ctypes.dlopen", "ctypes.dlsym", "os.startfile", "pty.spawn", "shutil.rmtree",
               "os.remove", "os.rename", "open")


def _audit(event, args):
    if _IN_TARGET[0] and event.startswith(_BAD_EVENTS):
        if event == "import" and args and str(args[0]).startswith("encodings."):
            return  # the codec modules the pickle opcodes decode with (fixed names, not chosen by the file)
        _EVENTS.append(f"{event}({_short_args(args)})")


def _short_args(args):
    try:
        return repr(args[0])[:60] if args else ""
    except Exception:
        return "?"


def outcome_signature(e):
    if e is None:
        return "loaded"
    msg = str(e).split(": ", 1)[-1]
    msg = re.sub(r"'[^']*'|\"[^\"]*\"|b'[^']*'", "Q", msg)  # names, reprs
    return type(e).__name__ + ":" + re.sub(r"\d+", "#", msg)[:60]


def run_one(data, time_limit):
    """(ok, signature, detail) of one input through the HumanAct12 path."""
    _EVENTS.clear()
    signal.setitimer(signal.ITIMER_REAL, time_limit)
    _IN_TARGET[0] = True
    err = None
    try:
        _TARGET[0](data, NAME)
    except datasets.DatasetFileError as e:
        err = e
    except _Timeout:
        return False, "slow", f"over {time_limit} s"
    except BaseException as e:  # noqa: B902 - anything else is the finding
        _IN_TARGET[0] = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        return False, "exception:" + type(e).__name__, "".join(traceback.format_exception(e))[-3000:]
    finally:
        _IN_TARGET[0] = False
        signal.setitimer(signal.ITIMER_REAL, 0)
    if _EVENTS:
        return False, "code-execution:" + _EVENTS[0], f"audit events during the load: {sorted(set(_EVENTS))}"
    if err is not None and not str(err).startswith(NAME + ":"):
        return False, "unnamed-error", f"error does not name the file: {err}"
    return True, outcome_signature(err), ""


def worker(shm, pool, n, seed, args, corpus_dir, seen):
    """Runs n mutated inputs; writes findings/new outcomes as files; exits."""
    soft = _vm_bytes() + (args.memory_mb << 20)  # on top of what the forked parent already maps
    resource.setrlimit(resource.RLIMIT_AS, (soft, soft))
    signal.signal(signal.SIGALRM, lambda *_: (_ for _ in ()).throw(_Timeout()))
    import codecs
    for enc in ("latin1", "utf-8", "ascii", "raw-unicode-escape", "unicode-escape"):
        codecs.lookup(enc)
    sys.addaudithook(_audit)
    rng = random.Random(seed)
    stats = collections.Counter()
    new = 0
    for k in range(n):
        data = mutate(rng.choice(pool), rng, pool, args.max_len) if rng.random() > 0.02 else rng.choice(pool)
        struct.pack_into("<QQ", shm, 0, k + 1, len(data))
        shm[16:16 + len(data)] = data
        ok, sig, detail = run_one(data, args.time_limit)
        stats[sig.split(":")[0] if ok else sig] += 1
        if not ok:
            _save_finding(args.findings, sig, data, detail)
        elif sig not in seen:
            seen.add(sig)
            new += 1
            with open(os.path.join(corpus_dir, f"new-{seed}-{k}.pkl"), "wb") as f:
                f.write(data)
    struct.pack_into("<QQ", shm, 0, n + 1, 0)
    with open(os.path.join(corpus_dir, f".stats-{seed}.json"), "w") as f:
        json.dump({"stats": stats, "seen": sorted(seen), "new": new}, f)
    os._exit(0)


def _vm_bytes():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) << 10
    return 0


def _save_finding(folder, kind, data, detail):
    """Saves an input and what happened (at most 20 inputs of one kind; the count is in the summary)."""
    os.makedirs(folder, exist_ok=True)
    kind_file = re.sub(r"[^A-Za-z0-9_.-]", "_", kind)[:80]
    with open(os.path.join(folder, "counts.txt"), "a") as f:
        f.write(kind_file + "\n")
    if sum(1 for n in os.listdir(folder) if n.startswith(kind_file + "-") and n.endswith(".txt")) >= 20:
        return
    base = os.path.join(folder, kind_file + "-" + str(abs(hash(data)) % 10 ** 10))
    with open(base + ".pkl", "wb") as f:
        f.write(data)
    with open(base + ".txt", "w") as f:
        f.write(kind + "\n" + detail + "\n")


# --------------------------------------------------------------------------------------------
# the parent
def coverage_of(inputs):
    """Lines of vmdm/datasets.py run by parse_humanact12 over ``inputs`` (and how many it has)."""
    path = os.path.realpath(datasets.__file__)
    lines = set()

    def tracer(frame, event, arg):
        if os.path.realpath(frame.f_code.co_filename) != path:
            return None
        if event == "line":
            lines.add(frame.f_lineno)
        return tracer

    sys.settrace(tracer)
    try:
        for d in inputs:
            try:
                datasets.parse_humanact12(d, NAME)
            except datasets.DatasetFileError:
                pass
    finally:
        sys.settrace(None)
    total = set()
    with open(path) as f:
        src = compile(f.read(), path, "exec")
    loader = ("RestrictedUnpickler.", "restricted_loads", "parse_humanact12", "_float_array", "_action_id",
              "_short", "_is_int", "_refusing")

    def walk(code):
        if code.co_qualname.startswith(loader):
            total.update(ln for _, _, ln in code.co_lines() if ln is not None and ln != code.co_firstlineno)
        for c in code.co_consts:
            if hasattr(c, "co_lines"):
                walk(c)
    walk(src)
    return len(lines & total), len(total)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="how long to fuzz (default %(default)s)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--batch", type=int, default=2000, help="inputs per forked worker")
    ap.add_argument("--max-len", type=int, default=64 << 10, help="largest input in bytes")
    ap.add_argument("--time-limit", type=float, default=2.0, help="seconds one input may take")
    ap.add_argument("--memory-mb", type=int, default=1024, help="memory a worker may add (RLIMIT_AS), MiB")
    ap.add_argument("--findings", default=None, help="folder for findings (default: a temporary one)")
    ap.add_argument("--corpus", default=None, help="folder for the grown corpus (default: a temporary one)")
    ap.add_argument("--coverage", action="store_true", help="measure the loader's line coverage at the end")
    ap.add_argument("--report", default=None, help="also write the JSON summary here")
    ap.add_argument("--target", choices=sorted(_TARGETS), default="humanact12",
                    help="humanact12: vmdm.datasets.parse_humanact12 (default); pickle: plain pickle.loads")
    args = ap.parse_args(argv)
    _TARGET[0] = _TARGETS[args.target]
    tmp = tempfile.mkdtemp(prefix="fuzz_pickle-")
    args.findings = args.findings or os.path.join(tmp, "findings")
    corpus_dir = args.corpus or os.path.join(tmp, "corpus")
    os.makedirs(corpus_dir, exist_ok=True)
    marker = os.path.join(tmp, "PAYLOAD_RAN")
    pool = make_seeds(marker)
    n_seeds = len(pool)
    seen = set()
    for name in sorted(os.listdir(corpus_dir)):
        if name.endswith(".pkl"):
            with open(os.path.join(corpus_dir, name), "rb") as f:
                pool.append(f.read())
    shm = mmap.mmap(-1, SHM_SIZE)
    stats = collections.Counter()
    crashes = collections.Counter()
    start = time.monotonic()
    batch = 0
    execs = 0
    while time.monotonic() - start < args.seconds:
        seed = args.seed * 1_000_003 + batch
        struct.pack_into("<QQ", shm, 0, 0, 0)
        pid = os.fork()
        if pid == 0:
            try:
                worker(shm, pool, args.batch, seed, args, corpus_dir, set(seen))
            finally:
                os._exit(3)
        last, last_change = 0, time.monotonic()
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            k, n = struct.unpack_from("<QQ", shm, 0)
            if done:
                break
            if k != last:
                last, last_change = k, time.monotonic()
            elif time.monotonic() - last_change > max(10.0, 5 * args.time_limit):
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                status = -1
                break
            time.sleep(0.05)
        k, n = struct.unpack_from("<QQ", shm, 0)
        data = bytes(shm[16:16 + n])
        if status == -1:
            _save_finding(args.findings, "hang", data, "no progress for 10 s: killed")
            crashes["hang"] += 1
            execs += k
        elif os.WIFSIGNALED(status) or os.WEXITSTATUS(status) != 0:
            why = f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else f"exit {os.WEXITSTATUS(status)}"
            _save_finding(args.findings, "crash", data, f"worker died ({why}) on this input")
            crashes["crash"] += 1
            execs += k
        else:
            execs += args.batch
            sfile = os.path.join(corpus_dir, f".stats-{seed}.json")
            with open(sfile) as f:
                s = json.load(f)
            os.unlink(sfile)
            stats.update(s["stats"])
            seen.update(s["seen"])
        for name in sorted(os.listdir(corpus_dir)):
            if name.startswith(f"new-{seed}-"):
                with open(os.path.join(corpus_dir, name), "rb") as f:
                    pool.append(f.read())
        batch += 1
    elapsed = time.monotonic() - start
    if os.path.exists(marker):
        _save_finding(args.findings, "payload-ran", b"", f"{marker} exists: a seed's command ran")
        crashes["payload-ran"] += 1
    counts = collections.Counter()
    if os.path.exists(os.path.join(args.findings, "counts.txt")):
        with open(os.path.join(args.findings, "counts.txt")) as f:
            counts.update(line.strip() for line in f)
    findings = sorted(f for f in os.listdir(args.findings) if f.endswith(".txt") and f != "counts.txt") \
        if os.path.isdir(args.findings) else []
    coverage = "not measured (--coverage)"
    if args.coverage:
        t0 = time.monotonic()
        small = [d for d in pool[n_seeds:] if len(d) <= 4 << 10]
        sample = pool[:n_seeds] + random.Random(0).sample(small, min(200, len(small)))
        covered, lines = coverage_of(sample)
        coverage = (f"{covered}/{lines} lines (seeds + {len(sample) - n_seeds} corpus inputs, "
                    f"{time.monotonic() - t0:.0f} s)")
    summary = {
        "executions": execs, "seconds": round(elapsed, 1), "exec_per_s": round(execs / max(elapsed, 1e-9)),
        "seeds": n_seeds, "corpus": len(pool), "distinct_outcomes": len(seen),
        "loaded": stats.get("loaded", 0), "refused": stats.get("RestrictedPickleError", 0) + stats.get("DatasetFileError", 0),
        "findings": sum(counts.values()), "findings_by_kind": dict(counts.most_common()),
        "finding_files": findings[:20], "crashes_or_hangs": dict(crashes),
        "other_findings": {k: v for k, v in stats.items() if k not in ("loaded", "RestrictedPickleError", "DatasetFileError")},
        "loader_coverage": coverage, "findings_dir": args.findings,
    }
    text = json.dumps(summary, indent=1)
    print(text)
    if args.report:
        with open(args.report, "w") as f:
            f.write(text + "\n")
    return 1 if counts else 0


if __name__ == "__main__":
    sys.exit(main())
