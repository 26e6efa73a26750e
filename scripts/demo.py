"""`make demo`: generate a few labelled motions with the bundled model, bake them onto SMPL rigs
with mannequin bodies in headless Blender, write out/demo.blend, out/demo.fbx and a preview that
Blender renders (out/demo.mp4, out/demo.gif, one frame as out/demo_frame.png), and print where
they are.

    blender -b --factory-startup --python scripts/demo.py -- [--model models/default.pt] [--out out]
        [--preview blender|matplotlib|none] [--engine auto|workbench|cycles] [--size WxH] [--frame-step N]

The preview renders with Workbench when Blender can make an OpenGL context (480x270, every 2nd
frame), else with Cycles on the CPU (8 samples, no denoising, 384x216, every 4th frame: ~1 s a
frame on 2 cores); --preview matplotlib draws the stick-figure video instead.
"""
import argparse
import os
import shutil
import subprocess
import sys
import time

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DEMO_LABELS = [{"content": "walk", "style": "normal"}, {"content": "run", "style": "active"},
               {"content": "kick", "style": "angry"}, {"content": "bow", "style": "tired"}]
# The rigs start in lanes 2.5 m apart along Blender's X and set off towards -Y (their front); the
# camera watches from the side, above, so each motion crosses the picture in its own band.
SPACING = 2.0
VIEW_DIRECTION = (1.0, -0.35, 0.62)  # from the rigs towards the camera


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="demo.py", description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "default.pt"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out"))
    ap.add_argument("--steps", type=int, default=50, help="DDIM steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preview", choices=("blender", "matplotlib", "none"), default="blender",
                    help="blender: rendered by Blender (default); matplotlib: stick figures")
    ap.add_argument("--engine", choices=("auto", "workbench", "cycles"), default="auto",
                    help="auto: Workbench when OpenGL works, else Cycles (CPU)")
    ap.add_argument("--size", help="preview resolution WIDTHxHEIGHT (default: 480x270 Workbench, 384x216 Cycles)")
    ap.add_argument("--frame-step", type=int, help="render every Nth frame, played at fps / N (default: 2 Workbench, "
                                                   "4 Cycles)")
    ap.add_argument("--samples", type=int, default=8, help="Cycles samples per pixel")
    args = ap.parse_args(argv)
    if args.size is not None:
        try:
            args.size = tuple(int(v) for v in args.size.lower().split("x"))
            assert len(args.size) == 2 and min(args.size) > 0
        except (ValueError, AssertionError):
            ap.error(f"--size takes WIDTHxHEIGHT, got '{args.size}'")
    if args.frame_step is not None and args.frame_step < 1:
        ap.error("--frame-step must be at least 1")
    return args


PREVIEW_DEFAULTS = {"WORKBENCH": ((480, 270), 2), "CYCLES": ((384, 216), 4)}  # size, frame step


def add_caption(text, x, scene):
    """A caption lying on the ground behind a rig's start, read from the camera (along +Y)."""
    import math

    from vmdm_blender import stage

    curve = bpy.data.curves.new(f"caption_{text}", "FONT")
    curve.body = text
    curve.size = 0.4
    obj = bpy.data.objects.new(curve.name, curve)
    obj.location = (x + 0.2, 1.3, 0.002)
    obj.rotation_euler = (0.0, 0.0, math.radians(90.0))
    curve.materials.append(stage.material("vMDM Caption", (0.08, 0.08, 0.09, 1.0)))
    scene.collection.objects.link(obj)
    return obj


def encode(frames_dir, fps, mp4, gif):
    """out/demo.mp4 and out/demo.gif from the rendered PNG sequence, with ffmpeg."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        print("demo: ffmpeg not found: no MP4/GIF (the frames are in", frames_dir, ")")
        return []
    src = ["-framerate", f"{fps:g}", "-i", os.path.join(frames_dir, "frame_%04d.png")]
    subprocess.run([ffmpeg, "-y", "-loglevel", "error", *src, "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "20",
                    "-movflags", "+faststart", mp4], check=True)
    palette = "split[a][b];[a]palettegen=max_colors=96:stats_mode=diff[p];[b][p]paletteuse=dither=bayer:bayer_scale=4"
    subprocess.run([ffmpeg, "-y", "-loglevel", "error", *src, "-vf", palette, "-loop", "0", gif], check=True)
    return [mp4, gif]


def blender_preview(args, scene, engine):
    import vmdm_blender.api as vb

    t = time.time()
    frames = list(range(scene.frame_start, scene.frame_end + 1, args.frame_step))
    frames_dir = os.path.join(args.out, "demo_frames")
    shutil.rmtree(frames_dir, ignore_errors=True)
    paths = vb.render_frames(frames_dir, frames, scene)
    still = os.path.join(args.out, "demo_frame.png")
    shutil.copyfile(paths[len(paths) // 2], still)
    fps = scene.render.fps / scene.render.fps_base / args.frame_step
    outputs = encode(frames_dir, fps, os.path.join(args.out, "demo.mp4"), os.path.join(args.out, "demo.gif"))
    shutil.rmtree(frames_dir, ignore_errors=True)
    print(f"demo: rendered {len(frames)} frames at {args.size[0]}x{args.size[1]} with {engine.title()} "
          f"in {time.time() - t:.1f} s", flush=True)
    return outputs + [still]


def matplotlib_preview(args, positions, titles, fps):
    from vmdm import plots

    outputs = [plots.stick_figure_video(positions, os.path.join(args.out, "demo.gif"), titles=titles, fps=fps)]
    try:
        outputs.append(plots.stick_figure_video(positions, os.path.join(args.out, "demo.mp4"), titles=titles, fps=fps))
    except Exception as e:  # ffmpeg missing: the GIF is enough
        print(f"demo: no MP4 preview ({e})")
    return outputs


def main(argv):
    args = parse_args(argv)
    t0 = time.time()
    import vmdm
    import vmdm_blender.api as vb

    if not os.path.isfile(args.model):
        sys.exit(f"demo: no model at {args.model} (the bundled one is models/default.pt)")
    os.makedirs(args.out, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    model = vmdm.load_model(args.model)
    labels = [l for l in DEMO_LABELS if all(v in model.labels.get(k, []) for k, v in l.items())] or [{}]
    rigs, captions, positions, titles = [], [], [], []
    for i, lab in enumerate(labels):
        print(f"demo: generating {lab or 'unconditioned'} ...", flush=True)
        motion = vb.generate(args.model, lab, num=1, seed=args.seed + i, steps=args.steps, guidance=2.0)[0]
        rig = vb.create_smpl_rig(name=f"SMPL_{'_'.join(lab.values()) or 'free'}")  # with mannequin and ground
        rig.location.x = SPACING * i  # side by side
        vb.bake(motion, rig)
        rigs.append(rig)
        positions.append(motion.positions)
        titles.append(", ".join(lab.values()) or "unconditioned")
        captions.append(add_caption(titles[-1], SPACING * i, scene))
    # demo.blend opens ready to render (F12); without a Blender preview, no OpenGL probe is needed.
    engine = vb.configure_render(scene, engine=args.engine.upper() if args.preview == "blender" else "WORKBENCH",
                                 samples=args.samples)
    size, step = PREVIEW_DEFAULTS[engine]
    args.size, args.frame_step = args.size or size, args.frame_step or step
    scene.render.resolution_x, scene.render.resolution_y = args.size
    vb.frame_camera(rigs + captions, scene=scene, direction=VIEW_DIRECTION)  # demo.blend opens with a camera on all of them
    blend = os.path.join(args.out, "demo.blend")
    fbx = os.path.join(args.out, "demo.fbx")
    vb.save_blend(blend)
    vb.export_fbx(fbx, rigs[0], mannequin=True)
    outputs = [blend, fbx]
    if args.preview == "blender":
        outputs += blender_preview(args, scene, engine)
    elif args.preview == "matplotlib":
        outputs += matplotlib_preview(args, positions, titles, int(round(model.meta["fps"])))
    print(f"demo: {len(rigs)} motions ({', '.join(titles)}) in {time.time() - t0:.0f} s")
    for path in outputs:
        print(f"demo: wrote {os.path.relpath(path, ROOT)}")
    print(f"demo: FBX holds the first rig ('{rigs[0].name}') with its mannequin; open {os.path.relpath(blend, ROOT)} "
          f"in Blender for all of them")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [])
