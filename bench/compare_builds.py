#!/usr/bin/env python3
"""Both supported builds side by side, one after the other on this machine (issue 28): Debian's
LibTorch (build/) and PyPI's LibTorch 2.x (build-torch2/, scripts/setup_torch.sh). Runs each build's
own `vmdm bench train` and `vmdm bench sample` with the same settings (no PyTorch reference) and
writes one JSON file with both results and the ratios 2.x / Debian:

    python3 bench/compare_builds.py [--builds build build-torch2] [--out docs/bench/builds.json]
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


def bench(build, args):
    """The bench's JSON, or {"refused": message} where the build refuses the case (bf16 on a CPU
    without native bf16)."""
    exe = ROOT / build / "bin" / "vmdm"
    env = dict(os.environ, VMDM_SERVER="off")
    p = subprocess.run([str(exe), "bench", *args, "--json", "--no-reference"], capture_output=True, text=True, env=env)
    if p.returncode != 0 and "--precision" in p.stderr:
        return {"refused": p.stderr.strip().splitlines()[-1]}
    if p.returncode != 0:
        sys.exit(f"compare_builds: {exe} bench {' '.join(args)} failed:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout)


def ratios(debian, torch2):
    """torch2 / Debian for every case both measured: steps/s (training) or samples/s (sampling)."""
    out = {}
    for key, d in debian.get("cases", {}).items():
        t = torch2.get("cases", {}).get(key)
        for rate in ("steps_per_s", "samples_per_s"):
            if isinstance(d, dict) and isinstance(t, dict) and d.get(rate) and t.get(rate):
                out[key] = round(t[rate] / d[rate], 3)
    return out


def version(build):
    return subprocess.run([str(ROOT / build / "bin" / "vmdm"), "--version"], capture_output=True, text=True).stdout.strip()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--builds", nargs=2, default=["build", "build-torch2"], metavar=("DEBIAN", "TORCH2"))
    ap.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    ap.add_argument("--steps", type=int, default=4, help="timed training steps per configuration")
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "builds.json"))
    a = ap.parse_args()
    for b in a.builds:
        if not (ROOT / b / "bin" / "vmdm").exists():
            ap.error(f"{b}/bin/vmdm not found: build it first (README, \"CUDA\")")
    train_args = ["train", "--presets", *a.presets, "--steps", str(a.steps), "--precisions"]
    sample_args = ["sample", "--presets", *a.presets, "--batches", "1", "64", "--samplers", "ddim50", "--large-batch", "0",
                   "--no-threads", "--model", "", "--precisions"]
    out = {"date": time.strftime("%Y-%m-%d"), "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
           "command": "python3 bench/compare_builds.py " + " ".join(sys.argv[1:]), "builds": {}}
    for b in a.builds:
        t0 = time.time()
        out["builds"][b] = {"version": version(b)}
        for what, args in (("train", train_args), ("sample", sample_args)):
            for precision in ("fp32", "bf16"):
                out["builds"][b][f"{what}_{precision}"] = bench(b, [*args, precision])
        print(f"{b}: {time.time() - t0:.0f} s", file=sys.stderr)
    debian, torch2 = (out["builds"][b] for b in a.builds)
    out["torch2_over_debian"] = {k: ratios(debian[k], torch2[k]) for k in debian if k != "version"}
    json.dump(out, open(a.out, "w"), indent=1)
    print(json.dumps(out["torch2_over_debian"], indent=1))


if __name__ == "__main__":
    main()
