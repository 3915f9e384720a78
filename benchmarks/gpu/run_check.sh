#!/usr/bin/env bash
# Install the offline bundle over the GPU image's Python and run check.py (benchmarks/gpu/README.md).
#
#   bash benchmarks/gpu/run_check.sh [check.py arguments]
#
# Environment: PYTHON (the interpreter that has torch; default python3), BUNDLE (default
# benchmarks/gpu/bundle), VENV (default /tmp/gpu-kit-venv), OUT (where gpu_check.json,
# install.log and check.log go; the device tool sets it). No registry is used: pip runs with --no-index and no
# config files. The venv sees the base interpreter's packages (pip and setuptools too) through a
# .pth file: a venv made with --system-site-packages from an interpreter that is itself a venv (as
# on the GPU image) would see the wrong ones.
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1
PYTHON=${PYTHON:-python3}
BUNDLE=${BUNDLE:-benchmarks/gpu/bundle}
VENV=${VENV:-/tmp/gpu-kit-venv}
OUT=${OUT:-$PWD}
LOG="$OUT/install.log"
export PIP_CONFIG_FILE=/dev/null PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1 PYTHONUNBUFFERED=1
mkdir -p "$OUT"
[ -f "$BUNDLE/manifest.json" ] || { echo "no bundle at $BUNDLE: build it with python benchmarks/gpu/build_bundle.py and carry it"; exit 2; }

start=$(date +%s)
"$PYTHON" -m venv --clear --without-pip "$VENV" || exit 3
site_dir=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
"$PYTHON" -c 'import site; print("\n".join(site.getsitepackages()))' > "$site_dir/_base_interpreter.pth"
PIP=("$VENV/bin/python" -m pip install --no-index --no-cache-dir --find-links "$BUNDLE")
# The project and every dependency it names, resolved against the bundle and the image's packages.
if ! "${PIP[@]}" --no-build-isolation -e . >"$LOG" 2>&1; then
    echo "resolving install failed (last lines below); installing every bundled wheel with --no-deps"
    tail -5 "$LOG"
    "${PIP[@]}" --no-deps "$BUNDLE"/*.whl >>"$LOG" 2>&1 || { tail -20 "$LOG"; exit 4; }
    "${PIP[@]}" --no-deps --no-build-isolation -e . >>"$LOG" 2>&1 || export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
fi
"$VENV/bin/python" -m pip check >>"$LOG" 2>&1 || echo "pip check found conflicts (see $LOG)"
echo "install: $(( $(date +%s) - start )) s"

# check.py keeps itself under 8 minutes; timeout is the backstop (the JSON is rewritten after each part).
timeout -k 10 500 "$VENV/bin/python" benchmarks/gpu/check.py --out "$OUT/gpu_check.json" "$@" 2>&1 | tee "$OUT/check.log"
