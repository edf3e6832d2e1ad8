#!/usr/bin/env bash
# The Python package's tests: builds `pointclean` into a virtual environment (target/python-venv, reused) with
# maturin's development build, then runs its pytest suite against the `pointclean` binary of the same checkout.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
venv=$root/target/python-venv
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "maturin>=1.7,<2" pytest numpy laspy lazrs
# The binary the Rust tests use (built as `cargo test --workspace` builds it: `cargo build -p pointclean-cli`
# alone resolves other features and compiles every dependency a second time).
cargo test --workspace --no-run --quiet
(cd crates/python && VIRTUAL_ENV=$venv PATH=$venv/bin:$PATH maturin develop --quiet)
POINTCLEAN_BIN=$root/target/debug/pointclean "$venv/bin/python" -m pytest -q crates/python/tests
