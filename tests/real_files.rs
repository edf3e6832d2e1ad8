//! Every real LAS/LAZ file of `../shared/data/las` through the binary, one test each: `convert` to LAS and LAZ
//! gives back every record byte for byte, and `clean` with the defaults completes with every point accounted for
//! (on a crop made here for the files too large to clean within CI's time). Ignored, with that reason, where
//! `../shared/data` is absent.

use std::path::{Path, PathBuf};
use std::process::Command;

use pointclean_io::{create, edit, open, Attributes, PointChunk, SinkOptions};

fn shared(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/las")
        .join(file)
}

/// Every record of `path`, raw, in order.
fn records(path: &Path) -> Vec<u8> {
    let mut source = open(path).unwrap();
    let mut chunk = PointChunk::default();
    let mut out = Vec::new();
    while source.read_chunk(1 << 16, &mut chunk).unwrap() > 0 {
        let Attributes::Las(data) = &chunk.attributes else {
            panic!("{}: LAS records", path.display())
        };
        out.extend_from_slice(data.raw_bytes());
    }
    out
}

/// The points of `input` in the XY square around its centre that holds about `points` of them, written to
/// `output` with the input's header and records.
fn crop(input: &Path, output: &Path, points: usize) -> u64 {
    let mut source = open(input).unwrap();
    let header = source.info().las_header.clone().unwrap();
    let b = header.bounds();
    let share = (points as f64 / header.number_of_points().max(1) as f64)
        .min(1.0)
        .sqrt();
    let (cx, cy) = ((b.min.x + b.max.x) / 2.0, (b.min.y + b.max.y) / 2.0);
    let (hx, hy) = ((b.max.x - b.min.x) * share / 2.0, (b.max.y - b.min.y) * share / 2.0);
    let mut sink = create(output, source.info(), &SinkOptions::default()).unwrap();
    let mut chunk = PointChunk::default();
    while source.read_chunk(1 << 16, &mut chunk).unwrap() > 0 {
        let keep: Vec<bool> = chunk
            .xyz
            .iter()
            .map(|p| (p[0] - cx).abs() <= hx && (p[1] - cy).abs() <= hy)
            .collect();
        edit::retain(&mut chunk, &keep).unwrap();
        sink.write_chunk(&chunk).unwrap();
    }
    sink.finish().unwrap()
}

fn pointclean(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_pointclean"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "pointclean {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `convert` round trips and `clean` (on a crop of about `clean_points` where given) of one real file.
fn sweep(file: &str, clean_points: Option<usize>) {
    let input = shared(file);
    let dir = tempfile::tempdir().unwrap();
    let original = records(&input);
    for ext in ["las", "laz"] {
        let out = dir.path().join(format!("converted.{ext}"));
        pointclean(&["convert", input.to_str().unwrap(), out.to_str().unwrap()]);
        assert!(records(&out) == original, "{file} → {ext}: the records differ");
    }
    let cleaned_input = match clean_points {
        Some(n) => {
            let c = dir
                .path()
                .join(format!("crop.{}", if file.ends_with("laz") { "laz" } else { "las" }));
            assert!(crop(&input, &c, n) > 0, "{file}: an empty crop");
            c
        }
        None => input.clone(),
    };
    let n = records(&cleaned_input).len() / records_len(&cleaned_input);
    let out = dir.path().join("cleaned.laz");
    let report = dir.path().join("report.json");
    pointclean(&[
        "clean",
        cleaned_input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["points_in"], n as u64, "{file}: {r}");
    assert_eq!(
        r["points_out"].as_u64().unwrap() + r["removed"].as_u64().unwrap(),
        n as u64,
        "{file}: {r}"
    );
    assert_eq!(
        records(&out).len() / records_len(&out),
        r["points_out"].as_u64().unwrap() as usize
    );
}

fn records_len(path: &Path) -> usize {
    open(path)
        .unwrap()
        .info()
        .las_header
        .as_ref()
        .unwrap()
        .point_format()
        .len() as usize
}

macro_rules! real_file {
    ($test:ident, $file:expr, $clean_points:expr) => {
        #[test]
        #[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
        fn $test() {
            sweep($file, $clean_points);
        }
    };
}

real_file!(file_32_1_472_150_76_laz, "32-1-472-150-76.laz", None);
real_file!(file_4_6_crop_las, "4_6_crop.las", None);
real_file!(file_autzen_trim_las, "autzen_trim.las", None);
real_file!(file_autzen_trim_laz, "autzen_trim.laz", None);
real_file!(file_hexbin_crop_las, "hexbin-crop.las", None);
real_file!(file_lone_star_laz, "lone-star.laz", Some(40_000));
real_file!(file_plane_laz, "plane.laz", None);
real_file!(file_sample_c_las, "sample_c.las", None);
real_file!(file_simple_las, "simple.las", None);
real_file!(file_simple_laz, "simple.laz", None);
real_file!(file_simple1_4_las, "simple1_4.las", None);
real_file!(file_test1_4_las, "test1_4.las", None);
real_file!(file_vegetation_1_3_las, "vegetation_1_3.las", None);
real_file!(file_bcts_1_laz, "bcts/bcts_1.laz", Some(60_000));
real_file!(file_bcts_2_laz, "bcts/bcts_2.laz", Some(60_000));
real_file!(file_bcts_3_laz, "bcts/bcts_3.laz", Some(60_000));
real_file!(file_bcts_4_laz, "bcts/bcts_4.laz", Some(60_000));

/// A new file in `../shared/data/las` gets a test too.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn every_shared_file_has_its_test() {
    let listed = include_str!("real_files.rs");
    let mut missing = Vec::new();
    for dir in [shared(""), shared("bcts")] {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
            if ext == "las" || ext == "laz" {
                let rel = p.strip_prefix(shared("")).unwrap().to_string_lossy().into_owned();
                if !listed.contains(&format!("\"{rel}\"")) {
                    missing.push(rel);
                }
            }
        }
    }
    assert!(missing.is_empty(), "no test for {missing:?}");
}
