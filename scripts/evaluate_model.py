#!/usr/bin/python3
"""Scores one model at several classifier-free guidance scales, several sampling seeds each, and
checks it against the default-model targets (issue 24). Resumable: a report already written for a
(guidance, seed) pair is read back, not recomputed.

    /usr/bin/python3 scripts/evaluate_model.py --model models/default.pt --evaluator EVAL.pt \\
        --data all.npz --out .cache/eval_default [--guidance 1 1.5 2 3] [--seeds 0 1 2] [--num 500] \\
        [--foot-lock] [--no-root-follow] [--predicted-contacts] [--smooth SIGMA]

Writes OUT/g<scale>_s<seed>.json (the `vmdm eval --json` reports), OUT/summary.json (mean and std
over seeds per scale, the real floor, the targets and whether each is met) and prints a Markdown
table. Targets (issue 24), each against the real data in the same report: FID <= 2 x the
real-vs-real floor; content and style accuracy >= 0.80; foot skating <= 1.5 x real; stance drift of
walks <= 1.5 x real; smoothness and mean joint acceleration within 10% of real; pelvis speed p50 and
p90 within 15% of real for every travelling content label (real p50 >= 0.3 m/s, >= 5 windows each
side); diversity >= 90% of real; recall >= 0.8 x the floor's.
"""
import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
VMDM = pathlib.Path(os.environ.get("VMDM_CLI", ROOT / "build" / "bin" / "vmdm"))  # VMDM_CLI: a snapshot of the binaries
METRICS = ["fid", "kid", "precision", "recall", "diversity", "smoothness", "acceleration", "foot_skating", "skate_ratio",
           "contact_fraction", "low_foot_speed"]
TRAVELLING = 0.3  # m/s: the pelvis-speed targets are for labels whose real windows travel at least this fast (p50)
LABEL_METRICS = ["accuracy", "foot_skating", "stance_drift", "pelvis_speed_p50", "pelvis_speed_p90"]


def run_eval(args, guidance, seed, path):
    if path.exists():
        return json.loads(path.read_text())
    cmd = [str(VMDM), "eval", "--model", args.model, "--evaluator", args.evaluator, "--data", args.data,
           "--num", str(args.num), "--steps", str(args.steps), "--seed", str(seed), "--guidance", str(guidance),
           "--precision", args.precision, "--json", str(path), "--no-progress"] + (["--foot-lock"] if args.foot_lock else []) \
        + (["--no-root-follow"] if args.no_root_follow else []) + (["--predicted-contacts"] if args.predicted_contacts else []) \
        + (["--smooth", str(args.smooth)] if args.smooth is not None else [])
    print("$", " ".join(cmd), file=sys.stderr, flush=True)
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"vmdm eval failed (guidance {guidance}, seed {seed}):\n{p.stderr[-3000:]}")
    return json.loads(path.read_text())


def mean_std(values):
    values = [v for v in values if v is not None]
    if not values:
        return None, None
    return statistics.fmean(values), (statistics.pstdev(values) if len(values) > 1 else 0.0)


def summarise(reports):
    """Mean/std over seeds of the model column, and the real column (floor) of the first report."""
    out = {"model": {}, "real": {}, "accuracy_by_head": {}, "real_accuracy_by_head": {}}
    for m in METRICS:
        out["model"][m] = mean_std([r["model"].get(m) for r in reports])
        out["real"][m] = mean_std([r["real"].get(m) for r in reports])
    heads = reports[0]["real"].get("accuracy_by_head", {})
    for h in heads:
        out["accuracy_by_head"][h] = mean_std([r["model"]["accuracy_by_head"].get(h) for r in reports])
        out["real_accuracy_by_head"][h] = mean_std([r["real"]["accuracy_by_head"].get(h) for r in reports])
    # per content label: model mean over seeds, real (test split) from the first report
    out["by_label"] = {}
    if reports[0].get("by_label"):
        for row in reports[0]["by_label"]["labels"]:
            label = row["label"]
            rows = [next(x for x in r["by_label"]["labels"] if x["label"] == label) for r in reports]
            out["by_label"][label] = {
                "count": row["model"]["count"], "real_count": row["real"]["count"],
                "model": {m: mean_std([x["model"].get(m) for x in rows]) for m in LABEL_METRICS},
                "real": {m: (row["real"].get(m), 0.0) for m in LABEL_METRICS}}
    return out


def targets(s):
    """(name, value, bound, met) for each target of issue 24."""
    m, r = s["model"], s["real"]

    def within(value, ref, rel):
        return value is not None and ref is not None and abs(value - ref) <= rel * abs(ref)

    rows = [("FID <= 2 x floor", m["fid"][0], 2 * r["fid"][0], m["fid"][0] <= 2 * r["fid"][0])]
    for h in ("content", "style"):
        acc = s["accuracy_by_head"].get(h, (None, None))[0]
        if acc is not None:
            rows.append((f"accuracy {h} >= 0.80", acc, 0.80, acc >= 0.80))
    rows.append(("foot skating <= 1.5 x real", m["foot_skating"][0], 1.5 * r["foot_skating"][0],
                 m["foot_skating"][0] <= 1.5 * r["foot_skating"][0]))
    walk = s["by_label"].get("walk")
    if walk and walk["model"]["stance_drift"][0] is not None and walk["real"]["stance_drift"][0] is not None:
        md, rd = walk["model"]["stance_drift"][0], walk["real"]["stance_drift"][0]
        rows.append(("stance drift of walks <= 1.5 x real", md, 1.5 * rd, md <= 1.5 * rd))
    rows.append(("smoothness within 10% of real", m["smoothness"][0], r["smoothness"][0],
                 within(m["smoothness"][0], r["smoothness"][0], 0.10)))
    if m["acceleration"][0] is not None:
        rows.append(("joint acceleration within 10% of real", m["acceleration"][0], r["acceleration"][0],
                     within(m["acceleration"][0], r["acceleration"][0], 0.10)))
    for label, row in s["by_label"].items():
        # travelling labels only (real p50 >= 0.3 m/s) with 5 or more windows on both sides: 15% of a
        # waving body's 0.02 m/s sway is noise, not speed
        real_p50 = row["real"]["pelvis_speed_p50"][0]
        if real_p50 is None or real_p50 < TRAVELLING or row["count"] < 5 or row["real_count"] < 5:
            continue
        for q in ("p50", "p90"):
            mv, rv = row["model"][f"pelvis_speed_{q}"][0], row["real"][f"pelvis_speed_{q}"][0]
            if mv is not None and rv is not None:
                rows.append((f"pelvis speed {q} of {label} within 15% of real", mv, rv, within(mv, rv, 0.15)))
    rows.append(("diversity >= 0.9 x real", m["diversity"][0], 0.9 * r["diversity"][0],
                 m["diversity"][0] >= 0.9 * r["diversity"][0]))
    rows.append(("recall >= 0.8 x floor", m["recall"][0], 0.8 * r["recall"][0], m["recall"][0] >= 0.8 * r["recall"][0]))
    return rows


def fmt(ms, digits=3):
    mean, std = ms
    if mean is None:
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if std else f"{mean:.{digits}f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--evaluator", required=True)
    ap.add_argument("--data", required=True, help="training-data .npz the evaluator was trained on")
    ap.add_argument("--out", required=True, help="folder for the reports")
    ap.add_argument("--guidance", type=float, nargs="+", default=[1.0, 1.5, 2.0, 3.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--num", type=int, default=500)
    ap.add_argument("--steps", type=int, default=50, help="DDIM steps")
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    ap.add_argument("--foot-lock", action="store_true",
                    help="score the motions as `vmdm sample` gives them (feet locked); default: as decoded")
    ap.add_argument("--no-root-follow", action="store_true", help="with --foot-lock: lock the legs alone")
    ap.add_argument("--predicted-contacts", action="store_true",
                    help="with --foot-lock and a model with contact channels: lock on the contacts it predicted")
    ap.add_argument("--smooth", type=float, default=None, help="Gaussian filter sigma (default: the model's own)")
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    summary = {"model": args.model, "evaluator": args.evaluator, "data": args.data, "num": args.num,
               "ddim_steps": args.steps, "seeds": args.seeds, "scales": {}}
    for g in args.guidance:
        reports = [run_eval(args, g, s, out / f"g{g:g}_s{s}.json") for s in args.seeds]
        s = summarise(reports)
        s["targets"] = [{"target": n, "value": v, "bound": b, "met": bool(ok)} for n, v, b, ok in targets(s)]
        summary["scales"][f"{g:g}"] = s
    (out / "summary.json").write_text(json.dumps(summary, indent=1))

    heads = list(next(iter(summary["scales"].values()))["accuracy_by_head"])
    cols = ["fid", "precision", "recall", "diversity", "smoothness", "acceleration", "foot_skating", "skate_ratio"]
    print("| guidance | " + " | ".join(cols + [f"acc. {h}" for h in heads]) + " | targets met |")
    print("|---" * (len(cols) + len(heads) + 2) + "|")
    first = next(iter(summary["scales"].values()))
    print("| real floor | " + " | ".join([fmt(first["real"][c]) for c in cols] +
                                        [fmt(first["real_accuracy_by_head"][h]) for h in heads]) + " | |")
    for g, s in summary["scales"].items():
        met = sum(t["met"] for t in s["targets"])
        print(f"| {g} | " + " | ".join([fmt(s["model"][c]) for c in cols] + [fmt(s["accuracy_by_head"][h]) for h in heads])
              + f" | {met}/{len(s['targets'])} |")
    for g, s in summary["scales"].items():
        if s["by_label"]:
            print(f"\nguidance {g}, per content label (model / real):")
            print("| label | n | " + " | ".join(LABEL_METRICS) + " |")
            print("|---" * (len(LABEL_METRICS) + 2) + "|")
            for label, row in s["by_label"].items():
                print(f"| {label} | {row['count']}/{row['real_count']} | " + " | ".join(
                    f"{fmt(row['model'][m], 2)} / {fmt(row['real'][m], 2)}" for m in LABEL_METRICS) + " |")
    for g, s in summary["scales"].items():
        print(f"\nguidance {g}:")
        for t in s["targets"]:
            print(f"  {'met ' if t['met'] else 'MISS'} {t['target']}: {t['value']:.4f} vs {t['bound']:.4f}")


if __name__ == "__main__":
    main()
