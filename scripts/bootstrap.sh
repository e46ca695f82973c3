#!/usr/bin/env bash
# Set up everything `make demo` and `make test` need, idempotently, on a fresh machine:
#   1. Debian packages (Mesa EGL/OSMesa for headless MuJoCo rendering), only when missing;
#   2. a Python 3.12 interpreter (pyenv's, or the system's);
#   3. a virtualenv kept OUTSIDE the clone, keyed by the hash of the lock file, holding the locked
#      dependencies (requirements.lock, exact versions and hashes), so every clone on this
#      machine (CI included) reuses it;
#   4. `.venv` in the repo root: a thin per-clone overlay on it that adds this clone's source and
#      the `uniskill-data` command.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '[bootstrap] %s\n' "$*" >&2; }

# --- 1. Debian packages -------------------------------------------------------------------
need_debs=()
# ffmpeg: the shared FFmpeg libraries torchcodec (LeRobotDataset's video decoder) links against.
# chromium: the real browser the HTML-report and Rerun-viewer tests drive through playwright
# (Debian's package: playwright's own browser download cannot work here and is never used).
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libosmesa6 ffmpeg chromium; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_debs+=("$pkg")
done
if [ ${#need_debs[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    log "installing Debian packages: ${need_debs[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_debs[@]}" >/dev/null
  else
    log "warning: no apt-get; make sure these are installed: ${need_debs[*]}"
  fi
fi

# --- 2. Python 3.12 -----------------------------------------------------------------------
find_python() {
  local c
  for c in "${UNISKILL_PYTHON:-}" "$HOME/.pyenv/versions/3.12.1/bin/python3.12" \
           $(ls -d "$HOME"/.pyenv/versions/3.12.*/bin/python3.12 2>/dev/null | sort -V -r) \
           "$(command -v python3.12 2>/dev/null || true)"; do
    [ -n "$c" ] && [ -x "$c" ] && "$c" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null \
      && { echo "$c"; return 0; }
  done
  if command -v pyenv >/dev/null 2>&1; then
    log "installing Python 3.12 with pyenv"
    pyenv install -s 3.12.1 >&2 && echo "$HOME/.pyenv/versions/3.12.1/bin/python3.12" && return 0
  fi
  return 1
}
PY=$(find_python) || { log "error: Python 3.12 not found. Install it (pyenv install 3.12.1, or apt/python.org) or set UNISKILL_PYTHON=/path/to/python3.12"; exit 1; }

# --- 3. The virtualenv outside the clone --------------------------------------------------
HASH=$(cat requirements.lock overrides.txt | sha256sum | cut -c1-16)
ROOT=${UNISKILL_VENV_ROOT:-$HOME/.cache/uniskill-data/venvs}
VENV="$ROOT/py312-$HASH"
STAMP="$VENV/.uniskill-locked"
mkdir -p "$ROOT"

if [ ! -f "$STAMP" ]; then
  # Build under a temporary name and rename when complete, so a killed install never leaves
  # a venv that looks ready. (A venv is not relocatable, so the final path is fixed up front
  # and guarded by a lock instead.)
  exec 9>"$VENV.lock"
  flock 9
  if [ ! -f "$STAMP" ]; then
    log "creating virtualenv $VENV (first run on this machine: torch alone is ~3.5 GB, a few minutes)"
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-cache-dir "uv==0.13.14"
    "$VENV/bin/uv" pip sync --python "$VENV/bin/python" --require-hashes requirements.lock
    touch "$STAMP"
  fi
  flock -u 9
fi

# Bytecode, compiled once into the shared env. Where PYTHONDONTWRITEBYTECODE is set (it is on
# some CI images) Python never writes .pyc files itself, so every fresh interpreter (each build
# worker, each test subprocess) would recompile torch and friends from source: ~40 s each.
if [ ! -f "$VENV/.uniskill-bytecode" ]; then
  exec 9>"$VENV.lock"
  flock 9
  if [ ! -f "$VENV/.uniskill-bytecode" ]; then
    log "compiling the shared environment's bytecode once (a few minutes)"
    "$VENV/bin/python" -m compileall -q -j 0 "$VENV"/lib/python3.12/site-packages >/dev/null 2>&1 || true
    touch "$VENV/.uniskill-bytecode"
  fi
  flock -u 9
fi

# Earlier versions installed the package itself into the shared env (editable); drop that.
if ls "$VENV"/lib/python3.12/site-packages/__editable__*uniskill_data* >/dev/null 2>&1; then
  "$VENV/bin/uv" pip uninstall -q --python "$VENV/bin/python" uniskill-data >&2 || true
fi

# --- 4. This clone's .venv: a thin overlay on the shared environment ----------------------
# The shared venv holds the locked dependencies only; `.venv` is a tiny per-clone venv whose
# site-packages pulls in the shared one (a .pth running site.addsitedir) and this clone's source
# (a path .pth), so two clones on one machine never fight over an editable install.
OVERLAY_ID="3 $HASH $(pwd)"  # bump the leading number when the overlay layout changes
if [ ! -f .venv/.uniskill-overlay ] || [ "$(cat .venv/.uniskill-overlay)" != "$OVERLAY_ID" ]; then
  rm -rf .venv.tmp
  "$PY" -m venv --without-pip .venv.tmp
  SITE=$(echo .venv.tmp/lib/python3.12/site-packages)
  SHARED_SITE="$VENV/lib/python3.12/site-packages"
  echo "import site; site.addsitedir('$SHARED_SITE')" > "$SITE/00_uniskill_shared_env.pth"
  pwd > "$SITE/uniskill_data_clone.pth"
  # training/ is a folder of trainers whose package is uniskill_training (never a plain `training`).
  echo "$(pwd)/training" >> "$SITE/uniskill_data_clone.pth"
  # The guard matters: build workers are spawned processes that re-import the main module.
  cat > .venv.tmp/bin/uniskill-data <<PYEOF
#!$(pwd)/.venv/bin/python
import sys

from uniskill_data.cli import main

if __name__ == "__main__":
    sys.exit(main())
PYEOF
  chmod +x .venv.tmp/bin/uniskill-data
  # The shared env's other tools (rerun, uv, ...) run from there, with their own interpreter.
  for tool in "$VENV"/bin/*; do
    name=$(basename "$tool")
    case "$name" in python*|activate*|pip*|uniskill-data|Activate*) continue ;; esac
    [ -e ".venv.tmp/bin/$name" ] || ln -s "$tool" ".venv.tmp/bin/$name"
  done
  echo "$OVERLAY_ID" > .venv.tmp/.uniskill-overlay
  rm -rf .venv
  mv .venv.tmp .venv
fi
log "ready: .venv (this clone) on $VENV"
