"""Batch baking: generate motions with a vMDM model and write one .fbx or .blend file per motion.

    blender -b --python scripts/batch_bake.py -- --model M --label content=walk --num 20 --out DIR --format fbx

Motion i draws the noise of (SEED, i) and is written to DIR/<labels>_seed<S>_v<i>.<ext> (motion 0:
DIR/<labels>_seed<S>.<ext>), so every file can be made again on its own, and a rerun only makes
the files that are missing (existing ones are
skipped unless --overwrite; without it a file that appears during the run is not replaced either:
the new file is hard-linked into place, which fails when the name is taken).  Files are written
atomically (a temporary file ``.NAME.tmp-PID-N.EXT`` beside the target, fsync, rename): an
interrupted run leaves no half-written file, and the temporary files of a killed run are removed
when the batch runs again.  A write that fails (a full disk) names the file, keeps the previous
file and counts as a failed motion.  The rig has a mannequin body in .blend files, and
in FBX files with --mannequin (--no-mannequin: a bare armature everywhere).  --loop makes cyclic motions;
--root-motion and --engine write FBX for a game engine (addon/vmdm_blender/root_motion.py), e.g.
``--loop travelling --root-motion root-bone --engine unreal``.  A summary is printed at the end; the exit status is
1 when any motion failed.
"""
import argparse
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.realpath(__file__))), "addon"))

from vmdm_blender import api, bake, export, runtime  # noqa: E402


def parse_args(argv):
    p = argparse.ArgumentParser(prog="blender -b --python scripts/batch_bake.py --",
                                description="Generate motions with a vMDM model and bake each to its own .fbx or .blend.")
    p.add_argument("--model", default=runtime.DEFAULT_MODEL_PATH, help="checkpoint (default: %(default)s)")
    p.add_argument("--label", action="append", default=[], metavar="FIELD=VALUE",
                   help="condition, repeatable (e.g. --label content=walk --label style=tired)")
    p.add_argument("--num", type=int, default=1, help="number of motions (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed; motion i draws the noise of (seed, i)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--format", choices=("fbx", "blend"), default="fbx")
    p.add_argument("--overwrite", action="store_true", help="replace files that exist (default: skip them)")
    p.add_argument("--sampler", choices=("ddim", "ddpm"), default="ddim")
    p.add_argument("--steps", type=int, default=50, help="DDIM steps (default: %(default)s)")
    p.add_argument("--guidance", type=float, default=1.0, help="classifier-free guidance scale")
    p.add_argument("--smooth", type=float, default=None,
                   help="Gaussian smoothing sigma in frames (0 = off; default: the model's own)")
    p.add_argument("--frames", type=int, default=0, help="frames per motion (0: the model's window)")
    p.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                   help="network products: auto = bf16 where the CPU has native bf16, else fp32 (default)")
    p.add_argument("--mannequin", action=argparse.BooleanOptionalAction, default=None,
                   help="give the rig a mannequin body and write it (default: in .blend files, not in FBX)")
    p.add_argument("--loop", choices=("travelling", "in-place"),
                   help="cyclic motions (a cyclic action; the last frame flows into the first): the root travels on, "
                        "or comes back to its spot")
    p.add_argument("--root-motion", choices=("none", "in-place", "root-bone"), default="none",
                   help="FBX: the pelvis travels (none), the travel as custom properties (in-place), or on a 'root' "
                        "bone at the floor (root-bone: Unreal, Unity)")
    p.add_argument("--engine", choices=("default", "unreal", "unity"), default="default",
                   help="FBX axes and units: vMDM's own (Y up), Unreal (Z up, cm) or Unity (Y up, m)")
    return p.parse_args(argv)


def main(argv):
    args = parse_args(argv)
    try:
        labels = dict(kv.split("=", 1) for kv in args.label)
    except ValueError:
        print(f"batch_bake: --label takes FIELD=VALUE, got {args.label}", file=sys.stderr)
        return 2
    try:
        vocab = runtime.model_meta(args.model)["labels"]
        bad = [f"{k}={v}" for k, v in labels.items() if v not in vocab.get(k, [])]
        if bad:
            raise ValueError(f"labels not in the model: {', '.join(bad)} (fields: "
                             + "; ".join(f"{k}: {', '.join(v)}" for k, v in vocab.items()) + ")")
    except (runtime.VmdmUnavailable, ValueError) as e:
        print(f"batch_bake: {e}", file=sys.stderr)
        return 2

    jobs = []
    for row in range(args.num):
        path = os.path.join(args.out, f"{bake.action_name(labels, args.seed, row=row)}.{args.format}")
        jobs.append((row, path))
    stale = [t for _, p in jobs for t in export.remove_stale_temp_files(p)]
    if stale:
        print(f"batch_bake: removed {len(stale)} temporary file(s) of an interrupted run: "
              + ", ".join(os.path.basename(t) for t in stale))
    todo = [(s, p) for s, p in jobs if args.overwrite or not os.path.exists(p)]
    skipped = len(jobs) - len(todo)

    start = time.perf_counter()
    times = {"sample": 0.0, "bake": 0.0, "write": 0.0}
    written, failed = [], []
    mannequin = args.format == "blend" if args.mannequin is None else args.mannequin
    if todo:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        rig = api.create_smpl_rig(mannequin=mannequin, ground=args.format == "blend")
    for row, path in todo:
        try:
            t0 = time.perf_counter()
            motion = api.generate(args.model, labels, num=1, seed=args.seed, first_row=row, frames=args.frames,
                                  sampler=args.sampler, steps=args.steps, guidance=args.guidance, smooth=args.smooth,
                                  precision=args.precision, loop=args.loop is not None,
                                  travelling=args.loop == "travelling")[0]
            t1 = time.perf_counter()
            action = bake.bake(motion, rig)
            t2 = time.perf_counter()
            if args.format == "fbx":
                export.export_fbx(path, rig, mannequin=mannequin, overwrite=args.overwrite,
                                  root_motion=args.root_motion.upper().replace("-", "_"), engine=args.engine.upper())
            else:
                export.save_blend(path, overwrite=args.overwrite)
            t3 = time.perf_counter()
            # Each file holds only its own motion: drop this action before the next one.
            rig.animation_data.action = None
            bpy.data.actions.remove(action)
            times["sample"] += t1 - t0
            times["bake"] += t2 - t1
            times["write"] += t3 - t2
            written.append(path)
            print(f"batch_bake: wrote {path}")
        except Exception as e:  # keep going: one bad motion should not lose the others
            failed.append((path, f"{type(e).__name__}: {e}"))
            print(f"batch_bake: FAILED {path}: {e}", file=sys.stderr)
        finally:
            if rig.animation_data and rig.animation_data.action is not None and path not in written:
                dropped = rig.animation_data.action  # a failed write: the next motion starts clean
                rig.animation_data.action = None
                bpy.data.actions.remove(dropped)
    total = time.perf_counter() - start
    print(f"batch_bake summary: {len(jobs)} motion(s) -> {os.path.abspath(args.out)} ({args.format}): "
          f"{len(written)} written, {skipped} skipped (exist; --overwrite replaces them), {len(failed)} failed; "
          f"{total:.2f} s (sampling {times['sample']:.2f} s, baking {times['bake']:.3f} s, "
          f"writing {times['write']:.2f} s)")
    for path, why in failed:
        print(f"  failed: {path}: {why}")
    return 1 if failed else 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    code = main(argv)
    sys.stdout.flush()
    if code:
        sys.exit(code)
