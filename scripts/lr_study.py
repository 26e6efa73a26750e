#!/usr/bin/python3
"""Issue 24's learning-rate study: the `cpu` preset trained from scratch at several peak learning rates
(linear warm-up over 500 steps, then constant), scored at each 1,000-step checkpoint, against the
size study's `cpu` cell (lr 1e-4, no warm-up), and the run kept at the best rate continued with a
warm-up / stable / decay schedule. Resumable: every segment, probe and evaluation already on disk is
kept.

    /usr/bin/python3 scripts/lr_study.py --data all.npz --evaluator eval_all.pt --out .cache/lr \\
        --phase train --cell lr1e-3 --core 0          # one cell on one core (two cells side by side)
    /usr/bin/python3 scripts/lr_study.py ... --phase eval --cell lr1e-3 --steps 1000 2000 3000 [--seeds 0 1 2]
    /usr/bin/python3 scripts/lr_study.py ... --phase probe --baseline .cache/size/ck_cpu .cache/long/wsd
    /usr/bin/python3 scripts/lr_study.py ... --phase report --json docs/results/lr_study.json --plot docs/img/lr_study.png

Training: rpmjr / x0, contact channels, bf16 products, batch 64, EMA 0.9995, seed 0 (the size study's
flags), `--warmup 500 --lr LR`; segments of 1,000 steps, each checkpoint copied to OUT/ck_CELL/step_N.pt.
The `long` cell continues `lr1e-3` from its 3,000-step checkpoint to 14,000 steps, the lr held at 1e-3
to step 10,000 and then linearly down to 1e-5 (`--lr-decay-from 10000 --lr-final 1e-5`), with a
second average, `--ema-also 0.999`. Evaluation: the size study's (`vmdm eval --foot-lock --smooth
0.75 --precision bf16 --guidance 1`, 500 samples). The held-out probe (TrainConfig::heldout_every)
is logged by the runs themselves; for the baseline's checkpoints, made before it existed, `probe`
resumes a copy for one step at lr 1e-12 with `--heldout-every 1` and keeps that line.
"""
import argparse
import json
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from size_study import EVAL_FLAGS, TRAIN_FLAGS, VMDM, pinned, read_jsonl  # the size study's protocol, kept equal

# The size study's training flags, each cell giving its own lr.
_LR = TRAIN_FLAGS.index("--lr")
BASE_FLAGS = ["--preset", "cpu", *TRAIN_FLAGS[:_LR], *TRAIN_FLAGS[_LR + 2:]]
CELLS = {  # name: (flags, the steps its training segments end at)
    "lr3e-4": (["--lr", "3e-4", "--warmup", "500"], [1000, 2000, 3000]),
    "lr1e-3": (["--lr", "1e-3", "--warmup", "500"], [1000, 2000, 3000]),
    "lr2e-3": (["--lr", "2e-3", "--warmup", "500"], [1000, 2000, 3000]),
    # A segment's --steps is where the decay ends, so the decay phase (10,000 -> 14,000) is one segment;
    # its 12,000-step checkpoint is copied as it passes (KEEP).
    "long": (["--lr", "1e-3", "--warmup", "500", "--lr-final", "1e-5", "--lr-decay-from", "10000", "--ema-also", "0.999"],
             [4000, 6000, 8000, 10000, 14000]),
}
KEEP = {"long": [12000]}


def train(args):
    out = pathlib.Path(args.out)
    flags, ends = CELLS[args.cell]
    run, ck = out / f"run_{args.cell}", out / f"ck_{args.cell}"
    ck.mkdir(parents=True, exist_ok=True)
    if args.cell == "long" and not run.exists():
        if not (out / "ck_lr1e-3" / "step_3000.pt").exists():
            sys.exit("the long cell continues lr1e-3 from step 3,000: train that cell first")
        shutil.copytree(out / "run_lr1e-3", run)
    for step in ends:
        if (ck / f"step_{step}.pt").exists():
            continue
        cmd, env = pinned([VMDM, "train", "--data", args.data, "--out", run, *BASE_FLAGS, *flags, "--steps", step,
                           "--checkpoint-every", "1000", *(["--resume"] if (run / "checkpoint.pt").exists() else [])],
                          args)
        print("$", " ".join(cmd), file=sys.stderr, flush=True)
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)
        for keep in KEEP.get(args.cell, []):
            # checkpoint.pt holds step `keep` from the moment step keep + 1 is logged until step keep + 1000
            while proc.poll() is None and not any(r["step"] > keep for r in read_jsonl(run / "log.jsonl")[-3:]):
                time.sleep(1)
            if proc.poll() is None:
                shutil.copy(run / "checkpoint.pt", ck / f"step_{keep}.pt")
        if proc.wait() != 0:
            sys.exit(f"vmdm train failed (cell {args.cell}, segment to {step})")
        shutil.copy(run / "checkpoint.pt", ck / f"step_{step}.pt")


def evaluate(args):
    out = pathlib.Path(args.out)
    for step in args.steps:
        for seed in args.seeds:
            path = out / "eval" / f"{args.cell}_step{step}_s{seed}.json"
            if path.exists():
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            model = out / f"ck_{args.cell}" / f"step_{step}.pt"
            cmd, env = pinned([VMDM, "eval", "--model", model, "--evaluator", args.evaluator, "--data", args.data, "--num", "500",
                               "--seed", seed, *EVAL_FLAGS, "--json", path], args)
            print("$", " ".join(cmd), file=sys.stderr, flush=True)
            subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)


def probe(args):
    """The held-out probe of checkpoints written before the trainer had it (OUT/probe/baseline_stepN.json)."""
    out = pathlib.Path(args.out) / "probe"
    out.mkdir(parents=True, exist_ok=True)
    for folder in args.baseline:
        for ckpt in sorted(pathlib.Path(folder).glob("step_*.pt")):
            step = int(ckpt.stem.split("_")[1])
            path = out / f"baseline_step{step}.json"
            if path.exists():
                continue
            with tempfile.TemporaryDirectory() as tmp:
                shutil.copy(ckpt, pathlib.Path(tmp) / "checkpoint.pt")
                cmd, env = pinned([VMDM, "train", "--data", args.data, "--out", tmp, *BASE_FLAGS, "--lr", "1e-12",
                                   "--steps", step + 1, "--checkpoint-every", "0", "--heldout-every", "1", "--resume"],
                                  args)
                subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                line = (pathlib.Path(tmp) / "log.jsonl").read_text().splitlines()[-1]
            path.write_text(line + "\n")


def metrics(report):
    m, heads = report["model"], report["model"]["accuracy_by_head"]
    return {"fid": m["fid"], "recall": m["recall"], "diversity": m["diversity"], "acceleration": m["acceleration"],
            "foot_skating": m["foot_skating"], "content_acc": heads.get("content"), "style_acc": heads.get("style"),
            "floor_fid": report["real"]["fid"]}


def report(args):
    out = pathlib.Path(args.out)
    result = {"train_flags": BASE_FLAGS, "eval_flags": EVAL_FLAGS, "num": 500, "cells": {}}
    # cell name -> (eval folder, name in it, run logs that hold its held-out probe)
    sources = {"lr1e-4 (size study)": (pathlib.Path(args.baseline_eval), "cpu", []),
               **{c: (out / "eval", c, [out / f"run_{c}" / "log.jsonl"]) for c in CELLS}}
    for cell, (folder, name, logs) in sources.items():
        evals = {}
        for path in sorted(folder.glob(f"{name}_step*_s*.json")):
            step, seed = path.stem[len(name) + 5:].split("_s")
            evals.setdefault(int(step), {})[int(seed)] = metrics(json.loads(path.read_text()))
        probes = {r["step"]: r for log in logs for r in read_jsonl(log) if "heldout_total" in r}
        if cell.startswith("lr1e-4"):
            probes = {int(p.stem.split("step")[1]): json.loads(p.read_text()) for p in (out / "probe").glob("baseline_step*.json")}
        if not evals and not probes:
            continue
        rows = []
        for step in sorted(set(evals) | set(probes)):
            row = {"step": step}
            if step in probes:
                row.update(heldout_total=probes[step]["heldout_total"], fit_total=probes[step]["fit_total"])
                if not cell.startswith("lr1e-4"):  # the baseline's probe line is a step at lr 1e-12
                    row["lr"] = probes[step]["lr"]
            seeds = evals.get(step, {})
            if seeds:
                row["seeds"] = sorted(seeds)
                row["fid_seed0"] = seeds[0]["fid"] if 0 in seeds else None
                for key in seeds[min(seeds)]:
                    values = [s[key] for s in seeds.values() if s[key] is not None]
                    row[key] = statistics.fmean(values) if values else None
                if len(seeds) > 1:
                    row["fid_sd"] = statistics.pstdev(s["fid"] for s in seeds.values())
            rows.append(row)
        result["cells"][cell] = {"flags": CELLS.get(cell, (["--lr", "1e-4"], None))[0], "rows": rows}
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
    fig, (loss_ax, fid_ax) = plt.subplots(1, 2, figsize=(11, 4))
    for i, (cell, entry) in enumerate(result["cells"].items()):
        rows = entry["rows"]
        probed = [r for r in rows if "heldout_total" in r]
        if probed:
            loss_ax.plot([r["step"] for r in probed], [r["heldout_total"] for r in probed], "o-", color=f"C{i}", ms=3,
                         label=f"{cell}, test windows")
            loss_ax.plot([r["step"] for r in probed], [r["fit_total"] for r in probed], "o:", color=f"C{i}", ms=2,
                         label=f"{cell}, training windows")
        scored = [r for r in rows if r.get("fid_seed0") is not None]
        if scored:
            fid_ax.plot([r["step"] for r in scored], [r["fid_seed0"] for r in scored], "o-", color=f"C{i}", ms=3, label=cell)
    floor = next((r["floor_fid"] for e in result["cells"].values() for r in e["rows"] if "floor_fid" in r), None)
    if floor:
        fid_ax.axhline(floor, color="gray", ls=":", label="real-vs-real floor")
    loss_ax.set_yscale("log")
    loss_ax.set_ylabel("loss of the sampled weights, no dropout")
    fid_ax.set_ylabel("FID (500 samples, seed 0)")
    for ax in (loss_ax, fid_ax):
        ax.set_xlabel("training steps (batch 64)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("cpu preset from scratch: peak learning rate (warm-up 500 steps) against the lr 1e-4 baseline")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    p.add_argument("--data", required=True)
    p.add_argument("--evaluator", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--phase", choices=["train", "eval", "probe", "report"], required=True)
    p.add_argument("--cell", choices=list(CELLS))
    p.add_argument("--steps", type=int, nargs="*", default=[])
    p.add_argument("--seeds", type=int, nargs="*", default=[0])
    p.add_argument("--baseline", nargs="*", default=[], help="probe: folders of the baseline's step_N.pt checkpoints")
    p.add_argument("--baseline-eval", default=".cache/size/eval", help="report: the size study's evaluations")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--core", type=int, help="pin to this core (taskset)")
    p.add_argument("--json")
    p.add_argument("--plot")
    args = p.parse_args()
    if args.phase in ("train", "eval") and not args.cell:
        p.error(f"--phase {args.phase} needs --cell")
    {"train": train, "eval": evaluate, "probe": probe, "report": report}[args.phase](args)


if __name__ == "__main__":
    main()
