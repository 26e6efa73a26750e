"""Time to the first baked motion in Blender, per engine (issue 25): In Blender (vmdm imported into
Blender's Python), Separate Process (`vmdm sample` per generation) and Separate Process with the
resident server (the preference Keep Engine Loaded: the add-on's own `vmdm serve`).

    /usr/bin/python3 bench/blender_engine_time.py [--repeats 3] [--blenders blender-3.4.1,bpy-4.5.18,...] [--out OUT.json]

For each Blender and engine, `repeats` fresh Blender processes each run Generate Motion (the
operator, as the panel's button in `blender -b`: bundled model, DDIM 50 steps, one walk, baked onto
a new SMPL rig) twice.  Reported (medians, and the best of the repeats: on a shared machine the least disturbed run):
- cold_s: from starting the Blender process to the first motion baked (Blender's start-up,
  enabling the add-on, the first generation with everything it loads: LibTorch and the model in
  Blender's Python, or the child's start);
- first_s: the first Generate alone (inside Blender, from the click to the baked action);
- warm_s: the second Generate (the same settings, another seed);
- *_cpu_s: the same spans in CPU seconds (Blender's threads, its vmdm sample children and the
  add-on's server), which other load on a shared machine changes far less than wall time.
Prints JSON; the README's add-on section quotes it.

Inside Blender (run by the above): `--inside OUT.json` after "--".
"""
import json
import os
import resource
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODES = {"in_blender": {"VMDM_ENGINE": "blender"},
         "process": {"VMDM_ENGINE": "process", "VMDM_ENGINE_SERVE": "0"},
         "process_server": {"VMDM_ENGINE": "process", "VMDM_ENGINE_SERVE": "1"}}


def inside(out_path):
    t_start = time.time()
    import bpy

    import vmdm_blender
    from vmdm_blender import runtime

    bpy.ops.wm.read_factory_settings(use_empty=True)
    vmdm_blender.register()
    s = bpy.context.scene.vmdm
    s.model_path = os.path.join(ROOT, "models", "default.pt")
    s.steps, s.num, s.seed = 50, 1, 0
    s.label_0 = "walk"
    from vmdm_blender import engine

    def cpu():
        """CPU seconds so far of Blender (every thread), its reaped children (vmdm sample) and the
        add-on's resident server (while it runs)."""
        own = resource.getrusage(resource.RUSAGE_SELF)
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        total = own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
        if engine.server_running():
            fields = open(f"/proc/{engine._server.proc.pid}/stat").read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        return total

    times, cpus = [], []
    for seed in (0, 1):
        s.seed = seed
        t, c = time.time(), cpu()
        result = bpy.ops.vmdm.generate_motion()
        times.append((t, time.time(), sorted(result)))
        cpus.append(cpu() - c)
    mode = runtime.engine_mode()
    cpu_total = cpu()
    vmdm_blender.unregister()  # stops the resident server
    json.dump(dict(t_script=t_start, first=[times[0][0], times[0][1]], warm=times[1][1] - times[1][0],
                   first_cpu=cpus[0], warm_cpu=cpus[1], cold_cpu=cpu_total - cpus[1],
                   results=[r for _, _, r in times], mode=mode, imported="vmdm" in sys.modules,
                   actions=len(bpy.data.actions)), open(out_path, "w"))


def blenders():
    sys.path.insert(0, os.path.join(ROOT, "tests", "python"))
    from conftest import _find_blenders

    return [b for b in _find_blenders() if not b.skip]


def main():
    import argparse
    import tempfile

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--blenders", default="", help="comma-separated names (default: every Blender found)")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--out")
    a = p.parse_args()
    chosen = [b for b in blenders() if not a.blenders or b.name in a.blenders.split(",")]
    report = {"case": "Generate Motion operator, models/default.pt, DDIM 50 steps, 1 motion of 64 frames, baked "
                      "onto a new SMPL rig; medians of fresh Blender processes", "repeats": a.repeats, "results": {}}
    modes = a.modes.split(",")
    runs_of = {(b.name, m): [] for b in chosen for m in modes}
    report["load_average_before"] = os.getloadavg()
    for _ in range(a.repeats):  # round robin, so that other load on the machine spreads over every case
        for b in chosen:
            for mode in modes:
                runs = runs_of[(b.name, mode)]
                with tempfile.TemporaryDirectory() as tmp:
                    out = os.path.join(tmp, "t.json")
                    env = b.env({k: v for k, v in os.environ.items() if not k.startswith("VMDM_ENGINE")},
                                pythonpath=[os.path.join(ROOT, "build", "python"), os.path.join(ROOT, "addon")])
                    env.update(MODES[mode])
                    cmd = b.command(os.path.abspath(__file__), "--inside", out)
                    t0 = time.time()
                    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
                    if proc.returncode != 0 or not os.path.exists(out):
                        raise SystemExit(f"{b.name} {mode} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
                    r = json.load(open(out))
                    assert r["results"] == [["FINISHED"], ["FINISHED"]], r
                    runs.append(dict(cold_s=r["first"][1] - t0, first_s=r["first"][1] - r["first"][0], warm_s=r["warm"],
                                     cold_cpu_s=r["cold_cpu"], first_cpu_s=r["first_cpu"], warm_cpu_s=r["warm_cpu"],
                                     startup_s=r["t_script"] - t0, mode=r["mode"], vmdm_imported=r["imported"]))
    report["load_average_after"] = os.getloadavg()
    for b in chosen:
        for mode in modes:
            runs = runs_of[(b.name, mode)]
            med = {k: round(statistics.median(x[k] for x in runs), 3)
                   for k in ("cold_s", "first_s", "warm_s", "startup_s", "cold_cpu_s", "first_cpu_s", "warm_cpu_s")}
            med.update({f"best_{k}": round(min(x[k] for x in runs), 3) for k in ("cold_s", "first_s", "warm_s")})
            med.update(engine=runs[0]["mode"], vmdm_imported=runs[0]["vmdm_imported"], runs=runs)
            report["results"][f"{b.name} {mode}"] = med
            print(f"{b.name:14s} {mode:15s} cold {med['cold_s']:.2f} s (Blender start {med['startup_s']:.2f} s), "
                  f"first Generate {med['first_s']:.2f} s, warm {med['warm_s']:.2f} s; CPU: cold {med['cold_cpu_s']:.2f} s, "
                  f"first {med['first_cpu_s']:.2f} s, warm {med['warm_cpu_s']:.2f} s; best: cold {med['best_cold_s']:.2f} s, "
                  f"warm {med['best_warm_s']:.2f} s", file=sys.stderr)
    text = json.dumps(report, indent=1)
    print(text)
    if a.out:
        open(a.out, "w").write(text + "\n")


if __name__ == "__main__":
    if "--inside" in sys.argv:
        inside(sys.argv[sys.argv.index("--inside") + 1])
    else:
        main()
