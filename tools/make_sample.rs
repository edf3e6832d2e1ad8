//! Writes the README's sample scan: `cargo run -p pointclean-io --example make_sample -- tests/data/sample_scan.laz`.
//! The file is committed; a CLI test checks that this program still reproduces it byte for byte.

#[path = "synthetic.rs"]
mod synthetic;

/// Points in the shipped sample.
const SAMPLE_POINTS: usize = 1000;
/// Seed of the shipped sample.
const SAMPLE_SEED: u64 = 2026;

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "tests/data/sample_scan.laz".into());
    synthetic::write_scan(std::path::Path::new(&out), SAMPLE_POINTS, SAMPLE_SEED);
    eprintln!("wrote {SAMPLE_POINTS} points to {out}");
}
