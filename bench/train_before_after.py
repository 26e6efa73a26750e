#!/usr/bin/env python3
"""docs/bench/train.json with a before/after: `vmdm bench train` of an earlier build (a snapshot of
its bin/ and lib/, RUNPATH set to $ORIGIN/../lib) and of this one, one after the other on this
machine, the later one with the PyPI-free PyTorch reference (python3-torch). The file is the
later run's JSON plus "before" (the earlier build's cases) and "after_over_before" (steps/s ratios):

    python3 bench/train_before_after.py --before .cache/snap_before [--after build] [--rounds 2]

With --rounds 2 each build is run twice, alternating (before, after, before, after), and each case
keeps its faster run, so a slow minute of a shared machine does not decide the ratio.
"""
import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def bench(build, args, reference):
    exe = pathlib.Path(build) / "bin" / "vmdm"
    if not exe.exists():
        sys.exit(f"train_before_after: {exe} not found")
    env = dict(os.environ, VMDM_SERVER="off")
    cmd = [str(exe), "bench", "train", "--json", *args] + ([] if reference else ["--no-reference"])
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode != 0 and "bf16" in p.stderr and "bf16" in args:  # a CPU without native bf16: fp32 alone
        i = args.index("bf16")
        out = bench(build, args[:i] + args[i + 1:], reference)
        out["bf16_refused"] = p.stderr.strip().splitlines()[-1]
        return out
    if p.returncode != 0:
        sys.exit(f"train_before_after: {' '.join(cmd)} failed:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout)


def faster(a, b):
    """Per case, the run with more steps/s (cases absent from one run come from the other)."""
    if a is None:
        return b
    out = dict(a)
    out["cases"] = dict(a["cases"])
    for key, case in b["cases"].items():
        if key not in out["cases"] or case.get("steps_per_s", 0) > out["cases"][key].get("steps_per_s", 0):
            out["cases"][key] = case
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", required=True, help="the earlier build (a folder with bin/vmdm)")
    ap.add_argument("--after", default=str(ROOT / "build"))
    ap.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    ap.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    ap.add_argument("--steps", type=int, default=4, help="timed steps per configuration")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--note", default="", help="what changed between the builds, stored in the file")
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "train.json"))
    a = ap.parse_args()
    args = ["--presets", *a.presets, "--precisions", *a.precisions, "--steps", str(a.steps)]
    before = after = None
    t0 = time.time()
    for r in range(a.rounds):
        before = faster(before, bench(a.before, args, reference=False))
        after = faster(after, bench(a.after, args, reference=(r == 0)))
        print(f"round {r + 1}: {time.time() - t0:.0f} s", file=sys.stderr)
    version = lambda b: subprocess.run([str(pathlib.Path(b) / "bin" / "vmdm"), "--version"], capture_output=True,
                                       text=True).stdout.strip()
    out = dict(after)
    out["measured"] = {"date": time.strftime("%Y-%m-%d"), "machine": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count(), "rounds": a.rounds, "command": "python3 bench/train_before_after.py " + " ".join(sys.argv[1:])}
    out["before"] = {"build": a.before, "version": version(a.before), "note": a.note,
                     "cases": {k: {f: c.get(f) for f in ("steps_per_s", "seconds_per_step", "network_gflops", "fraction_of_fp32_peak",
                                                          "fraction_of_bf16_peak", "final_loss")}
                               for k, c in before["cases"].items()}}
    out["after_over_before"] = {k: round(c["steps_per_s"] / before["cases"][k]["steps_per_s"], 3)
                                for k, c in after["cases"].items() if k in before["cases"] and c.get("steps_per_s")}
    pathlib.Path(a.out).write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    print(json.dumps({"after_over_before": out["after_over_before"],
                      "fraction_of_fp32_peak": {k: c.get("fraction_of_fp32_peak") for k, c in after["cases"].items()}}, indent=1))


if __name__ == "__main__":
    main()
