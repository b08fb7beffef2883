#!/usr/bin/env bash
# Idempotent setup: venv, pinned dependencies, the three packages, colcon build.
# Quick when nothing changed (hashes of requirements.txt and src/ are remembered).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$MML_ROOT"
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x "$MML_VENV/bin/python" ]; then
  echo "[setup] creating venv in $MML_VENV ($($PY --version))"
  "$PY" -m venv "$MML_VENV"
fi
stamp() { cat "$@" | sha256sum | cut -c1-16; }
req_hash=$(stamp requirements.txt)
if [ "$(cat "$MML_VENV/.mml-req" 2>/dev/null)" != "$req_hash" ]; then
  echo "[setup] installing pinned dependencies"
  "$MML_VENV/bin/python" -m pip install -q "setuptools==79.0.1" "wheel==0.45.1"
  "$MML_VENV/bin/python" -m pip install -q -r requirements.txt
  echo "$req_hash" > "$MML_VENV/.mml-req"
fi
# (pip leaves build/ and *.egg-info in src/: not sources, not hashed)
src_hash=$(find src -type f -not -path '*/__pycache__/*' -not -name '*.pyc' \
             -not -name '*.so' -not -path 'src/*/build/*' -not -path '*.egg-info/*' | sort | xargs cat | sha256sum | cut -c1-16)
if [ "$(cat "$MML_VENV/.mml-src" 2>/dev/null)" != "$src_hash" ]; then
  echo "[setup] installing mml_msgs_py, mml_sim, mml_field_controller into the venv (editable)"
  # Editable: the venv imports src/ itself, so an edit is tested at once and
  # there is no second copy of the sources.  (The core's C kernel is built in
  # place, next to its source; rerun setup after editing it.)  Editable wheels
  # carry no data files, so the ament index entries, package.xml and the
  # `ros2 run` launchers (lib/<pkg>/<exe>) are installed next.
  # (setuptools warns that tests_require is unknown: colcon test needs it, pip does not)
  rm -rf src/*/build src/*/*.egg-info
  "$MML_VENV/bin/python" -m pip install -q --no-deps --no-build-isolation --use-pep517 \
      -e ./src/mml_msgs_py -e ./src/mml_sim -e ./src/mml_field_controller 2>&1 \
      | { grep -v -e "tests_require" -e "warnings.warn" || true; }
  for pkg in mml_msgs_py mml_sim mml_field_controller; do
    ( cd "src/$pkg" && "$MML_VENV/bin/python" setup.py -q install_data --install-dir "$MML_VENV" 2>&1 \
        | { grep -v -e "tests_require" -e "warnings.warn" -e "!!" -e "^ *\*\*\*" -e "^$" \
              -e "initialize_options" -e "^ *[A-Z][a-z].*setup.py" || true; } >/dev/null )
  done
  rm -rf src/*/build src/*/*.egg-info
  echo "$src_hash" > "$MML_VENV/.mml-src"
  rm -f "$MML_VENV/.mml-colcon"
fi
# Foxglove's own ROS 2 parser and CDR reader (npm, pinned by package-lock.json):
# the tests decode every recorded channel with it
fox=tools/foxglove_check
fox_hash=$(stamp "$fox/package-lock.json")
if [ "$(cat "$fox/node_modules/.mml-lock" 2>/dev/null)" != "$fox_hash" ]; then
  if command -v npm >/dev/null 2>&1; then
    echo "[setup] npm ci in $fox (Foxglove's decoder, for the tests)"
    ( cd "$fox" && npm ci --no-audit --no-fund --loglevel=error >/dev/null ) && echo "$fox_hash" > "$fox/node_modules/.mml-lock"
  else
    echo "[setup] npm not found: the recording tests need Node.js >= 18 with npm (Debian: apt-get install nodejs npm)"
  fi
fi
if [ "${MML_SKIP_COLCON:-0}" != "1" ] && [ "$(cat "$MML_VENV/.mml-colcon" 2>/dev/null)" != "$src_hash" ]; then
  echo "[setup] colcon build in ros2_ws"
  mkdir -p ros2_ws/log
  ( cd ros2_ws && colcon --log-base log build --base-paths ../src > log/last_build.txt 2>&1 ) || {
    echo "[setup] colcon build failed; see ros2_ws/log/last_build.txt"; tail -30 ros2_ws/log/last_build.txt; exit 1; }
  rm -rf src/*/build src/*/*.egg-info
  echo "$src_hash" > "$MML_VENV/.mml-colcon"
fi
