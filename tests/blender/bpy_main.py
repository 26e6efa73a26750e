"""Runs a check script with bpy (Blender as a Python module) as `blender -b --python SCRIPT -- ARGS`
runs it in Blender, and then ends the process with os._exit, skipping C++ static destructors: at
exit bpy 4.5.18 can hang for good in one (the main thread destroys a condition variable that
Blender's "delayed close" thread still waits on), as it did after addon_retarget.py.  Everything
the checks write is closed before the script returns.

    VENV/bin/python tests/blender/bpy_main.py SCRIPT -- ARGS
"""
import os
import runpy
import sys
import traceback

script = os.path.abspath(sys.argv[1])
sys.argv = sys.argv[1:]  # the script sees itself as argv[0] and its arguments after "--"
sys.path[0] = os.path.dirname(script)  # as `python SCRIPT` would have it
code = 0
try:
    runpy.run_path(script, run_name="__main__")
except SystemExit as e:
    if isinstance(e.code, int) or e.code is None:
        code = e.code or 0
    else:
        print(e.code, file=sys.stderr)
        code = 1
except BaseException:
    traceback.print_exc()
    code = 1
sys.stdout.flush()
sys.stderr.flush()
os._exit(code)
