#!/usr/bin/env bash
# Idempotent setup: system libraries (apt-get when root, else the exact command), .venv, Python deps.
# Fast when nothing changed: the pip step is skipped while pyproject.toml's hash matches the stamp.
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
dpkg -s libusb-1.0-0 >/dev/null 2>&1 || missing+=(libusb-1.0-0)   # open3d links against it
[ -x /usr/bin/chromium ] || missing+=(chromium)                    # browser tests (Playwright uses it)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${missing[*]}"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null \
      || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null; }
  else
    echo "setup: missing system packages; run: sudo apt-get install -y ${missing[*]}" >&2
  fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
stamp=.venv/.spherelabel-setup
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing Python dependencies into .venv (first run takes a few minutes)"
  .venv/bin/python -m pip install -q --upgrade pip wheel setuptools
  if [ "$(uname -m)" = "x86_64" ]; then
    # The releases this machine keeps on disk; elsewhere pip resolves torch>=2.1 from the index.
    .venv/bin/python -m pip install -q "torch==2.14.1" "torchvision==0.29.1" \
      || .venv/bin/python -m pip install -q torch torchvision
  fi
  .venv/bin/python -m pip install -q -e ".[dev]"
  echo "$want" > "$stamp"
fi

# Type checker for the static frontend (tests/frontend/test_typecheck.py); the app needs no Node.js.
if command -v npm >/dev/null; then
  lock=frontend/node_modules/.package-lock.json
  if [ ! -x frontend/node_modules/.bin/tsc ] || [ frontend/package-lock.json -nt "$lock" ]; then
    echo "setup: installing the frontend type checker (npm ci in frontend/)"
    (cd frontend && { npm ci --no-audit --no-fund -q || npm install --no-audit --no-fund -q typescript@5; })
  fi
fi

# numba compiles Stage 1's and the kNN vote's kernels on first use (about a minute on 2 cores):
# once here, into the package's __pycache__ (kept across restarts), so a user's first
# `spherelabel project` (and back-projection, refine) runs warm.
if ! .venv/bin/python -m spherelabel.kernel_cache; then
  echo "setup: compiling the feature kernels (once, about a minute)"
  warm=$(mktemp -d)
  trap 'rm -rf "$warm"' EXIT
  .venv/bin/spherelabel synth --out "$warm" --step 2 --seed 1 --format ply >/dev/null
  .venv/bin/spherelabel project "$warm"/*.ply --out "$warm/projected" >/dev/null
  .venv/bin/python -c "from spherelabel.vote import warm_up; warm_up()"
fi
