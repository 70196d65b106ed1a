#!/usr/bin/env bash
# Idempotent set-up for a fresh Debian 12 / Python 3.11 machine (see README).
#  1. libLLVM 19 for Mitsuba's fast CPU variant (llvm_ad_rgb); the system's
#     libLLVM 14/15 either is refused by drjit or aborts the process.  Without
#     it mirrorlab still works and falls back to scalar_rgb with a warning.
#  2. A virtual environment in .venv with mirrorlab installed editable, plus
#     the test tools.  Re-installs only when pyproject.toml changes.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
VENV=.venv

have_llvm19() {
    ls /usr/lib/*/libLLVM-19.so /usr/lib/*/libLLVM.so.19* /usr/lib/llvm-19/lib/libLLVM*.so* >/dev/null 2>&1
}

if ! have_llvm19; then
    if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
        echo "[bootstrap] installing libllvm19 (Mitsuba llvm variant)"
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y -q libllvm19 >/dev/null 2>&1 \
            || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libllvm19 >/dev/null 2>&1; } \
            || echo "[bootstrap] WARNING: could not install libllvm19; rendering will fall back to scalar_rgb"
    else
        echo "[bootstrap] WARNING: libLLVM 19 not found and cannot apt-get it (need root); rendering will use scalar_rgb"
    fi
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "[bootstrap] creating $VENV"
    "$PY" -m venv "$VENV"
fi

stamp="$VENV/.mirrorlab-installed"
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "[bootstrap] installing mirrorlab and its dependencies into $VENV (first time: a few minutes)"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    # opencv-python-headless and the contrib build both install cv2: the plain one (an older
    # pyproject's) goes first, and the contrib build is reinstalled over what it left
    if "$VENV/bin/python" -m pip show -q opencv-python-headless >/dev/null 2>&1; then
        "$VENV/bin/python" -m pip uninstall -q -y opencv-python-headless
        "$VENV/bin/python" -m pip uninstall -q -y opencv-contrib-python-headless >/dev/null 2>&1 || true
    fi
    "$VENV/bin/python" -m pip install -q -e '.[dev]'
    echo "$want" > "$stamp"
fi
