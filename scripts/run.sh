#!/usr/bin/env bash
# One entry point for a fresh machine: creates the virtual environment (outside the clone, so it
# is built once), installs the Python dependencies, builds the wheel, then runs
#   demo [ARGS]  the main job, `fusionservo demo` on the embedded default scene
#   test [ARGS]  lint (clippy, ruff), the documentation site (mkdocs build --strict), every test: cargo test
#                of the Rust crates, then pytest (ARGS go to pytest)
set -euo pipefail
cd "$(dirname "$0")/.."

mode=${1:-}
case "$mode" in
  demo|test) shift ;;
  *) echo "usage: scripts/run.sh demo|test [ARGS...]" >&2; exit 2 ;;
esac

venv=${FUSIONSERVO_VENV:-$HOME/.cache/fusionservo/venv}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/fusionservo/target}

if [ ! -x "$venv/bin/python" ]; then
  echo "creating virtual environment $venv" >&2
  python3 -m venv "$venv"
fi
# shellcheck disable=SC1091
source "$venv/bin/activate"
python -m pip install -q --disable-pip-version-check "maturin>=1.7,<2"
# Builds the abi3 wheel and installs it with every runtime and test dependency (torch is the
# slow one on a bare machine: pip's cache keeps it outside the clone for the next run).
maturin develop --release --extras test -q

if [ "$mode" = demo ]; then
  exec fusionservo demo "$@"
fi
# Lint first: a warning fails the run (clippy on every target, ruff on the Python tree).
cargo clippy --workspace --all-targets -q -- -D warnings
ruff check py tests bench
# The documentation: a broken link, snippet or docstring reference fails the run; built outside the clone.
site=$(mktemp -d)
NO_MKDOCS_2_WARNING=1 mkdocs build --strict --site-dir "$site"  # not -q: it hides the warnings strict counts
rm -rf "$site"
cargo test --workspace --exclude fusionservo-py -q
python -m pytest "$@"
