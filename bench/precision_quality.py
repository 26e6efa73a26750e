#!/usr/bin/python3
"""Does bf16 cost quality? Two checks behind bench/README.md's precision section:

1. FID (and the other metrics) of one model sampled in fp32 and in bf16: `vmdm eval`, 500 samples
   x seeds 0-2, DDIM 50, the evaluator of docs/results.md (trained here if not cached).
2. Two trainings that differ only in --precision (default: the default model's recipe, cpu preset,
   2,000 steps): their loss curves, drawn on one plot.

Scratch (prepared data, evaluator, runs) goes to .cache/precision; results to docs/bench/precision.json
and docs/img/loss_fp32_vs_bf16.png. Resumable: finished steps are skipped.

    /usr/bin/python3 bench/precision_quality.py [--model models/default.pt] [--steps 2000]
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VMDM = os.path.join(ROOT, "build", "bin", "vmdm")
SHARED = os.environ.get("VMDM_SHARED", os.path.join(ROOT, "..", "shared"))


def run(args, log, env=None):
    print("$", " ".join(args), flush=True)
    with open(log, "a") as f:
        subprocess.run(args, check=True, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})})


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "default.pt"))
    ap.add_argument("--steps", type=int, default=2000, help="training steps of each of the two runs")
    ap.add_argument("--num", type=int, default=500, help="generated motions per eval seed")
    ap.add_argument("--cache", default=os.path.join(ROOT, ".cache", "precision"))
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "bench", "precision.json"))
    ap.add_argument("--plot", default=os.path.join(ROOT, "docs", "img", "loss_fp32_vs_bf16.png"))
    args = ap.parse_args(argv)
    os.makedirs(args.cache, exist_ok=True)
    log = os.path.join(args.cache, "log.txt")
    data = os.path.join(args.cache, "bn1.npz")
    if not os.path.exists(data):
        run([VMDM, "prepare", "--source", "bandai-namco", "--input", os.path.join(SHARED, "data", "bandai-namco", "dataset-1"),
             "--out", data], log)
    evaluator = os.path.join(args.cache, "evaluator.pt")
    if not os.path.exists(evaluator):
        run([VMDM, "train-evaluator", "--data", data, "--out", evaluator, "--steps", "1500"], log)

    # The two trainings run side by side, one core each.
    recipe = ["--data", data, "--rep", "rpmjr", "--objective", "x0", "--preset", "cpu", "--steps", str(args.steps),
              "--checkpoint-every", "250", "--no-progress"]
    procs, t0 = {}, time.time()
    for precision in ("fp32", "bf16"):
        run_dir = os.path.join(args.cache, f"train_{precision}")
        done = os.path.join(run_dir, "done")
        if os.path.exists(done):
            continue
        resume = ["--resume"] if os.path.exists(os.path.join(run_dir, "checkpoint.pt")) else []
        cmd = [VMDM, "train", *recipe, "--out", run_dir, "--precision", precision, *resume]
        print("$", " ".join(cmd), flush=True)
        procs[precision] = (subprocess.Popen(cmd, stdout=open(os.path.join(args.cache, f"train_{precision}.txt"), "a"),
                                             stderr=subprocess.STDOUT, env={**os.environ, "VMDM_NUM_THREADS": "1"}), done)

    # Meanwhile nothing else: evaluation waits, so that the trainings' timings mean something.
    for precision, (p, done) in procs.items():
        if p.wait() != 0:
            sys.exit(f"training ({precision}) failed: see {args.cache}/train_{precision}.txt")
        open(done, "w").write(f"{time.time() - t0:.0f} s\n")

    report = {"model": os.path.relpath(args.model, ROOT), "num": args.num, "eval": {}, "training": {}}
    for precision in ("fp32", "bf16"):
        rows = []
        for seed in range(3):
            out = os.path.join(args.cache, f"eval_{precision}_{seed}.json")
            if not os.path.exists(out):
                run([VMDM, "eval", "--model", args.model, "--evaluator", evaluator, "--data", data, "--num", str(args.num),
                     "--steps", "50", "--seed", str(seed), "--precision", precision, "--json", out, "--no-progress"], log)
            rows.append(json.load(open(out)))
        metrics = {}
        for key, value in rows[0]["model"].items():
            if isinstance(value, (int, float)):
                vals = [r["model"][key] for r in rows]
                metrics[key] = {"mean": statistics.mean(vals), "std": statistics.pstdev(vals)}
        report["eval"][precision] = metrics
    fid = {p: report["eval"][p]["fid"]["mean"] for p in ("fp32", "bf16")}
    report["fid_bf16_over_fp32"] = fid["bf16"] / fid["fp32"]

    curves = {}
    for precision in ("fp32", "bf16"):
        lines = [json.loads(l) for l in open(os.path.join(args.cache, f"train_{precision}", "log.jsonl"))]
        curves[precision] = lines
        last = lines[-100:]
        report["training"][precision] = {
            "steps": lines[-1]["step"], "seconds": lines[-1]["elapsed_s"],
            "steps_per_s": lines[-1]["step"] / lines[-1]["elapsed_s"],
            "final_total_loss_mean_last_100": statistics.mean(l["total"] for l in last),
            "final_total_loss_std_last_100": statistics.pstdev(l["total"] for l in last)}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    json.dump(report, open(args.out, "w"), indent=2)
    print(json.dumps(report, indent=2))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sys.path.insert(0, os.path.join(ROOT, "python", "vmdm"))
    from plots import running_mean  # plots.py imports nothing of the package (no _core needed)

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=100)
    for precision, color in (("fp32", "tab:blue"), ("bf16", "tab:orange")):
        steps = [l["step"] for l in curves[precision]]
        total = [l["total"] for l in curves[precision]]
        ax.plot(steps, total, color=color, alpha=0.2, lw=0.6)
        ax.plot(steps, running_mean(total, 50), color=color, lw=1.5,
                label=f"{precision} ({report['training'][precision]['steps_per_s']:.2f} steps/s, one core)")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("total loss (x0 + geometric)")
    ax.set_title("rpmjr / x0, cpu preset, batch 64: fp32 vs bf16 autocast")
    ax.legend()
    fig.tight_layout()
    os.makedirs(os.path.dirname(args.plot), exist_ok=True)
    fig.savefig(args.plot)
    print("wrote", args.out, "and", args.plot)


if __name__ == "__main__":
    main(sys.argv[1:])
