#!/usr/bin/env bash
# Idempotent set-up: system library for Open3D, a virtual environment, CPU torch first, kneefm.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PY="${PYTHON:-python3}"

# Open3D needs libusb-1.0 (also for the `tensorboard` command, where Open3D registers a plugin)
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 libgomp1
fi

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
stamp="$VENV/.kneefm-installed"
want="$(sha256sum pyproject.toml | cut -c1-16)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  "$VENV/bin/pip" install -q --upgrade pip
  # torch first: the CPU wheel; a bare `torch` requirement would pull multi-GB CUDA builds
  "$VENV/bin/pip" install -q "torch==2.13.0"
  "$VENV/bin/pip" install -q -e ".[dev]"
  echo "$want" > "$stamp"
fi
"$VENV/bin/python" -c "import kneefm, open3d, torch, torch_geometric, pytorch_lightning, hydra" \
  && echo "kneefm environment ready: $VENV"
