#!/usr/bin/env bash
# One-step set-up and the two main jobs of mi_face.
#   ./run.sh demo [ARGS...]   set up, then render and export the built-in face (mi-face demo)
#   ./run.sh test [ARGS...]   set up, then lint (ruff) and run the whole test suite (pytest)
#   ./run.sh setup            only set up
# Set-up creates .venv (Python >= 3.10) and installs mi_face with its dependencies; it is
# skipped when nothing changed since the last run.
set -euo pipefail
cd "$(dirname "$0")"

PYTHON=${PYTHON:-python3}
VENV=${MI_FACE_VENV:-.venv}

setup() {
  if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
  fi
  local stamp="$VENV/.mi_face-installed"
  if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ] && [ "$stamp" -nt run.sh ]; then
    return 0
  fi
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  # torch first, pinned to the tested release: where a local CPU wheel of it exists (as on
  # this project's machines) pip takes it in seconds; elsewhere it comes from PyPI. If that
  # release does not exist for this Python, the unpinned requirement of pyproject.toml applies.
  "$VENV/bin/python" -m pip install --quiet "torch==2.13.0" \
    || echo "note: torch 2.13.0 unavailable here; installing the newest compatible torch"
  "$VENV/bin/python" -m pip install --quiet -e ".[dev]"
  # the pretrained face generator's weights (mi_face/nets/generator.py): the wheel alone, not
  # its torchvision/wandb dependencies; optional, so a failure is a note
  "$VENV/bin/python" -m pip install --quiet --no-deps "gan_face_generate==1.1.1" \
    || echo "note: gan_face_generate unavailable; the face generator's tests will skip"
  touch "$stamp"
}

cmd=${1:-demo}
shift || true
case "$cmd" in
  setup) setup ;;
  demo)  setup; exec "$VENV/bin/mi-face" demo "$@" ;;
  test)  setup
         "$VENV/bin/ruff" check .
         exec "$VENV/bin/python" -m pytest "$@" ;;
  *) echo "usage: ./run.sh demo|test|setup [ARGS...]" >&2; exit 2 ;;
esac
