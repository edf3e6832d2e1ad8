//! The pipeline end to end on generated and real files, with tiny untrained networks (fast, and just as
//! deterministic as trained ones): tiled == untiled, threads don't matter, memory limits force tiles and still
//! match, attributes survive, interrupts leave nothing behind.

#[path = "../../../tools/synthetic.rs"]
mod synthetic;

use std::path::{Path, PathBuf};

use pointclean_io::{read_all, Attributes, PointChunk, SourceInfo};
use pointclean_model::{Config, Head, Stage};
use pointclean_pipeline::{
    clean_file, noise_estimate, CleanOptions, Error, Event, Knot, Network, Networks, OutlierMode, PassSchedule,
    Settings,
};
use pointclean_spatial::RadiusPolicy;

fn tiny(stage: Stage, seed: u64) -> Network {
    Network::untrained(&Config::tiny(stage, Head::Dense), seed).unwrap()
}

fn quiet(_: Event) {}

/// A synthetic scan with outliers, as PLY (float coordinates, so positions compare exactly).
fn scan_ply(dir: &Path, n: usize) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let las = dir.join("scan.las");
    synthetic::write_points(&las, synthetic::noisy_scan_points(n, 11, 0.02));
    let ply = dir.join("scan.ply");
    let mut source = pointclean_io::open(&las).unwrap();
    let mut sink = pointclean_io::create(&ply, source.info(), &Default::default()).unwrap();
    let mut chunk = PointChunk::default();
    while source.read_chunk(1 << 16, &mut chunk).unwrap() > 0 {
        sink.write_chunk(&chunk).unwrap();
    }
    sink.finish().unwrap();
    ply
}

fn options(threads: usize, tile_size: Option<f64>, memory_limit: u64) -> CleanOptions {
    let mut settings = Settings::new(0.0);
    settings.iterations = 3;
    settings.seed = 5;
    CleanOptions {
        outliers: Some(OutlierMode::Classify),
        scores: true,
        settings,
        radius: RadiusPolicy::Absolute(1.5),
        tile_size,
        memory_limit,
        threads,
        ..CleanOptions::default()
    }
}

fn column(info: &SourceInfo, all: &PointChunk, name: &str) -> Vec<f64> {
    let i = info.schema.find(name).unwrap_or_else(|| panic!("no {name}"));
    match &all.attributes {
        Attributes::Columns(c) => c[i].clone(),
        _ => unreachable!("read_all gives columns"),
    }
}

#[test]
fn tiles_threads_and_memory_limits_do_not_change_the_output() {
    let dir = tempfile::tempdir().unwrap();
    let input = scan_ply(dir.path(), 100_000);
    let (o, d) = (tiny(Stage::Outliers, 1), tiny(Stage::Denoise, 2));
    let nets = Networks {
        outliers: Some(&o),
        denoise: Some(&d),
    };
    let run = |name: &str, opts: CleanOptions| {
        let out = dir.path().join(name);
        let report = clean_file(&input, &out, &nets, &opts, &quiet).unwrap();
        assert_eq!(
            report.points_out, 100_000,
            "{name}: every point written (classify mode)"
        );
        (report, read_all(&out).unwrap())
    };
    // An untrained network's probabilities sit on one side of 0.5: threshold at the median of a smaller scan's, so
    // that both decisions occur and the denoiser really has outliers to leave out.
    let pilot_in = scan_ply(&dir.path().join("pilot"), 20_000);
    let mut pilot = options(2, None, 1 << 30);
    pilot.outliers = Some(OutlierMode::Keep);
    let pilot_out = dir.path().join("pilot.ply");
    let nets_o = Networks {
        outliers: Some(&o),
        denoise: None,
    };
    clean_file(&pilot_in, &pilot_out, &nets_o, &pilot, &quiet).unwrap();
    let (pi, pa) = read_all(&pilot_out).unwrap();
    let mut s = column(&pi, &pa, "outlier_score");
    s.sort_by(f64::total_cmp);
    let threshold = s[s.len() / 2] as f32;
    // A pass schedule around the scan's median noise estimate, so that points get anything from 0 to 3 passes,
    // partial ones included, with steps from 1 to 1.5 and patches from 0.5 r to r (blends of the two between),
    // and from none to half of the local jet in their final position.
    let (_, input_points) = read_all(&input).unwrap();
    let m = noise_estimate(&input_points.xyz, 1.5, 2);
    let mut m: Vec<f64> = m.into_iter().map(|e| e.narrow).filter(|v| !v.is_nan()).collect();
    let mid = m.len() / 2;
    let median = *m.select_nth_unstable_by(mid, f64::total_cmp).1 / 1.5;
    let knot = Knot::new;
    let schedule = PassSchedule::from_knots(vec![
        knot(0.5 * median, 0.0, 1.0, 0.5),
        knot(1.5 * median, 3.0, 1.5, 1.0).with_jet(0.5, 64.0),
    ]);
    let options = |threads, tile_size, memory_limit| {
        let mut o = options(threads, tile_size, memory_limit);
        o.settings.threshold = threshold;
        o.settings.schedule = Some(schedule.clone());
        o
    };
    let (whole, (info, a)) = run("whole.ply", options(1, None, 8 << 30));
    assert_eq!(whole.tiles, 1);
    assert!(
        whole.mean_passes > 0.3 && whole.mean_passes < 2.7,
        "{} passes per point: the schedule must vary",
        whole.mean_passes
    );
    let diag = 224.0;
    let outliers = column(&info, &a, "classification")
        .iter()
        .filter(|&&c| c == 7.0)
        .count();
    assert!(
        outliers > 0 && outliers < 100_000,
        "{outliers} outliers: the test must see both decisions"
    );
    let variants = [
        ("tiled.ply", options(1, Some(30.0), 8 << 30)),
        ("tiled-2-threads.ply", options(2, Some(30.0), 8 << 30)),
        ("memory-limited.ply", options(2, None, 16 << 20)),
    ];
    for (name, opts) in variants {
        let (report, (_, b)) = run(name, opts);
        assert!(report.tiles >= 24, "{name}: {} tiles", report.tiles);
        assert_eq!(a.index, b.index);
        for i in 0..a.len() {
            for k in 0..3 {
                let e = (a.xyz[i][k] - b.xyz[i][k]).abs();
                assert!(e <= 1e-6 * diag, "{name}: point {i} axis {k} differs by {e}");
            }
        }
        assert_eq!(
            column(&info, &a, "classification"),
            column(&info, &b, "classification"),
            "{name}: outlier decisions"
        );
        assert_eq!(
            column(&info, &a, "outlier_score"),
            column(&info, &b, "outlier_score"),
            "{name}: scores"
        );
    }
    // A threshold the network passes on about 3 % of the points: the cloud is not crowded, and the noise band
    // keeps the flags that lie in the noise of the surface, tile by tile as on the whole cloud.
    let band = |threads, tile_size| {
        let mut o = options(threads, tile_size, 8 << 30);
        o.settings.threshold = s[s.len() * 97 / 100] as f32;
        o
    };
    let (whole, (_, a)) = run("band.ply", band(1, None));
    let by = &whole.outliers_by;
    assert!(
        by.noise_band > 0 && by.network > 0,
        "the band keeps some flags, not all: {by:?}"
    );
    let (tiled, (_, b)) = run("band-tiled.ply", band(2, Some(30.0)));
    assert_eq!(&tiled.outliers_by, by);
    assert_eq!(
        column(&info, &a, "classification"),
        column(&info, &b, "classification"),
        "band, tiled: outlier decisions"
    );
}

/// `../shared/data/las` (tests that read it are ignored, with that reason, where it is absent).
fn shared_las() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/las")
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn classify_mode_changes_only_coordinates_and_the_class_of_outliers() {
    let las_dir = shared_las();
    let (o, d) = (tiny(Stage::Outliers, 3), tiny(Stage::Denoise, 4));
    let nets = Networks {
        outliers: Some(&o),
        denoise: Some(&d),
    };
    let dir = tempfile::tempdir().unwrap();
    for (name, class, withheld) in [
        ("simple.las", 7, false),
        ("test1_4.las", 18, true),
        ("simple1_4.las", 7, true),
    ] {
        let input = las_dir.join(name);
        let out = dir.path().join(name);
        let mut opts = options(2, None, 1 << 30);
        opts.radius = RadiusPolicy::Auto;
        opts.settings.iterations = 1;
        opts.noise_class = class;
        opts.withheld = withheld;
        opts.scores = false;
        let report = clean_file(&input, &out, &nets, &opts, &quiet).unwrap();
        let read_records = |p: &Path| {
            let mut s = pointclean_io::open(p).unwrap();
            let mut all = Vec::new();
            let mut chunk = PointChunk::default();
            let mut format = None;
            while s.read_chunk(4096, &mut chunk).unwrap() > 0 {
                let Attributes::Las(data) = &chunk.attributes else {
                    panic!("LAS records")
                };
                format = Some(*data.format());
                all.extend_from_slice(data.raw_bytes());
            }
            (all, format.unwrap())
        };
        let (a, format) = read_records(&input);
        let (b, format_b) = read_records(&out);
        assert_eq!(format.to_u8().unwrap(), format_b.to_u8().unwrap());
        let rl = format.len() as usize;
        assert_eq!(a.len(), b.len(), "{name}: same number of records");
        let mut flagged = 0;
        for (i, (ra, rb)) in a.chunks_exact(rl).zip(b.chunks_exact(rl)).enumerate() {
            // Bytes 0..12 are the coordinates; the class lives in byte 15 (formats 0–5) or 16 (6–10).
            let (class_byte, flags_byte) = if format.is_extended { (16, 15) } else { (15, 15) };
            let class_b = if format.is_extended { rb[16] } else { rb[15] & 0x1F };
            let class_a = if format.is_extended { ra[16] } else { ra[15] & 0x1F };
            let outlier = class_b == class && class_a != class;
            for j in 12..rl {
                if outlier && (j == class_byte || j == flags_byte) {
                    continue;
                }
                assert_eq!(ra[j], rb[j], "{name}: point {i} byte {j} changed");
            }
            if outlier {
                flagged += 1;
                if format.is_extended {
                    assert_eq!(rb[15] & !0x04, ra[15] & !0x04, "{name}: only the withheld bit");
                    assert_eq!(rb[15] & 0x04 != 0, withheld || ra[15] & 0x04 != 0);
                } else {
                    assert_eq!(rb[15] & 0x60, ra[15] & 0x60, "{name}: synthetic/key-point bits kept");
                    assert_eq!(rb[15] & 0x80 != 0, withheld || ra[15] & 0x80 != 0);
                }
            } else {
                assert_eq!(
                    ra[class_byte], rb[class_byte],
                    "{name}: point {i}: class of an inlier changed"
                );
            }
        }
        assert_eq!(
            flagged as u64, report.outliers,
            "{name}: every flagged point is an outlier"
        );
        assert_eq!(report.points_out, report.points_in);
    }
}

#[test]
fn remove_mode_drops_exactly_the_outliers_and_keeps_input_order() {
    let dir = tempfile::tempdir().unwrap();
    let input = scan_ply(dir.path(), 20_000);
    let o = tiny(Stage::Outliers, 1);
    let nets = Networks {
        outliers: Some(&o),
        denoise: None,
    };
    let mut opts = options(2, Some(40.0), 1 << 30);
    opts.outliers = Some(OutlierMode::Keep);
    let kept = dir.path().join("kept.ply");
    clean_file(&input, &kept, &nets, &opts, &quiet).unwrap();
    opts.outliers = Some(OutlierMode::Remove);
    let removed = dir.path().join("removed.ply");
    let report = clean_file(&input, &removed, &nets, &opts, &quiet).unwrap();
    let (info, all) = read_all(&kept).unwrap();
    let (_, rest) = read_all(&removed).unwrap();
    let scores = column(&info, &all, "outlier_score");
    let expect: Vec<[f64; 3]> = (0..all.len())
        .filter(|&i| scores[i] <= 0.5)
        .map(|i| all.xyz[i])
        .collect();
    assert_eq!(rest.xyz, expect, "inliers, in input order, unmoved (no denoising)");
    assert_eq!(report.removed + report.points_out, report.points_in);
    assert_eq!(report.removed as usize, all.len() - expect.len());
    assert!(report.removed > 0);
}

#[test]
fn skipped_noise_passes_through_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("scan.las");
    let mut points = synthetic::noisy_scan_points(5_000, 3, 0.0);
    for p in points.iter_mut().step_by(10) {
        p.classification = las::point::Classification::new(7).unwrap();
        p.z += 50.0;
    }
    synthetic::write_points(&las, points.clone());
    let (o, d) = (tiny(Stage::Outliers, 1), tiny(Stage::Denoise, 2));
    let nets = Networks {
        outliers: Some(&o),
        denoise: Some(&d),
    };
    let mut opts = options(2, None, 1 << 30);
    opts.skip_classified = true;
    opts.settings.iterations = 1;
    let out = dir.path().join("out.las");
    let report = clean_file(&las, &out, &nets, &opts, &quiet).unwrap();
    assert_eq!(report.skipped_classified, 500);
    let (_, all) = read_all(&out).unwrap();
    for i in (0..points.len()).step_by(10) {
        assert!((all.xyz[i][2] - points[i].z).abs() < 1e-9, "skipped point {i} moved");
    }
}

#[test]
fn an_interrupted_run_leaves_no_output_and_no_scratch() {
    let dir = tempfile::tempdir().unwrap();
    let input = scan_ply(dir.path(), 20_000);
    let work = dir.path().join("work");
    std::fs::create_dir(&work).unwrap();
    let o = tiny(Stage::Outliers, 1);
    let nets = Networks {
        outliers: Some(&o),
        denoise: None,
    };
    let (cancel, flag) = pointclean_pipeline::Cancel::new();
    let mut opts = options(2, Some(40.0), 1 << 30);
    opts.cancel = cancel;
    let out = work.join("out.ply");
    let stop = |e: Event| {
        if matches!(e, Event::Stage { name: "clean", .. }) {
            flag.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    };
    let r = clean_file(&input, &out, &nets, &opts, &stop);
    assert!(matches!(r, Err(Error::Cancelled)), "{r:?}");
    let left: Vec<_> = std::fs::read_dir(&work).unwrap().collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn the_input_is_never_the_output() {
    let dir = tempfile::tempdir().unwrap();
    let input = scan_ply(dir.path(), 1_000);
    let before = std::fs::read(&input).unwrap();
    let o = tiny(Stage::Outliers, 1);
    let nets = Networks {
        outliers: Some(&o),
        denoise: None,
    };
    let same = dir.path().join(".").join("scan.ply");
    let r = clean_file(&input, &same, &nets, &options(1, None, 1 << 30), &quiet);
    assert!(matches!(r, Err(Error::Options(_))), "{r:?}");
    assert_eq!(std::fs::read(&input).unwrap(), before);
}

#[test]
fn scores_become_a_las_extra_bytes_attribute_and_nothing_else_changes() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("scan.las");
    synthetic::write_points(&las, synthetic::noisy_scan_points(4_000, 8, 0.05));
    let o = tiny(Stage::Outliers, 1);
    let nets = Networks {
        outliers: Some(&o),
        denoise: None,
    };
    let mut opts = options(2, None, 1 << 30);
    opts.outliers = Some(OutlierMode::Keep);
    let out = dir.path().join("scored.las");
    clean_file(&las, &out, &nets, &opts, &quiet).unwrap();
    let (info_in, a) = read_all(&las).unwrap();
    let (info_out, b) = read_all(&out).unwrap();
    assert_eq!(info_out.schema.dims.len(), info_in.schema.dims.len() + 1);
    assert_eq!(info_out.schema.dims.last().unwrap().name, "outlier_score");
    let header = info_out.las_header.as_ref().unwrap();
    assert_eq!(header.point_format().extra_bytes, 4, "one f32 of extra bytes");
    assert_eq!(a.xyz, b.xyz, "keep mode without denoising moves nothing");
    for d in &info_in.schema.dims {
        assert_eq!(
            column(&info_in, &a, &d.name),
            column(&info_out, &b, &d.name),
            "{}",
            d.name
        );
    }
    let scores = column(&info_out, &b, "outlier_score");
    assert!(scores.iter().all(|s| (0.0..=1.0).contains(s)));
    // The LAZ twin carries the same attribute.
    let laz = dir.path().join("scored.laz");
    clean_file(&las, &laz, &nets, &opts, &quiet).unwrap();
    let (info_z, z) = read_all(&laz).unwrap();
    assert_eq!(column(&info_z, &z, "outlier_score"), scores);
}
