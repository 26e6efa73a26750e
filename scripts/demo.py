"""`make demo`: generate a few labelled motions with the bundled model, bake them onto SMPL rigs in
headless Blender, write out/demo.blend, out/demo.fbx and a stick-figure preview (out/demo.gif and
out/demo.mp4), and print where they are.

    blender -b --factory-startup --python scripts/demo.py -- [--model models/default.pt] [--out out]
"""
import argparse
import os
import sys
import time

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DEMO_LABELS = [{"content": "walk", "style": "normal"}, {"content": "run", "style": "active"},
               {"content": "kick", "style": "angry"}, {"content": "bow", "style": "tired"}]


def main(argv):
    ap = argparse.ArgumentParser(prog="demo.py", description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "default.pt"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out"))
    ap.add_argument("--steps", type=int, default=50, help="DDIM steps")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.time()
    import vmdm
    import vmdm_blender.api as vb
    from vmdm import plots

    if not os.path.isfile(args.model):
        sys.exit(f"demo: no model at {args.model} (the bundled one is models/default.pt)")
    os.makedirs(args.out, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    model = vmdm.load_model(args.model)
    labels = [l for l in DEMO_LABELS if all(v in model.labels.get(k, []) for k, v in l.items())] or [{}]
    rigs, motions, titles = [], [], []
    for i, lab in enumerate(labels):
        print(f"demo: generating {lab or 'unconditioned'} ...", flush=True)
        motion = vb.generate(args.model, lab, num=1, seed=args.seed + i, steps=args.steps, guidance=2.0)[0]
        rig = vb.create_smpl_rig(name=f"SMPL_{'_'.join(lab.values()) or 'free'}")
        rig.location.x = 2.0 * i  # side by side along Blender's X
        vb.bake(motion, rig)
        rigs.append(rig)
        motions.append(motion.positions + [2.0 * i, 0.0, 0.0])
        titles.append(", ".join(lab.values()) or "unconditioned")
    blend = os.path.join(args.out, "demo.blend")
    fbx = os.path.join(args.out, "demo.fbx")
    vb.save_blend(blend)
    vb.export_fbx(fbx, rigs[0])
    gif = plots.stick_figure_video([m - [2.0 * i, 0, 0] for i, m in enumerate(motions)], os.path.join(args.out, "demo.gif"),
                                   titles=titles, fps=int(round(model.meta["fps"])))
    outputs = [blend, fbx, gif]
    try:
        outputs.append(plots.stick_figure_video([m - [2.0 * i, 0, 0] for i, m in enumerate(motions)],
                                                os.path.join(args.out, "demo.mp4"), titles=titles,
                                                fps=int(round(model.meta["fps"]))))
    except Exception as e:  # ffmpeg missing: the GIF is enough
        print(f"demo: no MP4 preview ({e})")
    print(f"demo: {len(rigs)} motions ({', '.join(titles)}) in {time.time() - t0:.0f} s")
    for path in outputs:
        print(f"demo: wrote {os.path.relpath(path, ROOT)}")
    print(f"demo: FBX holds the first rig ('{rigs[0].name}'); open {os.path.relpath(blend, ROOT)} in Blender for all of them")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [])
