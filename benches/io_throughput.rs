//! Read and write throughput of LAS, LAZ and binary PLY on a generated 2M-point scan, next to the `las` crate's own
//! read rate. `cargo bench -p pointclean-io --bench io_throughput [-- POINTS]`; prints medians of repeated runs.

#[path = "../tools/synthetic.rs"]
mod synthetic;

use std::path::Path;
use std::time::Instant;

use pointclean_io::{create, open, PointChunk, SinkOptions};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median seconds of `runs` calls of `f`, each of which must return the number of points it handled.
fn time(runs: usize, expect: u64, mut f: impl FnMut() -> u64) -> f64 {
    median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                assert_eq!(f(), expect);
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn read_ours(path: &Path) -> u64 {
    let mut s = open(path).unwrap();
    let mut c = PointChunk::default();
    let mut n = 0u64;
    let mut sum = 0.0;
    while s.read_chunk(pointclean_io::DEFAULT_CHUNK_POINTS, &mut c).unwrap() > 0 {
        n += c.len() as u64;
        sum += c.xyz[c.len() - 1][0];
    }
    std::hint::black_box(sum);
    n
}

fn read_las_crate(path: &Path) -> u64 {
    let mut r = las::Reader::from_path(path).unwrap();
    let mut data = las::PointDataBuilder::new().for_header(r.header()).build();
    let mut n = 0u64;
    let mut sum = 0.0;
    loop {
        let got = r
            .fill_points(pointclean_io::DEFAULT_CHUNK_POINTS as u64, &mut data)
            .unwrap();
        if got == 0 {
            break;
        }
        n += got;
        sum += data.x().last().unwrap_or(0.0);
    }
    std::hint::black_box(sum);
    n
}

fn read_las_crate_points(path: &Path) -> u64 {
    let mut r = las::Reader::from_path(path).unwrap();
    let mut n = 0u64;
    let mut sum = 0.0;
    loop {
        let data = r.read_points(pointclean_io::DEFAULT_CHUNK_POINTS as u64).unwrap();
        if data.is_empty() {
            break;
        }
        for p in data.points() {
            sum += p.unwrap().x;
            n += 1;
        }
    }
    std::hint::black_box(sum);
    n
}

fn convert(from: &Path, to: &Path) -> u64 {
    let mut s = open(from).unwrap();
    let mut sink = create(to, s.info(), &SinkOptions::default()).unwrap();
    let mut c = PointChunk::default();
    while s.read_chunk(pointclean_io::DEFAULT_CHUNK_POINTS, &mut c).unwrap() > 0 {
        sink.write_chunk(&c).unwrap();
    }
    sink.finish().unwrap()
}

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(2_000_000);
    let tmp = tempfile::tempdir().unwrap();
    let las_path = tmp.path().join("scan.las");
    let laz_path = tmp.path().join("scan.laz");
    let ply_path = tmp.path().join("scan.ply");
    let xyz_only = tmp.path().join("xyz_only.ply");
    eprintln!("generating {n} points ...");
    synthetic::write_scan(&las_path, n, 1);
    convert(&las_path, &laz_path);
    convert(&las_path, &ply_path);
    // A float xyz-only PLY, the common case for object scans.
    {
        let (info, all) = pointclean_io::read_all(&las_path).unwrap();
        let mut info = info;
        info.schema = pointclean_io::Schema {
            xyz: pointclean_io::ScalarType::F32,
            dims: vec![],
        };
        info.las_header = None;
        let mut chunk = all;
        chunk.attributes = pointclean_io::Attributes::None;
        let mut sink = create(&xyz_only, &info, &SinkOptions::default()).unwrap();
        sink.write_chunk(&chunk).unwrap();
        sink.finish().unwrap();
    }
    let n64 = n as u64;
    let rate = |secs: f64| n as f64 / secs / 1e6;
    let mut rows = Vec::new();
    let crate_las = time(7, n64, || read_las_crate(&las_path));
    let ours_las = time(7, n64, || read_ours(&las_path));
    let crate_points = time(3, n64, || read_las_crate_points(&las_path));
    let crate_laz = time(3, n64, || read_las_crate(&laz_path));
    let ours_laz = time(3, n64, || read_ours(&laz_path));
    let ply_full = time(7, n64, || read_ours(&ply_path));
    let ply_xyz = time(7, n64, || read_ours(&xyz_only));
    rows.push(("read LAS, las crate fill_points", crate_las));
    rows.push(("read LAS, las crate as las::Point", crate_points));
    rows.push(("read LAS, pointclean-io", ours_las));
    rows.push(("read LAZ, las crate fill_points", crate_laz));
    rows.push(("read LAZ, pointclean-io", ours_laz));
    rows.push(("read binary PLY, 16 attributes (memmap)", ply_full));
    rows.push(("read binary PLY, float xyz only (memmap)", ply_xyz));
    let out = tmp.path().join("out");
    rows.push((
        "write LAS (from LAS)",
        time(5, n64, || convert(&las_path, &out.with_extension("las"))),
    ));
    rows.push((
        "write LAZ (from LAS)",
        time(3, n64, || convert(&las_path, &out.with_extension("laz"))),
    ));
    rows.push((
        "write binary PLY (from PLY)",
        time(5, n64, || convert(&ply_path, &out.with_extension("ply"))),
    ));
    println!("{n} points, median seconds and Mpoints/s (reads include decoding xyz to f64):");
    for (name, secs) in &rows {
        println!("  {name:<45} {secs:>8.3} s {:>8.2} Mpts/s", rate(*secs));
    }
    println!(
        "  ours / las crate: LAS {:.0}% of raw fill_points, {:.0}% of las::Point decoding; LAZ {:.0}%",
        100.0 * crate_las / ours_las,
        100.0 * crate_points / ours_las,
        100.0 * crate_laz / ours_laz
    );
}
