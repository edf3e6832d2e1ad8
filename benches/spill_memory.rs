//! Peak memory of binning a large generated cloud (default 20M points) into spill files, streamed in 1M-point
//! chunks as the pipeline reads them. Run under `/usr/bin/time -v` and read "Maximum resident set size":
//! `cargo bench -p pointclean-spatial --bench spill_memory --no-run` then
//! `/usr/bin/time -v target/release/deps/spill_memory-* [POINTS] [BUFFER_MB]`.

use std::time::Instant;

use pointclean_spatial::{Bounds, GridMode, SpillWriter, SplitMix64, Tiling};

fn main() {
    let mut args = std::env::args().skip(1).filter_map(|a| a.parse::<usize>().ok());
    let n = args.next().unwrap_or(20_000_000);
    let buffer_mb = args.next().unwrap_or(64);
    let side = (n as f64 / 4.0).sqrt();
    let extent = Bounds {
        min: [0.0, 0.0, -10.0],
        max: [side, side, 10.0],
    };
    let tiling = Tiling::new(extent, side / 16.0, GridMode::Xy, 5.0).unwrap();
    let t = Instant::now();
    let mut w = SpillWriter::new(tiling.clone(), None, buffer_mb << 20).unwrap();
    let mut rng = SplitMix64::new(1);
    let chunk = 1 << 20;
    let (mut index, mut xyz) = (Vec::with_capacity(chunk), Vec::with_capacity(chunk));
    let mut done = 0;
    while done < n {
        index.clear();
        xyz.clear();
        for i in done..(done + chunk).min(n) {
            let (x, y) = (rng.uniform() * side, rng.uniform() * side);
            index.push(i as u64);
            xyz.push([x, y, (x * 0.05).sin() * 3.0]);
        }
        w.extend(&index, &xyz).unwrap();
        done += index.len();
    }
    let spill = w.finish().unwrap();
    let secs = t.elapsed().as_secs_f64();
    let (raw, disk) = spill.bytes();
    // Load the largest tile with its halo, as one worker would.
    let big = (0..tiling.len()).max_by_key(|&t| spill.core_counts()[t]).unwrap();
    let tile = spill.load(big).unwrap();
    println!(
        "{n} points binned into {} tiles in {secs:.1} s ({:.1} Mpts/s); {:.0} MB of records, {:.0} MB on disk; \
         buffers {buffer_mb} MB; largest tile {} core + {} halo points",
        tiling.len(),
        n as f64 / secs / 1e6,
        raw as f64 / 1e6,
        disk as f64 / 1e6,
        tile.core,
        tile.len() - tile.core
    );
}
