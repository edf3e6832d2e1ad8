//! Neighbourhoods against brute force, patches' rules and determinism, tiling and halos, spill round trips.

use std::path::Path;

use pointclean_spatial::{
    auto_radius, brute, Bounds, Cloud, GridMode, KnnGrid, Near, PatchBatch, PatchOptions, PatchShape, PointIndex,
    SpillWriter, SplitMix64, Tiling, PADDING,
};

/// Random points, a share of them on an integer lattice (ties) and some exact duplicates.
fn cloud(n: usize, seed: u64, offset: [f64; 3]) -> Vec<[f64; 3]> {
    let mut r = SplitMix64::new(seed);
    let mut v: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            if i % 5 == 0 {
                [0, 1, 2].map(|k| offset[k] + (r.below(8) as f64))
            } else {
                [0, 1, 2].map(|k| offset[k] + r.uniform() * 8.0)
            }
        })
        .collect();
    for i in (0..n).step_by(17) {
        let j = r.below(n as u64) as usize;
        v[i] = v[j];
    }
    v
}

#[test]
fn knn_and_radius_equal_brute_force_with_ties_and_duplicates() {
    let pts64 = cloud(3000, 1, [0.0; 3]);
    let pts32: Vec<[f32; 3]> = pts64.iter().map(|p| p.map(|v| v as f32)).collect();
    let i64_ = PointIndex::new(&pts64);
    let i32_ = PointIndex::new(&pts32);
    let mut out64 = Vec::new();
    let mut out32 = Vec::new();
    for q in pts64
        .iter()
        .step_by(7)
        .chain([[4.0, 4.0, 4.0], [100.0, 0.0, 0.0]].iter())
    {
        let q32 = q.map(|v| v as f32);
        for k in [1, 8, 27, 100] {
            i64_.knn(q, k, None, &mut out64);
            assert_eq!(out64, brute::knn(&pts64, q, k), "f64 knn k={k} at {q:?}");
            i32_.knn(&q32, k, None, &mut out32);
            assert_eq!(out32, brute::knn(&pts32, &q32, k), "f32 knn k={k} at {q:?}");
        }
        for r in [0.0, 0.5, 1.0, 2.0] {
            i64_.within(q, r, &mut out64);
            assert_eq!(out64, brute::within(&pts64, q, r), "f64 within r={r}");
            i32_.within(&q32, r as f32, &mut out32);
            assert_eq!(out32, brute::within(&pts32, &q32, r as f32), "f32 within r={r}");
        }
    }
    // Batches are independent of the thread count.
    let qs: Vec<[f64; 3]> = pts64.iter().step_by(3).copied().collect();
    let one = i64_.batch_knn(&qs, 16, Some(1.5), 1);
    for t in [2, 3, 7] {
        assert!(
            one == i64_.batch_knn(&qs, 16, Some(1.5), t),
            "knn batch with {t} threads"
        );
    }
    let one = i64_.batch_within(&qs, 0.7, 1);
    assert!(one == i64_.batch_within(&qs, 0.7, 3));
    assert_eq!(one.len(), qs.len());
    for (i, q) in qs.iter().enumerate() {
        assert_eq!(one.of(i), &brute::within(&pts64, q, 0.7)[..]);
    }
    // Empty index.
    let empty = PointIndex::<f64>::new(&[]);
    empty.knn(&[0.0; 3], 5, None, &mut out64);
    assert!(out64.is_empty());
}

fn exact_ball(xyz: &[[f64; 3]], orig: &[u64], q: &[f64; 3], r: f64) -> Vec<(f64, u64)> {
    let mut v: Vec<(f64, u64)> = xyz
        .iter()
        .zip(orig)
        .map(|(p, &o)| {
            (
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt(),
                o,
            )
        })
        .filter(|(d, _)| *d <= r)
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    v
}

fn named(c: &Cloud, v: &[Near]) -> Vec<(f64, u64)> {
    v.iter().map(|n| (n.dist, c.original()[n.index as usize])).collect()
}

/// `Cloud::knn` at `q`, uncapped and capped at `cap`, equals the brute-force exact order.
fn assert_knn_exact(c: &Cloud, xyz: &[[f64; 3]], orig: &[u64], q: &[f64; 3], k: usize, cap: f64) {
    let (mut s, mut out) = (Vec::new(), Vec::new());
    c.knn(q, k, None, &mut s, &mut out);
    let mut want = exact_ball(xyz, orig, q, f64::INFINITY);
    want.truncate(k);
    assert_eq!(named(c, &out), want, "k={k} at {q:?}");
    c.knn(q, k, Some(cap), &mut s, &mut out);
    want.retain(|w| w.0 <= cap);
    assert_eq!(named(c, &out), want, "k={k} capped at {q:?}");
}

#[test]
fn cloud_queries_are_exact_at_lidar_offsets() {
    // Coordinates in the millions, neighbourhoods of centimetres: f32 alone could not tell these apart.
    let base = cloud(2000, 2, [0.0; 3]);
    let xyz: Vec<[f64; 3]> = base
        .iter()
        .map(|p| [512_345.0 + p[0] * 0.05, 4_101_234.0 + p[1] * 0.05, 210.0 + p[2] * 0.05])
        .collect();
    let orig: Vec<u64> = (0..xyz.len() as u64).map(|i| i * 3 + 11).collect();
    let c = Cloud::new(xyz.clone(), orig.clone());
    let (mut s, mut out) = (Vec::new(), Vec::new());
    for q in xyz.iter().step_by(11) {
        c.ball(q, 0.06, &mut s, &mut out);
        assert_eq!(named(&c, &out), exact_ball(&xyz, &orig, q, 0.06));
        for k in [1, 10, 100] {
            assert_knn_exact(&c, &xyz, &orig, q, k, 0.03);
        }
    }
}

#[test]
fn patches_follow_the_papers_rules() {
    let xyz = cloud(4000, 3, [1000.0, -50.0, 3.0]);
    let orig: Vec<u64> = (0..4000).collect();
    let c = Cloud::new(xyz.clone(), orig.clone());
    let n = 64;
    let opts = PatchOptions {
        points: n,
        shape: PatchShape::Ball { radius: 1.2 },
        seed: 42,
    };
    let centres: Vec<u32> = (0..4000).step_by(9).collect();
    let mut b = PatchBatch::default();
    c.patches(&centres, &opts, 1, &mut b);
    assert_eq!(b.xyz.len(), centres.len() * n * 3);
    let (mut saw_sub, mut saw_pad) = (false, false);
    for (j, &ci) in centres.iter().enumerate() {
        let ball = exact_ball(&xyz, &orig, &xyz[ci as usize], 1.2);
        let count = b.counts[j] as usize;
        assert_eq!(count, ball.len().min(n));
        saw_sub |= ball.len() > n;
        saw_pad |= ball.len() < n;
        let members = &b.members[j * n..(j + 1) * n];
        let mut seen = std::collections::HashSet::new();
        for (row, &m) in members.iter().enumerate() {
            let got = &b.xyz[(j * n + row) * 3..(j * n + row) * 3 + 3];
            if row >= count {
                assert_eq!(m, PADDING);
                assert_eq!(got, [0.0; 3]);
                continue;
            }
            assert!(seen.insert(m), "a member drawn twice");
            assert!(
                ball.iter().any(|&(_, o)| o == orig[m as usize]),
                "member outside the ball"
            );
            let p = xyz[m as usize];
            let cc = xyz[ci as usize];
            let want = [0, 1, 2].map(|k| ((p[k] - cc[k]) / 1.2) as f32);
            assert_eq!(got, want, "normalisation");
            assert!(got.iter().all(|v| v.abs() <= 1.0));
        }
        // Members are in original-index order.
        assert!(members[..count]
            .windows(2)
            .all(|w| orig[w[0] as usize] < orig[w[1] as usize]));
    }
    assert!(
        saw_sub && saw_pad,
        "the test cloud should exercise both subsampling and padding"
    );
    // Same batch whatever the thread count; another seed draws other subsets.
    for t in [2, 3, 5] {
        let mut bt = PatchBatch::default();
        c.patches(&centres, &opts, t, &mut bt);
        assert!(bt == b, "{t} threads");
    }
    let mut other = PatchBatch::default();
    c.patches(&centres, &PatchOptions { seed: 43, ..opts }, 1, &mut other);
    assert!(other.members != b.members);
    // k-NN patches are scaled by the k-th distance.
    let mut k = PatchBatch::default();
    c.patches(
        &centres[..10],
        &PatchOptions {
            points: 16,
            shape: PatchShape::Knn { k: 16 },
            seed: 1,
        },
        1,
        &mut k,
    );
    for j in 0..10 {
        assert_eq!(k.counts[j], 16);
        let far = (0..16)
            .map(|r| {
                (0..3)
                    .map(|a| (k.xyz[(j * 16 + r) * 3 + a] as f64).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(0.0, f64::max);
        assert!((far - 1.0).abs() < 1e-6, "k-th neighbour at {far}");
    }
}

#[test]
fn ball_patches_cut_each_patch_at_its_own_radius() {
    let xyz = cloud(4000, 3, [1000.0, -50.0, 3.0]);
    let c = Cloud::new(xyz, (0..4000).collect());
    let opts = PatchOptions {
        points: 64,
        shape: PatchShape::Knn { k: 5 },
        seed: 7,
    };
    let centres: Vec<u32> = (0..4000).step_by(13).collect();
    let radii: Vec<f64> = (0..centres.len()).map(|j| 0.4 + 0.8 * (j % 5) as f64 / 4.0).collect();
    let mut b = PatchBatch::default();
    c.ball_patches(&centres, &radii, &opts, 1, &mut b);
    let mut counts = std::collections::BTreeSet::new();
    for (j, (&centre, &radius)) in centres.iter().zip(&radii).enumerate() {
        // The same patch as a ball of that one radius would give.
        let mut one = PatchBatch::default();
        let ball = PatchOptions {
            shape: PatchShape::Ball { radius },
            ..opts
        };
        c.patches(&[centre], &ball, 1, &mut one);
        assert_eq!(b.scale[j], radius);
        assert_eq!(b.counts[j], one.counts[0]);
        assert_eq!(&b.members[j * 64..(j + 1) * 64], &one.members[..]);
        assert_eq!(&b.xyz[j * 64 * 3..(j + 1) * 64 * 3], &one.xyz[..]);
        counts.insert(one.counts[0]);
    }
    assert!(
        counts.len() > 5,
        "the radii should give patches of many sizes: {counts:?}"
    );
    for t in [2, 3] {
        let mut bt = PatchBatch::default();
        c.ball_patches(&centres, &radii, &opts, t, &mut bt);
        assert!(bt == b, "{t} threads");
    }
}

/// A large cloud cuts its ball patches from a grid (a small one from the tree alone): each patch is the one the
/// centre's neighbourhood alone, as a small cloud, gives, at LIDAR offsets with duplicates and lattice ties, for
/// balls narrower than the grid's cells and wider (those go to the tree).
#[test]
fn ball_patches_from_the_grid_are_those_of_the_neighbourhood_alone() {
    let xyz: Vec<[f64; 3]> = cloud(20_000, 4, [0.0; 3])
        .iter()
        .map(|p| [512_345.0 + p[0] * 0.5, 4_101_234.0 + p[1] * 0.5, 210.0 + p[2] * 0.05])
        .collect();
    let orig: Vec<u64> = (0..xyz.len() as u64).map(|i| (i * 7_919) % 20_011).collect();
    let (sub, pad) = assert_grid_patches_are_the_neighbourhoods(&xyz, &orig, 0.12, &[0.4, 0.7, 1.0, 1.3], 61);
    assert!(sub > 10 && pad > 10, "subsampled {sub}, padded {pad}");
}

/// The same on a 1 cm lattice whose points lie on the cells' faces (cells as wide as 5 steps) and balls whose
/// rims pass through lattice points, 1 to 5 steps wide: a ball narrower than a cell reads only the cells it
/// reaches, and those hold every point on its rim.
#[test]
fn ball_patches_from_the_grid_keep_rims_on_cell_faces() {
    let xyz = lattice(45, 300);
    let orig: Vec<u64> = (0..xyz.len() as u64).rev().collect();
    let scales = [0.2, 0.4, 0.6, 0.8, 1.0];
    let (sub, pad) = assert_grid_patches_are_the_neighbourhoods(&xyz, &orig, 0.05, &scales, 7);
    assert!(sub > 10 && pad > 10, "subsampled {sub}, padded {pad}");
}

/// Cuts 32-point ball patches of `r` times `scales` (in turn) around every `step`-th point of the cloud, from its
/// grid, and asserts each equals the patch the centre's neighbourhood within 2 r gives as a small cloud (from
/// the tree); returns how many were subsampled and how many padded.
fn assert_grid_patches_are_the_neighbourhoods(
    xyz: &[[f64; 3]],
    orig: &[u64],
    r: f64,
    scales: &[f64],
    step: usize,
) -> (usize, usize) {
    let big = Cloud::new(xyz.to_vec(), orig.to_vec());
    let n = 32;
    let opts = PatchOptions {
        points: n,
        shape: PatchShape::Ball { radius: r },
        seed: 3,
    };
    let centres: Vec<u32> = (0..xyz.len() as u32).step_by(step).collect();
    let radii: Vec<f64> = (0..centres.len()).map(|j| r * scales[j % scales.len()]).collect();
    let mut b = PatchBatch::default();
    big.ball_patches(&centres, &radii, &opts, 2, &mut b);
    let (mut sub, mut pad) = (0, 0);
    for (j, &c) in centres.iter().enumerate() {
        let near: Vec<usize> = (0..xyz.len())
            .filter(|&i| {
                (0..3)
                    .map(|k| (xyz[i][k] - xyz[c as usize][k]).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    <= 2.0 * r
            })
            .collect();
        assert!(near.len() < 4096, "the neighbourhood should be a small cloud");
        let small = Cloud::new(
            near.iter().map(|&i| xyz[i]).collect(),
            near.iter().map(|&i| orig[i]).collect(),
        );
        let at = near.iter().position(|&i| i == c as usize).unwrap() as u32;
        let mut one = PatchBatch::default();
        small.ball_patches(&[at], &radii[j..=j], &opts, 1, &mut one);
        let named = |batch: &PatchBatch, p: usize, origin: &dyn Fn(u32) -> u64| -> Vec<Option<u64>> {
            batch.members[p * n..(p + 1) * n]
                .iter()
                .map(|&m| (m != PADDING).then(|| origin(m)))
                .collect()
        };
        assert_eq!(
            named(&b, j, &|m| orig[m as usize]),
            named(&one, 0, &|m| orig[near[m as usize]]),
            "centre {c}, radius {}",
            radii[j]
        );
        assert_eq!(&b.xyz[j * n * 3..(j + 1) * n * 3], &one.xyz[..], "centre {c}");
        sub += (b.counts[j] as usize == n) as usize;
        pad += ((b.counts[j] as usize) < n) as usize;
    }
    (sub, pad)
}

fn random_points(n: usize, seed: u64, span: f64, offset: [f64; 3]) -> Vec<[f64; 3]> {
    let mut r = SplitMix64::new(seed);
    (0..n)
        .map(|_| [0, 1, 2].map(|k| offset[k] + r.uniform() * span * if k == 2 { 0.3 } else { 1.0 }))
        .collect()
}

/// Checks core uniqueness and halo membership against brute force.
fn check_tiling(t: &Tiling, xyz: &[[f64; 3]]) {
    let dims = if t.mode() == GridMode::Xy { 2 } else { 3 };
    for p in xyz {
        let cores: Vec<usize> = (0..t.len()).filter(|&id| t.tile_of(p) == id).collect();
        assert_eq!(cores.len(), 1);
    }
    for id in 0..t.len() {
        let core = t.core_bounds(id);
        let neigh = t.neighbours(id);
        for p in xyz {
            let want = t.tile_of(p) != id && core.distance(p, dims) <= t.halo() * (1.0 + 1e-9);
            assert_eq!(t.in_halo(id, p), want);
            if want {
                assert!(
                    neigh.contains(&t.tile_of(p)),
                    "halo point's tile not listed as a neighbour"
                );
            }
        }
    }
}

#[test]
fn tiles_have_exact_cores_and_halos() {
    let xyz = random_points(3000, 4, 100.0, [0.0; 3]);
    let extent = Bounds::of(xyz.iter().copied()).unwrap();
    for (mode, size, halo) in [
        (GridMode::Xy, 17.0, 3.0),
        (GridMode::Xyz, 9.0, 2.5),
        (GridMode::Xy, 5.0, 12.0),
    ] {
        let t = Tiling::new(extent, size, mode, halo).unwrap();
        assert!(t.len() > 1);
        check_tiling(&t, &xyz);
    }
    // Points exactly on borders, all identical, a single point.
    let border: Vec<[f64; 3]> = (0..=10)
        .flat_map(|i| (0..=10).map(move |j| [i as f64 * 10.0, j as f64 * 10.0, 0.0]))
        .collect();
    let t = Tiling::new(Bounds::of(border.iter().copied()).unwrap(), 10.0, GridMode::Xy, 10.0).unwrap();
    check_tiling(&t, &border);
    let same = vec![[5.0, 5.0, 5.0]; 50];
    let t = Tiling::new(Bounds::of(same.iter().copied()).unwrap(), 1.0, GridMode::Xyz, 1.0).unwrap();
    assert_eq!(t.len(), 1);
    check_tiling(&t, &same);
    assert!(Tiling::new(extent, 0.0, GridMode::Xy, 1.0).is_err());
    assert!(
        Tiling::new(extent, 1e-9, GridMode::Xy, 1.0).is_err(),
        "absurd tile counts are refused"
    );
}

#[test]
fn halo_rule_makes_tiled_neighbourhoods_exact() {
    // Core points' radius-r balls and r-capped k-NN, computed inside their tile (core + halo ≥ r), equal the
    // whole cloud's; two different tilings give the same patches.
    let xyz = random_points(6000, 5, 60.0, [600_000.0, 5_000_000.0, 100.0]);
    let orig: Vec<u64> = (0..xyz.len() as u64).collect();
    let whole = Cloud::new(xyz.clone(), orig.clone());
    let r = 2.0;
    let opts = PatchOptions {
        points: 32,
        shape: PatchShape::Ball { radius: r },
        seed: 9,
    };
    let extent = Bounds::of(xyz.iter().copied()).unwrap();
    let mut reference = PatchBatch::default();
    let all: Vec<u32> = (0..xyz.len() as u32).collect();
    whole.patches(&all, &opts, 2, &mut reference);
    let tmp = tempfile::tempdir().unwrap();
    for size in [7.0, 19.0] {
        let tiling = Tiling::new(extent, size, GridMode::Xy, r).unwrap();
        let mut w = SpillWriter::new(tiling, Some(tmp.path()), 1 << 16).unwrap();
        w.extend(&orig, &xyz).unwrap();
        let spill = w.finish().unwrap();
        let mut seen = 0;
        for t in 0..spill.tiling().len() {
            let tile = spill.load(t).unwrap();
            if tile.core == 0 {
                continue;
            }
            let c = tile.cloud();
            let centres: Vec<u32> = (0..tile.core as u32).collect();
            let mut b = PatchBatch::default();
            c.patches(&centres, &opts, 1, &mut b);
            let (mut s, mut out, mut out2) = (Vec::new(), Vec::new(), Vec::new());
            for (j, &g) in tile.original[..tile.core].iter().enumerate() {
                let g = g as usize;
                let n = opts.points;
                assert_eq!(b.counts[j], reference.counts[g]);
                assert_eq!(
                    b.xyz[j * n * 3..(j + 1) * n * 3],
                    reference.xyz[g * n * 3..(g + 1) * n * 3]
                );
                let names: Vec<u64> = b.members[j * n..j * n + b.counts[j] as usize]
                    .iter()
                    .map(|&m| tile.original[m as usize])
                    .collect();
                let want: Vec<u64> = reference.members[g * n..g * n + reference.counts[g] as usize]
                    .iter()
                    .map(|&m| m as u64)
                    .collect();
                assert_eq!(names, want);
                c.knn(&xyz[g], 100, Some(r), &mut s, &mut out);
                whole.knn(&xyz[g], 100, Some(r), &mut s, &mut out2);
                assert_eq!(named(&c, &out), named(&whole, &out2));
                seen += 1;
            }
        }
        assert_eq!(seen, xyz.len());
    }
}

#[test]
fn spill_round_trip_is_bit_exact_and_halos_match_brute_force() {
    let mut xyz = random_points(5000, 6, 200.0, [-1e6, 2e6, 0.0]);
    xyz.extend(vec![[-1e6 + 100.0, 2e6 + 100.0, 5.0]; 20]); // duplicates
    xyz.push([f64::from_bits((-1e6f64 + 50.0).to_bits() + 1), 2e6 + 0.1, 1.0 / 3.0]); // awkward bits
    let orig: Vec<u64> = (0..xyz.len() as u64).map(|i| i * 7 + (1 << 40)).collect();
    let extent = Bounds::of(xyz.iter().copied()).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let tiling = Tiling::new(extent, 23.0, GridMode::Xy, 4.0).unwrap();
    let mut w = SpillWriter::new(tiling.clone(), Some(tmp.path()), 4096).unwrap();
    // Bin in two interleaved halves, as a stream of chunks would.
    w.extend(&orig[..2500], &xyz[..2500]).unwrap();
    w.extend(&orig[2500..], &xyz[2500..]).unwrap();
    let spill = w.finish().unwrap();
    let dir = spill.dir().to_path_buf();
    assert!(dir.is_dir());
    let mut back: Vec<(u64, [u64; 3])> = Vec::new();
    for t in 0..tiling.len() {
        let tile = spill.load(t).unwrap();
        back.extend(
            tile.original[..tile.core]
                .iter()
                .zip(&tile.xyz[..tile.core])
                .map(|(&o, p)| (o, p.map(f64::to_bits))),
        );
        let mut want: Vec<u64> = xyz
            .iter()
            .zip(&orig)
            .filter(|(p, _)| tiling.in_halo(t, p))
            .map(|(_, &o)| o)
            .collect();
        want.sort_unstable();
        let mut halo = tile.original[tile.core..].to_vec();
        halo.sort_unstable();
        assert_eq!(halo, want, "halo of tile {t}");
    }
    back.sort_unstable();
    let mut want: Vec<(u64, [u64; 3])> = orig.iter().zip(&xyz).map(|(&o, p)| (o, p.map(f64::to_bits))).collect();
    want.sort_unstable();
    assert_eq!(back, want, "spill lost or changed a point");
    let (raw, disk) = spill.bytes();
    assert_eq!(raw, 33 * xyz.len() as u64, "index, xyz and a tag byte per point");
    assert!(disk > 0);
    drop(spill);
    assert!(!dir.exists(), "scratch left behind");
    // A writer dropped on error cleans up too.
    let w = SpillWriter::new(tiling, Some(tmp.path()), 4096).unwrap();
    drop(w);
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn halos_match_brute_force_on_a_real_scan() {
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/las/4_6_crop.las");
    let (_, all) = pointclean_io::read_all(&f).unwrap();
    let xyz = all.xyz;
    let extent = Bounds::of(xyz.iter().copied()).unwrap();
    let tiling = Tiling::new(extent, extent.diagonal() / 6.0, GridMode::Xy, extent.diagonal() / 40.0).unwrap();
    let mut w = SpillWriter::new(tiling.clone(), None, 1 << 20).unwrap();
    w.extend(&all.index, &xyz).unwrap();
    let spill = w.finish().unwrap();
    let mut cores = 0;
    for t in 0..tiling.len() {
        let tile = spill.load(t).unwrap();
        cores += tile.core;
        let mut want: Vec<u64> = all
            .index
            .iter()
            .zip(&xyz)
            .filter(|(_, p)| tiling.in_halo(t, p))
            .map(|(&o, _)| o)
            .collect();
        want.sort_unstable();
        let mut halo = tile.original[tile.core..].to_vec();
        halo.sort_unstable();
        assert_eq!(halo, want);
        let dims = 2;
        for p in &tile.xyz[tile.core..] {
            assert!(tiling.core_bounds(t).distance(p, dims) <= tiling.halo() * (1.0 + 1e-9));
        }
    }
    assert_eq!(cores, xyz.len());
}

#[test]
fn auto_radius_finds_the_ball_of_n_points() {
    // A unit-spaced square lattice: a ball of radius r holds about π r² points.
    let side = 200;
    let xyz: Vec<[f64; 3]> = (0..side * side)
        .map(|i| [(i % side) as f64, (i / side) as f64, 0.0])
        .collect();
    let mut r = SplitMix64::new(3);
    let sample: Vec<[f64; 3]> = xyz.iter().filter(|_| r.uniform() < 0.25).copied().collect();
    let fraction = sample.len() as f64 / xyz.len() as f64;
    let est = auto_radius(&sample, fraction, 500, 1).unwrap();
    let want = (500.0 / std::f64::consts::PI).sqrt();
    assert!(
        (est - want).abs() / want < 0.1,
        "auto radius {est}, expected about {want}"
    );
    assert!(auto_radius(&sample[..10], fraction, 500, 1).is_none());
}

#[test]
fn empty_and_single_point_tiles_load() {
    // A cluster in one corner and a lone point in the other: most tiles are empty, one holds a single point.
    let mut xyz = random_points(500, 7, 5.0, [0.0; 3]);
    xyz.push([100.0, 100.0, 0.0]);
    let orig: Vec<u64> = (0..xyz.len() as u64).collect();
    let tiling = Tiling::new(Bounds::of(xyz.iter().copied()).unwrap(), 10.0, GridMode::Xy, 2.0).unwrap();
    let mut w = SpillWriter::new(tiling.clone(), None, 1 << 16).unwrap();
    w.extend(&orig, &xyz).unwrap();
    let spill = w.finish().unwrap();
    let lone = tiling.tile_of(&[100.0, 100.0, 0.0]);
    let t = spill.load(lone).unwrap();
    assert_eq!((t.core, t.len(), t.original.clone()), (1, 1, vec![500]));
    let c = t.cloud();
    let (mut s, mut out) = (Vec::new(), Vec::new());
    c.knn(&[100.0, 100.0, 0.0], 100, None, &mut s, &mut out);
    assert_eq!(out.len(), 1);
    let mut b = PatchBatch::default();
    c.patches(
        &[0],
        &PatchOptions {
            points: 8,
            shape: PatchShape::Ball { radius: 1.0 },
            seed: 1,
        },
        1,
        &mut b,
    );
    assert_eq!(b.counts, [1]);
    let empty = (0..tiling.len()).find(|&i| spill.core_counts()[i] == 0).unwrap();
    let t = spill.load(empty).unwrap();
    assert_eq!(t.core, 0);
    let cloud = t.cloud();
    assert!(cloud.is_empty() || t.core == 0);
}

#[test]
fn planned_tiles_fit_the_memory_budget() {
    use pointclean_spatial::TileBudget;
    let xyz = random_points(20_000, 8, 100.0, [0.0; 3]);
    let extent = Bounds::of(xyz.iter().copied()).unwrap();
    // Room for 2,000 points per tile (core + halo), one worker.
    let budget = TileBudget {
        memory_bytes: 2_000 * 100,
        bytes_per_point: 100,
        workers: 1,
    };
    let tiling = Tiling::plan(extent, xyz.len() as u64, budget, GridMode::Xy, 1.5).unwrap();
    assert!(tiling.len() >= 10, "{} tiles", tiling.len());
    let mut w = SpillWriter::new(tiling.clone(), None, 1 << 16).unwrap();
    w.extend(&(0..xyz.len() as u64).collect::<Vec<_>>(), &xyz).unwrap();
    let spill = w.finish().unwrap();
    let largest = (0..tiling.len()).map(|t| spill.load(t).unwrap().len()).max().unwrap();
    assert!(
        largest <= 2_000 * 3 / 2,
        "largest tile holds {largest} points for a budget of 2000"
    );
    // Two workers halve the room per tile; a generous budget gives one tile.
    let two = Tiling::plan(
        extent,
        xyz.len() as u64,
        TileBudget { workers: 2, ..budget },
        GridMode::Xy,
        1.5,
    )
    .unwrap();
    assert!(two.len() > tiling.len());
    let one = Tiling::plan(
        extent,
        xyz.len() as u64,
        TileBudget {
            memory_bytes: 1 << 30,
            ..budget
        },
        GridMode::Xy,
        1.5,
    )
    .unwrap();
    assert_eq!(one.len(), 1);
}

/// A LAS-like 1 cm lattice, `side` × `side` × 3, at projected coordinates, its first `twice` points twice.
fn lattice(side: usize, twice: usize) -> Vec<[f64; 3]> {
    let mut xyz = Vec::new();
    for i in 0..side {
        for j in 0..side {
            for l in 0..3 {
                xyz.push([
                    612_000.0 + i as f64 * 0.01,
                    4_200_000.0 + j as f64 * 0.01,
                    35.0 + l as f64 * 0.01,
                ]);
            }
        }
    }
    xyz.extend_from_within(0..twice);
    xyz
}

/// `KnnGrid::knn` at `q`, uncapped and capped at `cap`, equals `Cloud::knn` and the brute-force exact order.
fn assert_grid_exact(g: &KnnGrid, c: &Cloud, xyz: &[[f64; 3]], orig: &[u64], q: &[f64; 3], k: usize, cap: f64) {
    let (mut s, mut out, mut tree) = (Vec::new(), Vec::new(), Vec::new());
    for cap in [None, Some(cap)] {
        g.knn(q, k, cap, &mut s, &mut out);
        c.knn(q, k, cap, &mut s, &mut tree);
        let mut want = exact_ball(xyz, orig, q, cap.unwrap_or(f64::INFINITY));
        want.truncate(k);
        assert_eq!(named(c, &out), want, "k={k} cap {cap:?} at {q:?}");
        assert_eq!(out, tree, "k={k} cap {cap:?} at {q:?}");
    }
}

#[test]
fn knn_grid_answers_as_the_tree_does_on_surfaces_lattices_and_far_queries() {
    // A noisy sphere at LIDAR offsets (the grid settles most queries), a lattice full of ties with duplicates,
    // and queries off the cloud, on its faces and far outside (the tree answers those).
    let mut r = SplitMix64::new(5);
    let mut sphere: Vec<[f64; 3]> = (0..6000)
        .map(|_| {
            let (z, t) = (2.0 * r.uniform() - 1.0, std::f64::consts::TAU * r.uniform());
            let rad = 10.0 + 0.05 * (r.uniform() - 0.5);
            let s = (1.0 - z * z).sqrt();
            [
                512_345.0 + rad * s * t.cos(),
                4_101_234.0 + rad * s * t.sin(),
                210.0 + rad * z,
            ]
        })
        .collect();
    sphere.extend_from_within(0..300);
    let lattice = lattice(30, 200);
    for (xyz, k, cap) in [(sphere, 100, 1.5), (lattice, 26, 0.015)] {
        let orig: Vec<u64> = (0..xyz.len() as u64).rev().collect();
        let c = Cloud::new(xyz.clone(), orig.clone());
        let g = KnnGrid::new(&c, k);
        let far = [xyz[0][0] + 1e3, xyz[0][1], xyz[0][2]];
        let queries: Vec<[f64; 3]> = xyz.iter().step_by(13).copied().chain([far, xyz[1]]).collect();
        for q in &queries {
            for k in [1, k / 2, k, 2 * k] {
                assert_grid_exact(&g, &c, &xyz, &orig, q, k, cap);
            }
        }
        let settled = queries.iter().filter(|q| g.settles(q, k, None)).count();
        assert!(
            settled * 2 > queries.len(),
            "the grid settled {settled} of {} queries",
            queries.len()
        );
        assert!(!g.settles(&far, k, None), "a query far off the grid");
    }
}

#[test]
fn cloud_knn_is_exact_on_a_quantised_grid_full_of_ties() {
    // A LAS-like 1 cm lattice: many neighbours share the k-th distance, so the exact order must fall back to the
    // ball search; duplicates too.
    let xyz = lattice(30, 200);
    let orig: Vec<u64> = (0..xyz.len() as u64).rev().collect();
    let c = Cloud::new(xyz.clone(), orig.clone());
    for q in xyz.iter().step_by(37) {
        for k in [1, 5, 26, 100] {
            assert_knn_exact(&c, &xyz, &orig, q, k, 0.015);
        }
    }
}

#[test]
fn spill_tags_travel_with_their_points_into_core_and_halo() {
    let tmp = tempfile::tempdir().unwrap();
    let n = 2000u64;
    let xyz: Vec<[f64; 3]> = (0..n).map(|i| [(i % 50) as f64, (i / 50) as f64, 0.0]).collect();
    let orig: Vec<u64> = (0..n).collect();
    let tags: Vec<u8> = orig.iter().map(|&i| (i * 37 % 251) as u8).collect();
    let extent = Bounds::of(xyz.iter().copied()).unwrap();
    let tiling = Tiling::new(extent, 10.0, GridMode::Xy, 3.0).unwrap();
    let mut w = SpillWriter::new(tiling.clone(), Some(tmp.path()), 4096).unwrap();
    w.extend_tagged(&orig, &xyz, &tags).unwrap();
    let spill = w.finish().unwrap();
    let mut seen = 0;
    for t in 0..tiling.len() {
        let tile = spill.load(t).unwrap();
        assert_eq!(tile.tag.len(), tile.len());
        for (o, g) in tile.original.iter().zip(&tile.tag) {
            assert_eq!(*g, tags[*o as usize], "tag of point {o}");
        }
        seen += tile.core;
    }
    assert_eq!(seen as u64, n);
}

/// Halo-only points (a neighbouring file's, outside and inside the extent) come back in the halo of exactly the
/// tiles whose halo width reaches them, never in a core; points beyond every halo are dropped.
#[test]
fn halo_only_points_join_exactly_the_halos_that_reach_them() {
    let core_pts = random_points(3000, 8, 100.0, [0.0, 0.0, 0.0]);
    let others = random_points(3000, 9, 160.0, [-30.0, -30.0, 0.0]);
    let extent = Bounds::of(core_pts.iter().copied()).unwrap();
    let halo = 6.0;
    let tiling = Tiling::new(extent, 27.0, GridMode::Xy, halo).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let mut w = SpillWriter::new(tiling.clone(), Some(tmp.path()), 4096).unwrap();
    for (i, p) in core_pts.iter().enumerate() {
        w.push_tagged(i as u64, *p, 1).unwrap();
    }
    for (i, p) in others.iter().enumerate() {
        w.push_halo((1 << 32) + i as u64, *p, 2).unwrap();
    }
    let spill = w.finish().unwrap();
    assert_eq!(spill.core_counts().iter().sum::<u64>(), core_pts.len() as u64);
    for t in 0..tiling.len() {
        let tile = spill.load(t).unwrap();
        assert!(
            tile.original[..tile.core].iter().all(|&o| o < 1 << 32),
            "a halo-only point in a core"
        );
        let core = tiling.core_bounds(t);
        let reach = |p: &[f64; 3]| {
            core.distance(p, 2) <= tiling.halo_reach() && tiling.extent_distance(p) <= tiling.halo_reach()
        };
        let mut want: Vec<u64> = others
            .iter()
            .enumerate()
            .filter(|(_, p)| reach(p))
            .map(|(i, _)| (1 << 32) + i as u64)
            .collect();
        want.extend(
            core_pts
                .iter()
                .enumerate()
                .filter(|(_, p)| tiling.in_halo(t, p))
                .map(|(i, _)| i as u64),
        );
        want.sort_unstable();
        let mut got = tile.original[tile.core..].to_vec();
        got.sort_unstable();
        assert_eq!(got, want, "halo of tile {t}");
        for (k, &o) in tile.original.iter().enumerate() {
            assert_eq!(tile.tag[k], if o < 1 << 32 { 1 } else { 2 });
        }
    }
}
