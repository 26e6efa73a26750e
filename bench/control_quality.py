#!/usr/bin/python3
"""Measures the control features (issue 12) on a model and real Bandai-Namco clips; prints JSON.

    /usr/bin/python3 bench/control_quality.py --model models/default.pt [--shared ../shared] [--out docs/bench/control.json]

* seams: velocity and acceleration jumps at window boundaries of long samples, against the 95th
  percentile of the same quantities at every frame inside real clips. Per frame t of a motion:
  velocity jump |p[t+1] - 2 p[t] + p[t-1]| and acceleration jump |p[t+2] - 3 p[t+1] + 3 p[t] - p[t-1]|
  (metres per frame^2 and ^3), averaged over the 24 joints; the frame t is the first generated
  frame of a window.
* long motion: 60 s samples with constant labels (walk, style normal); the mean root height of every
  2 s block against the first 2 s (drift). The same for a label schedule walk -> run -> walk ...
  every 8 s, where the height changes with the gait by design (reported, not a drift). Seams are
  measured over both.
* keyframes: real clips keyed every 30 frames (their poses); the error at the keys and the smoothness
  (eq. 16, alpha 100) of the frames between, against the real clip's.
* path: real clips' pelvis floor paths followed; root error on the floor, and foot skating
  (metrics.h) against the real clips'.
* partial body: the legs (pelvis and root path included) of real walk windows kept, the rest
  regenerated with an upper-body content label; the error of the kept joints against the source,
  and how often the evaluator (--evaluator, from `vmdm train-evaluator`) recognises the requested
  content in the canonicalised result, against chance (1 / number of content classes).
"""
import argparse
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "build" / "python"))
import vmdm  # noqa: E402
from vmdm import _core  # noqa: E402
from vmdm.seams import jump_p95, jumps  # noqa: E402  (the one seam measure)


def real_clips(shared, names):
    preset = "bandai-namco"
    root = shared / "data" / "bandai-namco" / "dataset-1" / "data"
    return [vmdm.retarget(root / n, preset) for n in names]


def resample(m, fps):
    """Nearest-frame resampling of a Motion to fps (the clips are 30 fps already in practice)."""
    if abs(m.fps - fps) < 1e-6:
        return m
    idx = np.round(np.arange(0, m.num_frames - 1, m.fps / fps)).astype(int)
    return vmdm.Motion(poses=m.poses[idx], trans=m.trans[idx], fps=fps, labels=m.labels)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "default.pt"))
    ap.add_argument("--shared", default=str(ROOT.parent / "shared"))
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--num", type=int, default=4, help="long samples (seeds 0..num-1)")
    ap.add_argument("--evaluator", help="evaluator for the partial-body recognition (skipped without one)")
    ap.add_argument("--out")
    args = ap.parse_args()
    shared = pathlib.Path(args.shared)
    model = vmdm.load_model(args.model)
    fps = model.meta["fps"]
    out = {"model": args.model, "ddim_steps": args.steps}

    names = sorted(p.name for p in (shared / "data" / "bandai-namco" / "dataset-1" / "data").glob("*walk*.bvh"))[:12]
    names += sorted(p.name for p in (shared / "data" / "bandai-namco" / "dataset-1" / "data").glob("*run*.bvh"))[:6]
    clips = [resample(c, fps) for c in real_clips(shared, names)]
    clips = [c for c in clips if c.num_frames >= 120]
    p95_v, p95_a = jump_p95(c.positions for c in clips)

    # --- long motion and seams ---
    content = model.labels.get("content", [])
    styles = model.labels.get("style", [])
    walk = "walk" if "walk" in content else content[0]
    run = "run" if "run" in content else content[-1]
    steady = {"content": walk, **({"style": "normal"} if "normal" in styles else {})}
    frames = int(60 * fps)
    schedules = {"steady": [(0, steady)],
                 "walk_run": [(f, {"content": walk if (f // int(8 * fps)) % 2 == 0 else run}) for f in range(0, frames, int(8 * fps))]}
    W, overlap = model.meta["window"], 16
    seam_v, seam_a, block = [], [], int(2 * fps)
    for name, schedule in schedules.items():
        t0 = time.time()
        long = model.generate_long(frames, schedule=schedule, num=args.num, steps=args.steps, seed=0, overlap=overlap)
        # the first generated frame of each window after the first (sample_controlled's seam_frames)
        seams = [s for s in range(W, frames, W - overlap) if s < frames - 3]
        drift = []
        for m in long:
            v, a = jumps(m.positions)
            seam_v += [v[s] for s in seams]
            seam_a += [a[s] for s in seams]
            h = m.trans[:, 1]
            first = h[:block].mean()
            drift.append(max(abs(h[b:b + block].mean() - first) for b in range(0, frames - block + 1, block)))
        out["long_motion" if name == "steady" else "long_motion_label_changes"] = {
            "seconds": 60, "samples": args.num, "wall_s": time.time() - t0,
            "max_block_height_drift_m": float(max(drift)), "mean_block_height_drift_m": float(np.mean(drift)),
            "labels": steady if name == "steady" else f"{walk}/{run} alternating every 8 s"}
    seam_v, seam_a = np.array(seam_v), np.array(seam_a)
    out["seams"] = {
        "real_p95_velocity_jump_m": p95_v, "real_p95_acceleration_jump_m": p95_a,
        "seams": int(seam_v.size),
        "velocity_jump_median_m": float(np.nanmedian(seam_v)), "velocity_jump_max_m": float(np.nanmax(seam_v)),
        "share_velocity_under_p95": float(np.mean(seam_v <= p95_v)),
        "acceleration_jump_median_m": float(np.nanmedian(seam_a)), "acceleration_jump_max_m": float(np.nanmax(seam_a)),
        "share_acceleration_under_p95": float(np.mean(seam_a <= p95_a)),
        "real_clips": len(clips),
    }

    # --- keyframes ---
    key_err, smooth_gen, smooth_real = [], [], []
    for i, c in enumerate(clips[:8]):
        F = min(c.num_frames, 150)
        keys = list(range(0, F, 30))
        g = model.inbetween(c.poses[keys], c.trans[keys], keys, frames=F, labels={"content": walk}, steps=args.steps, seed=i)[0]
        key_err.append(np.linalg.norm(g.positions[keys] - c.positions[keys], axis=-1).mean())
        smooth_gen.append(_core.smoothness(g.positions[None, :F].reshape(1, F, -1), 100.0))
        smooth_real.append(_core.smoothness(c.positions[None, :F].reshape(1, F, -1), 100.0))
    out["keyframes"] = {"clips": len(key_err), "key_every_frames": 30, "mean_key_error_m": float(np.mean(key_err)),
                        "max_key_error_m": float(np.max(key_err)), "smoothness": float(np.mean(smooth_gen)),
                        "smoothness_real": float(np.mean(smooth_real)),
                        "smoothness_ratio": float(np.mean(smooth_gen) / np.mean(smooth_real))}

    # --- paths ---
    root_err, skate_gen, skate_real = [], [], []
    for i, c in enumerate(clips[:8]):
        F = min(c.num_frames, 150)
        path = c.trans[:F][:, [0, 2]]
        g = model.follow_path(path, frames=F, labels={"content": c.labels.get("content", walk)} if c.labels.get("content") in content
                              else {"content": walk}, steps=args.steps, seed=i)[0]
        root_err.append(np.linalg.norm(g.trans[:F][:, [0, 2]] - path, axis=1).mean())
        skate_gen.append(_core.foot_skating(g.positions[None, :F], fps)["speed"])
        skate_real.append(_core.foot_skating(c.positions[None, :F], fps)["speed"])
    out["path"] = {"clips": len(root_err), "mean_root_error_m": float(np.mean(root_err)),
                   "foot_skating": float(np.mean(skate_gen)), "foot_skating_real": float(np.mean(skate_real)),
                   "foot_skating_ratio": float(np.mean(skate_gen) / np.mean(skate_real))}
    # --- partial body ---
    legs = _core.joints_from_names("legs")
    evaluator = vmdm.load_evaluator(args.evaluator) if args.evaluator else None
    upper = [c for c in ("wave-both-hands", "raise-up-both-hands", "punch", "wave-right-hand", "bow") if c in content]
    kept_err, asked, got = [], [], []
    for i, c in enumerate(clips[:8]):
        window = W
        src = vmdm.Motion(poses=c.poses[:window], trans=c.trans[:window], fps=fps, labels=c.labels)
        for k, label in enumerate(upper):
            g = model.edit(src, "legs", labels={"content": label}, steps=args.steps, seed=100 * i + k)[0]
            kept_err.append(np.abs(g.positions[:, legs] - src.positions[:, legs]).max())
            if evaluator is not None:
                cp, ct = vmdm.canonicalize(g.poses, g.trans)
                positions = vmdm.fk(cp, ct)
                asked.append(label)
                got.append(evaluator.classify(positions[None].astype(np.float32))["content"][0])
    out["partial_body"] = {"clips": min(len(clips), 8), "labels": upper, "kept_joints": "legs (pelvis, hips, knees, ankles, feet)",
                           "kept_joint_max_error_m": float(np.max(kept_err))}
    if evaluator is not None:
        classes = evaluator.heads["content"]
        out["partial_body"].update({"recognition_accuracy": float(np.mean([a == b for a, b in zip(asked, got)])),
                                    "chance": 1.0 / len(classes), "evaluator": args.evaluator})
    text = json.dumps(out, indent=1, default=float)
    print(text)
    if args.out:
        pathlib.Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
