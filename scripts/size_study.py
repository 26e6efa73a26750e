#!/usr/bin/python3
"""Issue 24's compute-matched size comparison: each network size trains from scratch for the same
wall-clock budget on one core, and every kept checkpoint is scored, so FID can be read against
steps and against wall time. Resumable: training goes on from the last finished segment (a
resume is exact) and every evaluation already written is read back.

    /usr/bin/python3 scripts/size_study.py --data .cache/data/all.npz --evaluator .cache/eval_all.pt \\
        --out .cache/size --budget-min 40 [--sizes cpu mid paper cpu_mirror] [--phase train|eval|report|all] \\
        [--core 0] [--json docs/results/size_study.json] [--plot docs/img/size_fid.png]

Training: rpmjr / x0, contact channels, bf16 products (fp32 master weights), batch 64, lr 1e-4
constant (the total step count is not known in advance under a time budget), EMA 0.9995, seed 0.
Segments of --segment-steps[size] steps; a size stops when its next segment would pass the budget.
Wall time is the time of the `vmdm train` processes, start-up included.

Evaluation: `vmdm eval --foot-lock --smooth 0.75 --precision bf16` (EMA weights, locked on the
detected contacts, as users get them), --num motions, seed 0 for every checkpoint and the further
--final-seeds for the last one of each size.
"""
import argparse
import json
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
VMDM = os.environ.get("VMDM_CLI", str(ROOT / "build" / "bin" / "vmdm"))
SIZES = {
    "cpu": ["--preset", "cpu"],  # 256 / 4 layers / 512
    "mid": ["--preset", "cpu", "--latent", "384", "--layers", "6", "--ffn", "768"],
    "paper": ["--preset", "paper"],  # 512 / 8 layers / 1024
    # Not a size: mirroring trained from the start, at the same budget (the fine-tunes could not say).
    "cpu_mirror": ["--preset", "cpu", "--mirror"],
}
SEGMENT_STEPS = {"cpu": 1000, "mid": 500, "paper": 250, "cpu_mirror": 1000}
TRAIN_FLAGS = ["--rep", "rpmjr", "--objective", "x0", "--contact-channels", "--precision", "bf16", "--batch", "64",
               "--lr", "1e-4", "--ema", "0.9995", "--seed", "0", "--no-progress", "--no-plot"]
EVAL_FLAGS = ["--foot-lock", "--smooth", "0.75", "--precision", "bf16", "--guidance", "1", "--no-progress"]


def pinned(cmd, args):
    """The command on one core and one thread, so that two sizes can train side by side fairly."""
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    if args.core is not None:
        cmd = ["taskset", "-c", str(args.core), *cmd]
    return [str(c) for c in cmd], env


def read_jsonl(path):
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip().startswith("{")]


def train(args, size):
    out = pathlib.Path(args.out)
    run, kept, progress = out / f"run_{size}", out / f"ck_{size}", out / f"progress_{size}.jsonl"
    kept.mkdir(parents=True, exist_ok=True)
    rows = read_jsonl(progress)
    if progress.exists() and progress.read_text().rstrip().endswith("done"):
        return
    seg = SEGMENT_STEPS[size]
    step = rows[-1]["step"] if rows else 0
    used = rows[-1]["wall_s"] if rows else 0.0
    last = rows[-1]["segment_s"] if rows else 0.0
    budget = args.budget_min * 60
    # The last segment's time predicts the next one's. A segment cut short is run again from its
    # start (the checkpoint is at its first step), and only the finished run's time counts.
    while not (rows and used + last > budget * 1.03):
        cmd, env = pinned([VMDM, "train", "--data", args.data, "--out", run, *SIZES[size], *TRAIN_FLAGS,
                           "--steps", step + seg, "--checkpoint-every", seg] + (["--resume"] if step else []), args)
        print("$", " ".join(cmd), file=sys.stderr, flush=True)
        t0 = time.monotonic()
        with open(out / f"{size}.log", "a") as log:
            subprocess.run(cmd, env=env, check=True, stdout=log, stderr=subprocess.STDOUT)
        last = time.monotonic() - t0
        used += last
        step += seg
        shutil.copy(run / "checkpoint.pt", kept / f"step_{step}.pt")
        row = {"name": size, "step": step, "wall_s": used, "segment_s": last, "date": time.strftime("%T")}
        rows.append(row)
        with open(progress, "a") as f:
            f.write(json.dumps(row) + "\n")
    with open(progress, "a") as f:
        f.write("done\n")


def evaluate_one(args, size, step, seed):
    out = pathlib.Path(args.out) / "eval" / f"{size}_step{step}_s{seed}.json"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        ckpt = pathlib.Path(args.out) / f"ck_{size}" / f"step_{step}.pt"
        cmd, env = pinned([VMDM, "eval", "--model", ckpt, "--evaluator", args.evaluator, "--data", args.data,
                           "--num", args.num, "--seed", seed, *EVAL_FLAGS, "--json", out], args)
        print("$", " ".join(cmd), file=sys.stderr, flush=True)
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)


def evaluate(args, size):
    rows = read_jsonl(pathlib.Path(args.out) / f"progress_{size}.jsonl")
    for row in rows:
        evaluate_one(args, size, row["step"], 0)
    if rows:
        for seed in args.final_seeds:
            evaluate_one(args, size, rows[-1]["step"], seed)


def metrics(report):
    m, heads = report["model"], report["model"]["accuracy_by_head"]
    return {"fid": m["fid"], "content_acc": heads.get("content"), "style_acc": heads.get("style"),
            "diversity": m["diversity"], "recall": m["recall"], "foot_skating": m["foot_skating"],
            "acceleration": m["acceleration"], "floor_fid": report["real"]["fid"],
            "sample_s_per_motion": report["timings"]["seconds_per_motion"]}


def parameters(args, size, step):
    ckpt = pathlib.Path(args.out) / f"ck_{size}" / f"step_{step}.pt"
    text = subprocess.run([VMDM, "info", str(ckpt)], check=True, capture_output=True, text=True).stdout
    return int(text.split(" parameters")[0].split(",")[-1].strip())


def report(args):
    out = pathlib.Path(args.out)
    result = {"budget_min": args.budget_min, "train_flags": TRAIN_FLAGS, "eval_flags": EVAL_FLAGS, "num": args.num,
              "sizes": {}}
    for size in args.sizes:
        rows = read_jsonl(out / f"progress_{size}.jsonl")
        if not rows:
            continue
        curve = []
        for row in rows:
            path = out / "eval" / f"{size}_step{row['step']}_s0.json"
            if path.exists():
                curve.append({**row, **metrics(json.loads(path.read_text()))})
        final = [metrics(json.loads(p.read_text())) for seed in [0, *args.final_seeds]
                 if (p := out / "eval" / f"{size}_step{rows[-1]['step']}_s{seed}.json").exists()]
        summary = {key: statistics.mean(r[key] for r in final) for key in final[0]} if final else {}
        if len(final) > 1:
            summary["fid_sd"] = statistics.stdev(r["fid"] for r in final)
        summary["seeds"] = len(final)
        result["sizes"][size] = {"flags": SIZES[size], "parameters": parameters(args, size, rows[-1]["step"]),
                                 "steps": rows[-1]["step"], "wall_s": rows[-1]["wall_s"],
                                 "steps_per_s": rows[-1]["step"] / rows[-1]["wall_s"], "curve": curve,
                                 "final": summary}
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        pathlib.Path(args.json).write_text(text + "\n")
    if args.plot:
        plot(result, args.plot)


def plot(result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    fig, (by_step, by_time) = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for size, entry in result["sizes"].items():
        curve = entry["curve"]
        label = f"{size} ({entry['parameters'] / 1e6:.1f} M)"
        style = "o--" if "mirror" in size else "o-"
        by_step.plot([c["step"] for c in curve], [c["fid"] for c in curve], style, label=label)
        by_time.plot([c["wall_s"] / 60 for c in curve], [c["fid"] for c in curve], style, label=label)
    floor = next((c["floor_fid"] for e in result["sizes"].values() for c in e["curve"]), None)
    for ax in (by_step, by_time):
        if floor:
            ax.axhline(floor, color="gray", ls=":", label="real-vs-real floor")
        ax.set_yscale("log")
        ax.set_yticks([2, 3, 5, 10, 15, 20, 30, 40])
        ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.grid(alpha=0.3)
    by_step.set_xlabel("training steps (batch 64)")
    by_time.set_xlabel("wall time, minutes (1 core, bf16)")
    by_step.set_ylabel("FID (500 samples, seed 0)")
    by_time.legend()
    fig.suptitle(f"Compute-matched sizes: {result['budget_min']} min of one core each, from scratch")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    p.add_argument("--data", required=True)
    p.add_argument("--evaluator", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--budget-min", type=float, default=40)
    p.add_argument("--sizes", nargs="+", default=["cpu", "mid", "paper"], choices=list(SIZES))
    p.add_argument("--phase", choices=["train", "eval", "report", "all"], default="all")
    p.add_argument("--num", type=int, default=500)
    p.add_argument("--final-seeds", type=int, nargs="*", default=[1, 2])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--core", type=int, help="pin to this core (taskset)")
    p.add_argument("--json", help="write the result rows here")
    p.add_argument("--plot", help="draw FID against steps and against wall time here")
    args = p.parse_args()
    for size in args.sizes:
        if args.phase in ("train", "all"):
            train(args, size)
        if args.phase in ("eval", "all"):
            evaluate(args, size)
    if args.phase in ("report", "all"):
        report(args)


if __name__ == "__main__":
    main()
