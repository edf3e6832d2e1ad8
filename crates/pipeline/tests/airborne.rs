//! Airborne tiles end to end: the noise tests find planted noise, vegetation keeps its coordinates bit for bit,
//! only surfaces move, the report counts each rule, and tiles and threads do not change the output.

#[path = "../../../tools/synthetic.rs"]
mod synthetic;

use std::path::{Path, PathBuf};

use pointclean_io::{Attributes, PointChunk};
use pointclean_model::{Config, Head, Stage};
use pointclean_pipeline::{clean_file, AirborneMode, CleanOptions, Event, Network, Networks, Report};

fn tiny(stage: Stage, seed: u64) -> Network {
    Network::untrained(&Config::tiny(stage, Head::Dense), seed).unwrap()
}

fn quiet(_: Event) {}

/// Every record of a LAS file, raw, in order.
fn records(path: &Path) -> Vec<Vec<u8>> {
    let mut source = pointclean_io::open(path).unwrap();
    let mut chunk = PointChunk::default();
    let mut out = Vec::new();
    while source.read_chunk(1 << 16, &mut chunk).unwrap() > 0 {
        let Attributes::Las(data) = &chunk.attributes else {
            panic!("LAS records")
        };
        let rl = data.record_len();
        out.extend(data.raw_bytes().chunks_exact(rl).map(<[u8]>::to_vec));
    }
    out
}

fn run(input: &Path, out: &Path, options: &CleanOptions) -> Report {
    let (o, d) = (tiny(Stage::Outliers, 1), tiny(Stage::Denoise, 2));
    let nets = Networks {
        outliers: Some(&o),
        denoise: Some(&d),
    };
    clean_file(input, out, &nets, options, &quiet).unwrap()
}

/// The README's sample with its ground noise raised to 25 cm (the gate opens on any tile that noisy), written
/// with `class` replacing every class where given.
fn tile(dir: &Path, class: Option<u8>) -> (PathBuf, Vec<las::Point>) {
    let mut points = synthetic::airborne_sample_points(2026);
    for (i, p) in points.iter_mut().enumerate() {
        let c = u8::from(p.classification);
        if c == 2 || c == 6 {
            p.z += 0.13 * if i % 2 == 0 { 1.0 } else { -1.0 };
        }
        if let Some(c) = class {
            p.classification = las::point::Classification::new(c).unwrap();
        }
    }
    let path = dir.join(format!(
        "tile-{}.las",
        class.map_or("classified".into(), |c| c.to_string())
    ));
    synthetic::write_points(&path, points.clone());
    (path, points)
}

#[test]
fn a_classified_tile_moves_surfaces_only_and_finds_its_noise() {
    let dir = tempfile::tempdir().unwrap();
    let (input, points) = tile(dir.path(), None);
    let out = dir.path().join("out.las");
    let report = run(&input, &out, &CleanOptions::default());
    let a = report.airborne.as_ref().expect("an airborne tile");
    assert!(a.classified);
    assert_eq!((a.low_noise, a.high_noise), (4, 4), "{a:?}");
    assert!(a.ground_noise.is_some(), "25 cm ground noise passes the gate: {a:?}");
    let (before, after) = (records(&input), records(&out));
    let vegetation: Vec<usize> = (0..points.len())
        .filter(|&i| u8::from(points[i].classification) == 5)
        .collect();
    assert_eq!(
        a.left_by_class as usize,
        vegetation.len() + 8,
        "vegetation and the noise points (class 1)"
    );
    for &i in &vegetation {
        assert_eq!(before[i], after[i], "vegetation point {i} untouched, byte for byte");
    }
    let moved_ground = (0..points.len())
        .filter(|&i| u8::from(points[i].classification) == 2 && before[i][8..12] != after[i][8..12])
        .count();
    assert!(moved_ground > 1000, "ground denoised: {moved_ground}");
    for i in 0..points.len() {
        // Only z (bytes 8..12) and, for noise, the class byte may change.
        assert_eq!(before[i][..8], after[i][..8], "x, y of {i}");
        assert_eq!(before[i][16..], after[i][16..], "the rest of {i}");
    }
    let noise = (0..points.len()).filter(|&i| after[i][15] & 0x1F == 7).count();
    assert_eq!(noise, 8);
    assert!(points[points.len() - 8..]
        .iter()
        .all(|p| u8::from(p.classification) == 1));
    assert!(
        (points.len() - 8..points.len()).all(|i| after[i][15] & 0x1F == 7),
        "the planted eight"
    );
}

#[test]
fn an_unclassified_tile_is_judged_by_returns_and_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let (input, points) = tile(dir.path(), Some(1));
    let out = dir.path().join("out.las");
    let report = run(&input, &out, &CleanOptions::default());
    let a = report.airborne.as_ref().expect("multi-return: airborne");
    assert!(!a.classified);
    let penetrable = points
        .iter()
        .filter(|p| p.number_of_returns > 1 && p.return_number < p.number_of_returns)
        .count();
    assert_eq!(a.left_by_returns as usize, penetrable);
    let (before, after) = (records(&input), records(&out));
    for (i, p) in points.iter().enumerate() {
        if p.number_of_returns > 1 && p.return_number < p.number_of_returns {
            assert_eq!(before[i], after[i], "a return that went on, {i}, untouched");
        }
    }
    assert_eq!((a.low_noise, a.high_noise), (4, 4), "{a:?}");
    // Off: the object path, the networks on every point.
    let off = run(
        &input,
        &dir.path().join("off.las"),
        &CleanOptions {
            airborne: AirborneMode::Off,
            ..CleanOptions::default()
        },
    );
    assert!(off.airborne.is_none());
}

#[test]
fn airborne_output_does_not_depend_on_tiles_or_threads() {
    let dir = tempfile::tempdir().unwrap();
    let (input, _) = tile(dir.path(), None);
    let base = dir.path().join("base.las");
    run(&input, &base, &CleanOptions::default());
    for (name, tile_size, threads) in [
        ("tiled", Some(4.0), 2),
        ("one-thread", None, 1),
        ("tiled-1", Some(7.0), 1),
    ] {
        let out = dir.path().join(format!("{name}.las"));
        let report = run(
            &input,
            &out,
            &CleanOptions {
                tile_size,
                threads,
                ..CleanOptions::default()
            },
        );
        if tile_size.is_some() {
            assert!(report.tiles > 1, "{name}: {} tiles", report.tiles);
        }
        assert!(records(&base) == records(&out), "{name}: the same records");
    }
}
