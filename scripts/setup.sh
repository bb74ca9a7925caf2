#!/usr/bin/env bash
# Idempotent set-up for a fresh Debian machine of this project's kind: apt packages, a Python
# virtual environment (with ONNX Runtime, whose shared library `ort` loads), and npm packages.
# Each step leaves a stamp keyed by its inputs, so a second run is quick and quiet.
# Usage: source scripts/setup.sh   (exports WAYFASTER_VENV, ORT_DYLIB_PATH, PATH additions)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cache="${WAYFASTER_CACHE:-$HOME/.cache/wayfaster}"
mkdir -p "$cache/stamps"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

say() { printf '[setup] %s\n' "$*" >&2; }

# stamp NAME INPUT...: true when the step already ran with the same inputs.
stamp_ok() {
  local name=$1; shift
  local want; want=$(printf '%s\n' "$@" | sha256sum | cut -c1-16)
  [[ -f "$cache/stamps/$name" && "$(cat "$cache/stamps/$name")" == "$want" ]]
}
stamp_set() {
  local name=$1; shift
  printf '%s\n' "$@" | sha256sum | cut -c1-16 > "$cache/stamps/$name"
}

# 1. Debian packages: lavapipe (wgpu's CPU adapter), Chromium for the browser tests, protoc-free.
apt_pkgs=(mesa-vulkan-drivers libvulkan1 chromium chromium-driver unzip)
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  say "installing Debian packages: ${missing[*]}"
  sudo_cmd=""; [[ $(id -u) -ne 0 ]] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# 2. Python: one venv outside the clone, so clean clones share it.
export WAYFASTER_VENV="${WAYFASTER_VENV:-$cache/venv}"
req="$root/models/requirements.txt"
if [[ -f "$req" ]] && ! stamp_ok venv "$(cat "$req")" "$(python3 --version)"; then
  say "preparing the Python environment in $WAYFASTER_VENV (first time: about 2 minutes)"
  [[ -x "$WAYFASTER_VENV/bin/python" ]] || python3 -m venv "$WAYFASTER_VENV"
  "$WAYFASTER_VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$WAYFASTER_VENV/bin/python" -m pip install -q -r "$req"
  # Triton comes with the CUDA build of torch and is never used on the CPU; it costs 0.7 GB.
  "$WAYFASTER_VENV/bin/python" -m pip uninstall -q -y triton >/dev/null 2>&1 || true
  stamp_set venv "$(cat "$req")" "$(python3 --version)"
fi
# The training package is imported from this clone (no install, so clones never fight).
export PYTHONPATH="$root/models${PYTHONPATH:+:$PYTHONPATH}"

# 3. ONNX Runtime's shared library, from the onnxruntime wheel in the venv.
if [[ -z "${ORT_DYLIB_PATH:-}" ]]; then
  lib=$(ls "$WAYFASTER_VENV"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* 2>/dev/null | head -n1 || true)
  [[ -n "$lib" ]] && export ORT_DYLIB_PATH="$lib"
fi

# 4. npm packages for the console.
if [[ -f "$root/web/package-lock.json" ]] && ! stamp_ok "npm-$(echo "$root" | sha256sum | cut -c1-8)" "$(cat "$root/web/package-lock.json")"; then
  say "installing npm packages for web/"
  (cd "$root/web" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
  stamp_set "npm-$(echo "$root" | sha256sum | cut -c1-8)" "$(cat "$root/web/package-lock.json")"
fi
if [[ -f "$root/web/package.json" && ! -d "$root/web/node_modules" ]]; then
  (cd "$root/web" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
fi
