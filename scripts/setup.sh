#!/usr/bin/env bash
# Idempotent setup for a fresh Debian 12 (run as root) or an already prepared machine:
# the system libraries bpy and Mesa's EGL need, then one .venv with one pip command.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PKGS=(libgl1 libegl1 libxrender1 libxi6 libxkbcommon0 libsm6)
PY="${PYTHON:-python3.11}"

missing=()
for p in "${APT_PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ! command -v "$PY" >/dev/null 2>&1 || ! "$PY" -c "import ensurepip, venv" >/dev/null 2>&1; then
    # Debian 12's own Python is 3.11, which is what bpy 5.0.1 needs.
    missing+=(python3.11 python3.11-venv)
    PY=python3.11
fi
if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "setup: missing system packages: ${missing[*]}; run as root or install them" >&2
        exit 1
    fi
    echo "setup: installing ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

stamp=".venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)"
if [ -f "$stamp" ] && .venv/bin/python -c "import bpy, lightspeed.compiler" >/dev/null 2>&1; then
    exit 0
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# One pip command: a separate later numpy install would upgrade numpy and break bpy.
# It includes embreex (Embree, CPU shadow rays) where the package index has a wheel for
# this platform (pyproject.toml's markers); elsewhere the GPU or numpy tracer is used.
.venv/bin/pip install -q --disable-pip-version-check -e ".[blender,test,bench]"
rm -f .venv/.installed-*
touch "$stamp"
if .venv/bin/python -c "import embreex" >/dev/null 2>&1; then
    echo "setup: .venv ready (Embree: CPU shadow rays)"
else
    echo "setup: .venv ready (no Embree wheel for this platform: GPU/numpy shadow rays)"
fi
