#!/usr/bin/env bash
# The Python package's tests: its pytest suite run against the extension module and the `pointclean` binary of
# this checkout, in a virtual environment (target/python-venv, reused).
#
# The extension is built by cargo with the whole workspace, as `cargo test --workspace` builds the rest, and laid
# out as the wheel lays it out (maturin's `python-source` with `_native` beside it) in target/python-pkg. Building
# the package crate alone, as maturin does, resolves other features and compiles every dependency a second time
# (~4 of a clean checkout's minutes); `pip install ./crates/python` is the wheel's build.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
venv=$root/target/python-venv
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check pytest numpy laspy lazrs
PYO3_PYTHON=$venv/bin/python cargo build --workspace --all-targets --quiet
pkg=$root/target/python-pkg
rm -rf "$pkg"
mkdir -p "$pkg"
cp -R crates/python/python/pointclean "$pkg/"
cp target/debug/lib_native.so "$pkg/pointclean/_native.abi3.so"
PYTHONPATH=$pkg POINTCLEAN_BIN=$root/target/debug/pointclean "$venv/bin/python" -m pytest -q -p no:cacheprovider crates/python/tests
