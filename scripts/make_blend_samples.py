"""Makes the small .blend files in blend_samples/ (listed in blend_samples/README.md).

    blender -b --python scripts/make_blend_samples.py -- [--shared ../shared] [--model models/default.pt]
                                                        [--out blend_samples] [--label content=walk]

* smpl_bandai_walk.blend  - an SMPL rig with a Bandai-Namco clip retargeted by vmdm.retarget
  (needs --shared with data/bandai-namco/dataset-1);
* retarget_metarig.blend  - the same clip on the SMPL rig and transferred onto Rigify's human
  metarig (Retarget to Rig);
* smpl_generated.blend    - an SMPL rig with three generated variations, one Action each, and
  the scene's vMDM settings (needs --model; the settings point at the bundled model path,
  //../models/default.pt, whatever --model was; each Action records its labels, seed and model).
A sample whose input is missing is skipped with a message.  Files are compressed .blend saves.
"""
import argparse
import os
import sys

import addon_utils
import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.realpath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "addon"))

import vmdm_blender  # noqa: E402
from vmdm_blender import api, runtime  # noqa: E402

CLIP = "dataset-1_walk_happy_002.bvh"  # 135 frames (4.5 s at 30 fps)


def parse(argv):
    p = argparse.ArgumentParser(prog="blender -b --python scripts/make_blend_samples.py --")
    p.add_argument("--shared", default=os.path.join(os.path.dirname(ROOT), "shared"), help="the ../shared data folder")
    p.add_argument("--model", default=runtime.DEFAULT_MODEL_PATH, help="checkpoint for smpl_generated.blend")
    p.add_argument("--out", default=os.path.join(ROOT, "blend_samples"))
    p.add_argument("--label", action="append", default=[], metavar="FIELD=VALUE", help="default: content=walk")
    p.add_argument("--steps", type=int, default=50)
    return p.parse_args(argv)


def fresh_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def save(out, name):
    path = api.save_blend(os.path.join(out, name))
    print(f"make_blend_samples: wrote {path} ({os.path.getsize(path) / 1024:.0f} KiB)")


def main(argv):
    args = parse(argv)
    os.makedirs(args.out, exist_ok=True)
    vmdm_blender.register()  # so the scene's vMDM settings are saved with the files
    clip = os.path.join(args.shared, "data", "bandai-namco", "dataset-1", "data", CLIP)
    if os.path.isfile(clip):
        fresh_scene()
        rig = api.create_smpl_rig()
        api.import_bvh_retargeted(clip, "bandai-namco", rig=rig)
        save(args.out, "smpl_bandai_walk.blend")

        fresh_scene()
        addon_utils.enable("rigify", default_set=True)
        rig = api.create_smpl_rig()
        api.import_bvh_retargeted(clip, "bandai-namco", rig=rig)
        rig.location.x = -0.8
        bpy.ops.object.armature_human_metarig_add()
        metarig = bpy.context.active_object
        metarig.location.x = 0.8
        api.retarget_to_rig(rig, metarig, "rigify_metarig")
        save(args.out, "retarget_metarig.blend")
    else:
        print(f"make_blend_samples: SKIPPED the Bandai-Namco samples: {clip} not found (--shared)")

    if os.path.isfile(args.model):
        fresh_scene()
        labels = dict(kv.split("=", 1) for kv in (args.label or ["content=walk"]))
        settings = bpy.context.scene.vmdm
        settings.model_path = "//../models/default.pt"
        settings.num, settings.seed, settings.steps = 3, 0, args.steps
        rig = api.create_smpl_rig()
        motions = api.generate(args.model, labels, num=3, seed=0, steps=args.steps)
        actions = [api.bake(m, rig) for m in motions]
        for a in actions:
            a["vmdm_model"] = os.path.basename(args.model)
            a["vmdm_model_step"] = int(runtime.model_meta(args.model).get("step", -1))
        rig.animation_data.action = actions[0]
        # The label dropdowns follow the model at the settings' path, which may not exist yet; the
        # labels used are on each Action (vmdm_labels), with its seed.
        save(args.out, "smpl_generated.blend")
    else:
        print(f"make_blend_samples: SKIPPED smpl_generated.blend: no model at {args.model} (--model)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []))
