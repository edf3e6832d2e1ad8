//! Build script of the crates whose tests read `../shared/data` (the project's real files and shapes): it sets
//! `cfg(shared_data)` where that directory is present, so that those tests run there, and are reported as
//! `ignored, needs ../shared/data` where it is absent (`#[cfg_attr(not(shared_data), ignore = ...)]`) instead of
//! passing without having run. `.ci/run` fails where the data is present and such a test was still ignored.

use std::path::Path;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(shared_data)");
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let data = Path::new(&manifest).join("../../../shared/data");
    println!("cargo::rerun-if-changed={}", data.display());
    if data.is_dir() {
        println!("cargo::rustc-cfg=shared_data");
    }
}
