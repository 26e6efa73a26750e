#!/usr/bin/python3
"""The issue-24 ablation: which of EMA, mirroring, contact channels, the root correction and the
per-model smoothing earn their place. Resumable: every training resumes from its checkpoint and
every evaluation already written is read back.

    /usr/bin/python3 scripts/quality_study.py --data .cache/data/all.npz --evaluator .cache/eval_all.pt \\
        --out .cache/quality --steps 1500 [--num 250] [--seeds 0] [--threads 1] [--table docs/results/quality.md]

Training cells (all rpmjr / x0, the `cpu` preset, fp32, the same seed, so they differ only in the
switch): `ema` (EMA on; its optimizer weights, exported with --train-weights, are the "no EMA"
row: the optimizer's path does not depend on the average), `mirror` (+ --mirror), `contacts`
(+ --mirror --contact-channels). Sampling rows on the best-trained cell: the root correction off,
and the Gaussian filter at sigma 0 and 1. Every evaluation is `vmdm eval --foot-lock` (what
sampling gives) through scripts/evaluate_model.py, whose summary.json holds the targets.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
VMDM = os.environ.get("VMDM_CLI", str(ROOT / "build" / "bin" / "vmdm"))
CELLS = {
    "ema": [],
    "mirror": ["--mirror"],
    "contacts": ["--mirror", "--contact-channels"],
}
COLUMNS = [("fid", "FID", 2), ("recall", "recall", 2), ("diversity", "diversity", 2), ("smoothness", "smoothness", 3),
           ("acceleration", "accel. m/s²", 2), ("foot_skating", "skating m/s", 3)]


def sh(cmd, env=None):
    print("$", " ".join(map(str, cmd)), file=sys.stderr, flush=True)
    subprocess.run(list(map(str, cmd)), check=True, env=env)


def train(args, name, extra, env):
    run = pathlib.Path(args.out) / "runs" / name
    log = run / "log.jsonl"
    done = 0
    if log.exists():
        lines = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
        done = lines[-1]["step"] if lines else 0
    if done < args.steps or not (run / "checkpoint.pt").exists():
        sh([VMDM, "train", "--data", args.data, "--out", run, "--rep", "rpmjr", "--objective", "x0", "--preset", "cpu",
            "--steps", args.steps, "--lr", "1e-4", "--lr-final", "1e-5", "--checkpoint-every", 250, "--seed", 0,
            "--no-progress", "--resume", *extra], env)
    return run / "checkpoint.pt"


def export(ckpt, out, *flags):
    if not out.exists():
        sh([VMDM, "export", "--model", ckpt, "--out", out, *flags])
    return out


def evaluate(args, model, name, env, *flags):
    out = pathlib.Path(args.out) / "eval" / name
    summary = out / "summary.json"
    if not summary.exists():
        sh([sys.executable, ROOT / "scripts" / "evaluate_model.py", "--model", model, "--evaluator", args.evaluator,
            "--data", args.data, "--out", out, "--guidance", "1", "--seeds", *args.seeds, "--num", args.num,
            "--foot-lock", *flags], env)
    s = json.loads(summary.read_text())["scales"]["1"]
    return s


def row_text(name, what, s):
    m = s["model"]
    cells = []
    for key, _, digits in COLUMNS:
        mean, std = m[key]
        cells.append("-" if mean is None else (f"{mean:.{digits}f} ± {std:.{digits}f}" if std else f"{mean:.{digits}f}"))
    acc = s["accuracy_by_head"]
    for h in ("content", "style"):
        mean = acc.get(h, (None, None))[0]
        cells.append("-" if mean is None else f"{mean:.2f}")
    walk = s["by_label"].get("walk")
    drift = walk["model"]["stance_drift"][0] if walk else None
    cells.append("-" if drift is None else f"{drift:.3f}")
    met = sum(t["met"] for t in s["targets"])
    return f"| {name} | {what} | " + " | ".join(cells) + f" | {met}/{len(s['targets'])} |"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--evaluator", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--num", type=int, default=250)
    ap.add_argument("--seeds", nargs="+", default=["0"])
    ap.add_argument("--threads", type=int, default=0, help="VMDM_NUM_THREADS for each process (0: the default)")
    ap.add_argument("--cells", nargs="+", default=list(CELLS), choices=list(CELLS))
    ap.add_argument("--table", help="write the Markdown table here")
    ap.add_argument("--model", help="only the sampling switches (root correction, filter sigma) of this trained model")
    args = ap.parse_args()
    env = dict(os.environ, VMDM_SERVER="off")
    if args.threads:
        env["VMDM_NUM_THREADS"] = str(args.threads)
    models = pathlib.Path(args.out) / "models"
    models.mkdir(parents=True, exist_ok=True)

    rows, results = [], {}
    if args.model:  # the sampling switches alone, on a model already trained
        tag = pathlib.Path(args.model).stem
        for name, flags, what in ((f"{tag}_legs", ["--no-root-follow"], "legs locked alone (before this issue)"),
                                  (f"{tag}_root", [], "root follows the feet, then the legs"),
                                  (f"{tag}_sigma0_legs", ["--smooth", "0", "--no-root-follow"], "no filter, legs alone"),
                                  (f"{tag}_sigma0", ["--smooth", "0"], "no filter, root follows the feet")):
            rows.append((what, f"`{tag}`, {' '.join(flags) or 'as sampling gives'}", evaluate(args, args.model, name, env, *flags)))
        return write_table(args, rows)
    for name in args.cells:
        ckpt = train(args, name, CELLS[name], env)
        if name == "ema":
            raw = export(ckpt, models / "ema_off.pt", "--train-weights")
            results["no EMA"] = evaluate(args, raw, "ema_off", env)
            rows.append(("no EMA", "optimizer weights of the `ema` run", results["no EMA"]))
        model = export(ckpt, models / f"{name}.pt")
        label = {"ema": "EMA 0.9995", "mirror": "EMA + mirror", "contacts": "EMA + mirror + contact channels"}[name]
        results[label] = evaluate(args, model, name, env)
        rows.append((label, f"`{name}` run", results[label]))
    # sampling switches on the last trained cell
    last = args.cells[-1]
    model = models / f"{last}.pt"
    for tag, flags, what in (("no_root_follow", ["--no-root-follow"], "legs locked alone"),
                             ("sigma0", ["--smooth", "0"], "no Gaussian filter"),
                             ("sigma1", ["--smooth", "1"], "Gaussian filter sigma 1")):
        s = evaluate(args, model, f"{last}_{tag}", env, *flags)
        rows.append((f"{last}: {what}", f"sampling switch on `{last}`", s))

    return write_table(args, rows)


def write_table(args, rows):
    head = "| row | what | " + " | ".join(c[1] for c in COLUMNS) + " | acc. content | acc. style | walk stance drift | targets met |"
    lines = [head, "|---" * (len(COLUMNS) + 6) + "|"]
    first = rows[0][2]
    real = first["real"]
    walk = first["by_label"].get("walk")
    real_cells = ["-" if real[k][0] is None else f"{real[k][0]:.{d}f}" for k, _, d in COLUMNS]
    real_cells += [f"{(first['real_accuracy_by_head'].get(h) or (0.0,))[0]:.2f}" for h in ("content", "style")]
    real_cells.append(f"{walk['real']['stance_drift'][0]:.3f}" if walk and walk["real"]["stance_drift"][0] is not None else "-")
    lines.append("| real floor | training windows vs test split | " + " | ".join(real_cells) + " |  |")
    lines += [row_text(*r) for r in rows]
    text = "\n".join(lines)
    print(text)
    if args.table:
        pathlib.Path(args.table).write_text(text + "\n")


if __name__ == "__main__":
    main()
