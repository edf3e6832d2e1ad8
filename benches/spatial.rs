//! Neighbour search (kiddo vs rstar), exact tile queries, patch extraction and spill throughput.
//! `cargo bench -p pointclean-spatial --bench spatial [-- POINTS]` (default 2M points, 2 threads); medians of 3.

use std::time::Instant;

use pointclean_spatial::{
    Bounds, Cloud, GridMode, KnnGrid, PatchBatch, PatchOptions, PatchShape, PointIndex, SpillWriter, SplitMix64, Tiling,
};
use rstar::primitives::GeomWithData;
use rstar::RTree;

/// A scanned-looking surface: a rolling height field over a square, 1 unit = 1 m, ~4 points/m².
fn surface(n: usize) -> Vec<[f64; 3]> {
    let mut r = SplitMix64::new(1);
    let side = (n as f64 / 4.0).sqrt();
    (0..n)
        .map(|_| {
            let (x, y) = (r.uniform() * side, r.uniform() * side);
            [
                x,
                y,
                3.0 * (x * 0.05).sin() + 2.0 * (y * 0.03).cos() + (r.uniform() - 0.5) * 0.05,
            ]
        })
        .collect()
}

fn median3(mut f: impl FnMut() -> f64) -> f64 {
    let mut v = [f(), f(), f()];
    v.sort_by(f64::total_cmp);
    v[1]
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let v = f();
    (v, t.elapsed().as_secs_f64())
}

fn parallel<F: Fn(&[[f32; 3]]) -> usize + Sync>(qs: &[[f32; 3]], threads: usize, f: F) -> usize {
    std::thread::scope(|s| {
        let hs: Vec<_> = qs
            .chunks(qs.len().div_ceil(threads))
            .map(|c| s.spawn(|| f(c)))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).sum()
    })
}

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(2_000_000);
    let threads = 2;
    let mut xyz = surface(n);
    if std::env::args().any(|a| a == "--ordered") {
        // Spatially coherent order (as a scan is): sort by 4 m cells, row-major.
        xyz.sort_by_key(|p| ((p[1] / 4.0) as u64, (p[0] / 4.0) as u64));
    }
    let local: Vec<[f32; 3]> = xyz.iter().map(|p| p.map(|v| v as f32)).collect();
    let mut rng = SplitMix64::new(2);
    let nq = 100_000;
    let queries: Vec<[f32; 3]> = (0..nq).map(|_| local[rng.below(n as u64) as usize]).collect();
    let radius = (100.0 / 4.0 / std::f64::consts::PI).sqrt() as f32; // ~100 points per ball
    println!("{n} points, {nq} queries, {threads} threads, radius {radius:.2} (~100 points), medians of 3");

    let build_k = median3(|| timed(|| PointIndex::new(&local)).1);
    let kd = PointIndex::new(&local);
    let build_r = median3(|| {
        let items: Vec<GeomWithData<[f32; 3], u32>> = local
            .iter()
            .enumerate()
            .map(|(i, p)| GeomWithData::new(*p, i as u32))
            .collect();
        timed(|| RTree::bulk_load(items)).1
    });
    let items: Vec<GeomWithData<[f32; 3], u32>> = local
        .iter()
        .enumerate()
        .map(|(i, p)| GeomWithData::new(*p, i as u32))
        .collect();
    let rt = RTree::bulk_load(items);
    println!(
        "  build: kiddo {:.3} s, rstar {:.3} s ({:.1}x)",
        build_k,
        build_r,
        build_r / build_k
    );

    let kd_radius = median3(|| {
        timed(|| {
            parallel(&queries, threads, |qs| {
                let mut out = Vec::new();
                qs.iter()
                    .map(|q| {
                        kd.within(q, radius, &mut out);
                        out.len()
                    })
                    .sum()
            })
        })
        .1
    });
    let rt_radius = median3(|| {
        timed(|| {
            parallel(&queries, threads, |qs| {
                qs.iter()
                    .map(|q| rt.locate_within_distance(*q, radius * radius).count())
                    .sum()
            })
        })
        .1
    });
    let kd_knn = median3(|| {
        timed(|| {
            parallel(&queries, threads, |qs| {
                let mut out = Vec::new();
                qs.iter()
                    .map(|q| {
                        kd.knn(q, 100, None, &mut out);
                        out.len()
                    })
                    .sum()
            })
        })
        .1
    });
    let rt_knn = median3(|| {
        timed(|| {
            parallel(&queries, threads, |qs| {
                qs.iter().map(|q| rt.nearest_neighbor_iter(q).take(100).count()).sum()
            })
        })
        .1
    });
    let raw_kd = {
        let tree: kiddo::ImmutableKdTree<f32, 3> = kiddo::ImmutableKdTree::new_from_slice(&local).unwrap();
        median3(|| {
            timed(|| {
                parallel(&queries, threads, |qs| {
                    qs.iter()
                        .map(|q| {
                            tree.query(q)
                                .within::<kiddo::SquaredEuclidean<f32>>(radius * radius)
                                .unsorted()
                                .execute()
                                .len()
                        })
                        .sum()
                })
            })
            .1
        })
    };
    let qps = |s: f64| nq as f64 / s / 1e3;
    println!(
        "  radius: kiddo alone (unsorted, no exact check) {:>7.0}k q/s",
        qps(raw_kd)
    );
    println!(
        "  radius: kiddo {:>7.0}k q/s, rstar {:>7.0}k q/s ({:.1}x)",
        qps(kd_radius),
        qps(rt_radius),
        rt_radius / kd_radius
    );
    println!(
        "  kNN-100: kiddo {:>7.0}k q/s, rstar {:>7.0}k q/s ({:.1}x)",
        qps(kd_knn),
        qps(rt_knn),
        rt_knn / kd_knn
    );

    // Exact tile queries and patches, as the pipeline uses them.
    let cloud = Cloud::new(xyz.clone(), (0..n as u64).collect());
    let centres: Vec<u32> = (0..nq).map(|_| rng.below(n as u64) as u32).collect();
    // Median seconds of one exact query per centre, its buffers kept across the queries.
    let per_centre = |query: &dyn Fn(&[f64; 3], &mut Vec<_>, &mut Vec<_>)| {
        median3(|| {
            timed(|| {
                let (mut s, mut o) = (Vec::new(), Vec::new());
                centres
                    .iter()
                    .map(|&c| {
                        query(&xyz[c as usize], &mut s, &mut o);
                        o.len()
                    })
                    .sum::<usize>()
            })
            .1
        })
    };
    let cap = Some(radius as f64 * 2.0);
    let exact_ball = per_centre(&|q, s, o| cloud.ball(q, radius as f64, s, o));
    let exact_knn = per_centre(&|q, s, o| cloud.knn(q, 100, cap, s, o));
    let (grid, grid_build) = timed(|| KnnGrid::new(&cloud, 100));
    let grid_knn = per_centre(&|q, s, o| grid.knn(q, 100, cap, s, o));
    let settled = centres
        .iter()
        .filter(|&&c| grid.settles(&xyz[c as usize], 100, cap))
        .count();
    println!(
        "  exact (Cloud, 1 thread): ball {:.0}k q/s, kNN-100 capped {:.0}k q/s; through a KnnGrid {:.0}k q/s \
         ({:.1}x, {:.1} % settled by the grid, built in {grid_build:.3} s)",
        qps(exact_ball),
        qps(exact_knn),
        qps(grid_knn),
        exact_knn / grid_knn,
        100.0 * settled as f64 / centres.len() as f64
    );
    for (points, per_ball) in [(500usize, 600.0f64), (256, 300.0), (128, 150.0)] {
        let r = (per_ball / 4.0 / std::f64::consts::PI).sqrt();
        let opts = PatchOptions {
            points,
            shape: PatchShape::Ball { radius: r },
            seed: 1,
        };
        let mut batch = PatchBatch::default();
        let secs = median3(|| timed(|| cloud.patches(&centres, &opts, threads, &mut batch)).1);
        println!(
            "  patches N={points} (ball of ~{per_ball} points): {:.0}k patches/s ({threads} threads)",
            qps(secs)
        );
    }

    // Spill: bin all points into tiles, then load every tile with its halo.
    let extent = Bounds::of(xyz.iter().copied()).unwrap();
    let tiling = Tiling::new(extent, extent.diagonal() / 8.0, GridMode::Xy, 10.0).unwrap();
    let mb = (n * 32) as f64 / 1e6;
    let bin = median3(|| {
        timed(|| {
            let mut w = SpillWriter::new(tiling.clone(), None, 64 << 20).unwrap();
            w.extend(&(0..n as u64).collect::<Vec<_>>(), &xyz).unwrap();
            w.finish().unwrap()
        })
        .1
    });
    let mut w = SpillWriter::new(tiling.clone(), None, 64 << 20).unwrap();
    w.extend(&(0..n as u64).collect::<Vec<_>>(), &xyz).unwrap();
    let spill = w.finish().unwrap();
    let (raw, disk) = spill.bytes();
    let load = median3(|| timed(|| (0..tiling.len()).map(|t| spill.load(t).unwrap().len()).sum::<usize>()).1);
    println!(
        "  spill: bin {:.0} MB/s ({:.1} Mpts/s), {} tiles, {:.1}x compression; load core+halo {:.0} MB/s",
        mb / bin,
        n as f64 / bin / 1e6,
        tiling.len(),
        raw as f64 / disk as f64,
        mb / load
    );
}
