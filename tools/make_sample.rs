//! Writes the README's sample airborne tile (ground, a roof, trees, a little noise): `cargo run -p pointclean-io --example make_sample -- tests/data/sample_scan.laz`.
//! The file is committed; a CLI test checks that this program still reproduces it byte for byte.

#[path = "synthetic.rs"]
mod synthetic;

/// Seed of the shipped sample.
const SAMPLE_SEED: u64 = 2026;

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "tests/data/sample_scan.laz".into());
    let points = synthetic::airborne_sample_points(SAMPLE_SEED);
    let n = points.len();
    synthetic::write_points(std::path::Path::new(&out), points);
    eprintln!("wrote {n} points to {out}");
}
