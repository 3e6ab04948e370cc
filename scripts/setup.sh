#!/usr/bin/env bash
# Idempotent setup: system libraries (apt), a virtual environment in .venv, and the package with
# everything it needs (pip), plus the glTF validator used by the tests (npm). Safe to rerun.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi

# OSMesa gives pyrender an offscreen OpenGL context on machines with no display or GPU.
need_apt=()
dpkg -s libosmesa6 >/dev/null 2>&1 || need_apt+=(libosmesa6)
command -v node >/dev/null 2>&1 || need_apt+=(nodejs npm)
# Real clients for tests/test_clients.py: headless Chromium (with its WebDriver) opens the gallery,
# Blender imports and renders the GLBs (its glTF importer needs Debian's numpy).
for pkg in chromium chromium-driver blender python3-numpy; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}"
fi

PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned: an unpinned or ranged torch pulls several GB of CUDA wheels.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[weights,cluster,test]"

# Khronos glTF validator (npm), used by the tests to check exported GLBs.
if command -v npm >/dev/null 2>&1 && [ -f tools/gltf-validate/package.json ]; then
  (cd tools/gltf-validate && { [ -d node_modules/gltf-validator ] || npm ci --silent --no-audit --no-fund; })
fi
# <model-viewer> (npm), copied into results/report/ by the gallery.
if command -v npm >/dev/null 2>&1 && [ -f tools/model-viewer/package.json ]; then
  (cd tools/model-viewer && { [ -d node_modules/@google/model-viewer ] || npm ci --silent --no-audit --no-fund; })
fi
echo "tritex setup complete: activate with '. .venv/bin/activate'"
