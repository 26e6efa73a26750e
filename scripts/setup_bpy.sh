#!/bin/sh
# Makes .cache/venv-bpy-SERIES: a virtual environment over Debian's /usr/bin/python3 (3.11) holding
# PyPI's `bpy` (Blender as a Python module), so the add-on checks (tests/blender) also run in
# Blender 4.5 LTS and 5.0 (SPEC §8: such wheels only in venvs in the ignored cache folder).
#     scripts/setup_bpy.sh 4.5|5.0      prints the venv's python on success
# Idempotent: returns at once when the pinned version is installed.  The wheels (bpy's ~370 MB and
# its dependencies) are kept in .cache/wheels, so a venv made again installs without the network.
# --system-site-packages keeps Debian's packages visible; the wheels want numpy >= 1.26, < 2
# (Debian has 1.24), cython, requests and zstandard, which pip puts into the venv, shadowing
# the system ones.  On failure (no network to PyPI) the reason goes to .cache/setup-bpy-SERIES.failed,
# which the tests print when they skip this Blender.
set -eu
case "${1:-}" in
    4.5) version=4.5.18 ;;  # the newest releases on PyPI in 2026-12
    5.0) version=5.0.1 ;;
    *) echo "usage: $0 4.5|5.0" >&2; exit 2 ;;
esac
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.cache/venv-bpy-$1"
wheels="$root/.cache/wheels"
stamp="$venv/.bpy-$version"
failed="$root/.cache/setup-bpy-$1.failed"
if [ ! -f "$stamp" ]; then
    mkdir -p "$wheels"
    log="$root/.cache/setup-bpy-$1.log"
    t0=$(date +%s)
    if ! ls "$wheels"/bpy-"$version"-*.whl >/dev/null 2>&1; then
        /usr/bin/python3 -m pip --disable-pip-version-check download --dest "$wheels" "bpy==$version" >"$log" 2>&1 ||
            { tail -3 "$log" >"$failed"; cat "$failed" >&2; exit 1; }
    fi
    t1=$(date +%s)
    rm -rf "$venv"
    { /usr/bin/python3 -m venv --system-site-packages "$venv" &&
        "$venv/bin/python" -m pip --disable-pip-version-check install --no-index --find-links "$wheels" \
            --no-warn-script-location "bpy==$version"; } >"$log" 2>&1 ||
        { tail -3 "$log" >"$failed"; cat "$failed" >&2; rm -rf "$venv"; exit 1; }
    touch "$stamp"
    rm -f "$failed" "$log"
    echo "setup_bpy: bpy $version in .cache/venv-bpy-$1 (download $((t1 - t0)) s, install $(($(date +%s) - t1)) s)" >&2
fi
echo "$venv/bin/python"
