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
# A large wheel (Open3D is 400 MB) can lose its connection half-way: pip resumes it, and the
# whole install is tried again up to three times before set-up gives up.
pip_install() {
  local attempt
  for attempt in 1 2 3; do
    if "$VENV/bin/pip" install -q --retries 10 --timeout 60 $RESUME "$@"; then return 0; fi
    echo "pip install $* failed (attempt $attempt of 3)" >&2
    sleep $((attempt * 10))
  done
  return 1
}
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  RESUME=""
  pip_install --upgrade pip
  # pip >= 25.1 resumes an interrupted download; older pips do not know the flag
  if "$VENV/bin/pip" install --help | grep -q -- '--resume-retries'; then RESUME="--resume-retries 20"; fi
  # torch first: the CPU wheel; a bare `torch` requirement would pull multi-GB CUDA builds
  pip_install "torch==2.13.0"
  pip_install -e ".[dev]"
  echo "$want" > "$stamp"
fi
"$VENV/bin/python" -c "import kneefm, open3d, torch, torch_geometric, pytorch_lightning, hydra" \
  && echo "kneefm environment ready: $VENV"
