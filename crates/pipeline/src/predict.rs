//! One network over a tile's cloud: patch centres drawn by original index, patches cut on the input positions,
//! the dense head's predictions averaged over the patches holding each point, weighted towards their centres.

use std::time::Instant;

use pointclean_model::Head;
use pointclean_spatial::{Cloud, PatchBatch, PatchOptions, PatchShape, SplitMix64, PADDING};

use crate::error::{Error, Result};
use crate::network::Network;
use crate::settings::Settings;
use crate::tile::TileStats;
use crate::Cancel;

/// The default [`Settings::coverage`]: 8 denoiser patches per point and pass; 4 give 0.5–18 % more error on
/// every training shape and level for half the denoiser's patches (`docs/MODELS.md`, heuristics table).
pub const COVERAGE: f64 = 8.0;

/// The default [`Settings::centre_weight`]: a dense denoiser prediction weighs `1 − 0.99·ρ²` in a point's mean
/// (`docs/MODELS.md`, heuristics table).
pub const CENTRE_WEIGHT: f64 = 1.0;

/// The weight of a dense prediction at `q` (patch coordinates: offset from the centre over the patch radius) in
/// a point's mean over its patches: `(1 − 0.99·ρ²)^power`, ρ = |q| capped at 1 (a member's current position can
/// have drifted past the ball its membership was drawn in); exactly 1 for `power` 0, 0.01^power at the rim.
fn centre_weight(q: &[f32], power: f64) -> f64 {
    if power == 0.0 {
        return 1.0;
    }
    let rho2 = q.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>().min(1.0);
    let w = 1.0 - 0.99 * rho2;
    if power == 1.0 {
        w
    } else {
        w.powf(power)
    }
}

/// Is the point with original index `original` a patch centre of `pass` (probability `fraction`)?
fn is_centre(seed: u64, pass: u64, original: u64, fraction: f64) -> bool {
    let mut rng =
        SplitMix64::new(seed ^ pass.wrapping_mul(0xA24B_AED4_963E_E407) ^ original.wrapping_mul(0x9FB2_1C65_1E98_DF25));
    rng.uniform() < fraction
}

/// One network over the cloud: returns `outputs` values per cloud point, meaningful where `need`.
///
/// Patch members are found on the cloud's (input) positions, their coordinates read from `cur`. The patch
/// centred on point `c` is a ball of `scales[c]` times the radius (`None`: the radius). The denoiser's
/// displacements are returned in radii of `s.radius` (each patch's prediction times its own scale), the
/// classifier's probabilities as they are.
#[allow(clippy::too_many_arguments)]
pub(crate) fn predict(
    net: &Network,
    cloud: &Cloud,
    cur: &[[f64; 3]],
    dist: &[f64],
    need: &[bool],
    scales: Option<&[f64]>,
    margin: f64,
    pass: u64,
    s: &Settings,
    cancel: &Cancel,
    stats: &mut TileStats,
) -> Result<Vec<f32>> {
    let n = cloud.len();
    let config = net.config();
    let outs = config.outputs();
    let np = config.points;
    let r = s.radius;
    let eps = 1e-9 * r;
    let original = cloud.original();
    let options = PatchOptions {
        points: np,
        shape: PatchShape::Ball { radius: r },
        seed: s.seed ^ pass.wrapping_mul(0x6A09_E667_F3BC_C909),
    };
    let by_original = |mut v: Vec<u32>| {
        v.sort_unstable_by_key(|&i| original[i as usize]);
        v
    };
    // Per point: the weighted sum of its predictions and the sum of their weights.
    let mut sum = vec![0f64; n * outs];
    let mut weight = vec![0f64; n];
    let mut batch = PatchBatch::default();
    let scale_of = |c: u32| scales.map_or(1.0, |v| v[c as usize]);
    // Dense heads: patches per point, and the power of the centre weight (the denoiser's alone).
    let (coverage, power, denoise) = match net.stage() {
        pointclean_model::Stage::Outliers => (s.outlier_coverage, 0.0, false),
        pointclean_model::Stage::Denoise => (s.coverage, s.centre_weight, true),
    };
    let run = |centres: &[u32],
               own: bool,
               sum: &mut [f64],
               weight: &mut [f64],
               stats: &mut TileStats,
               batch: &mut PatchBatch|
     -> Result<()> {
        let mut radii = Vec::with_capacity(net.batch());
        for chunk in centres.chunks(net.batch()) {
            cancel.check()?;
            let t = Instant::now();
            radii.clear();
            radii.extend(chunk.iter().map(|&c| r * scale_of(c)));
            cloud.ball_patches(chunk, &radii, &options, s.threads, batch);
            for (p, &c) in chunk.iter().enumerate() {
                let rows = &mut batch.members[p * np..(p + 1) * np];
                if own && !rows.contains(&c) {
                    // A point's own patch always holds it (the subsample may have drawn it out).
                    rows[np - 1] = c;
                    batch.counts[p] = batch.counts[p].max(np as u32);
                }
                let (cc, rp) = (cur[c as usize], batch.scale[p]);
                for row in 0..np {
                    let m = batch.members[p * np + row];
                    let o = (p * np + row) * 3;
                    if m == PADDING {
                        batch.xyz[o..o + 3].fill(0.0);
                        continue;
                    }
                    let q = cur[m as usize];
                    for k in 0..3 {
                        batch.xyz[o + k] = ((q[k] - cc[k]) / rp) as f32;
                    }
                }
            }
            // A dense patch holding no point whose prediction is needed is not worth a forward pass: compact
            // the batch to the patches that are (the others' rows would be thrown away).
            let rows = net.rows();
            let mut kept = Vec::with_capacity(chunk.len());
            for p in 0..chunk.len() {
                let members = &batch.members[p * np..(p + 1) * np];
                if own || rows == 1 || members.iter().any(|&m| m != PADDING && need[m as usize]) {
                    let q = kept.len();
                    if q != p {
                        batch.members.copy_within(p * np..(p + 1) * np, q * np);
                        batch.xyz.copy_within(p * np * 3..(p + 1) * np * 3, q * np * 3);
                    }
                    kept.push(chunk[p]);
                }
            }
            stats.patch_seconds += t.elapsed().as_secs_f64();
            if kept.is_empty() {
                continue;
            }
            let t = Instant::now();
            let y = net.predict(&batch.xyz[..kept.len() * np * 3], kept.len(), s.threads);
            let secs = t.elapsed().as_secs_f64();
            if net.stage() == pointclean_model::Stage::Outliers {
                stats.outlier_seconds += secs;
                stats.outlier_patches += kept.len();
            } else {
                stats.denoise_seconds += secs;
                stats.denoise_patches += kept.len();
                stats.denoise_rows += batch.members[..kept.len() * np]
                    .iter()
                    .filter(|&&m| m != PADDING)
                    .count();
            }
            for (p, &c) in kept.iter().enumerate() {
                // The denoiser's displacements in radii of the run: its prediction is in radii of the patch.
                let unit = if denoise { scale_of(c) } else { 1.0 };
                if rows == 1 || own {
                    let row = if rows == 1 {
                        0
                    } else {
                        batch.members[p * np..(p + 1) * np]
                            .iter()
                            .position(|&m| m == c)
                            .expect("own patch holds its centre")
                    };
                    let v = &y[(p * rows + row) * outs..(p * rows + row + 1) * outs];
                    let ci = c as usize;
                    for k in 0..outs {
                        sum[ci * outs + k] += v[k] as f64 * unit;
                    }
                    weight[ci] += 1.0;
                    continue;
                }
                for row in 0..np {
                    let m = batch.members[p * np + row];
                    if m == PADDING || !need[m as usize] {
                        continue;
                    }
                    let v = &y[(p * rows + row) * outs..(p * rows + row + 1) * outs];
                    let w = centre_weight(&batch.xyz[(p * np + row) * 3..(p * np + row + 1) * 3], power);
                    let mi = m as usize;
                    for k in 0..outs {
                        sum[mi * outs + k] += w * v[k] as f64 * unit;
                    }
                    weight[mi] += w;
                }
            }
        }
        Ok(())
    };
    match config.head {
        Head::Center => {
            let centres = by_original((0..n as u32).filter(|&i| need[i as usize]).collect());
            run(&centres, false, &mut sum, &mut weight, stats, &mut batch)?;
        }
        Head::Dense => {
            let fraction = (coverage / np as f64).min(1.0);
            let centres = by_original(
                (0..n as u32)
                    .filter(|&i| {
                        dist[i as usize] <= margin + r + eps && is_centre(s.seed, pass, original[i as usize], fraction)
                    })
                    .collect(),
            );
            run(&centres, false, &mut sum, &mut weight, stats, &mut batch)?;
            let lonely = by_original(
                (0..n as u32)
                    .filter(|&i| need[i as usize] && weight[i as usize] == 0.0)
                    .collect(),
            );
            run(&lonely, true, &mut sum, &mut weight, stats, &mut batch)?;
        }
    }
    let mut out = vec![f32::NAN; n * outs];
    for i in 0..n {
        if need[i] {
            if weight[i] == 0.0 {
                return Err(Error::Internal(format!("point {} got no prediction", original[i])));
            }
            for k in 0..outs {
                out[i * outs + k] = (sum[i * outs + k] / weight[i]) as f32;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::centre_weight;

    #[test]
    fn centre_weights_fall_from_the_centre_to_the_rim_and_power_0_is_the_plain_mean() {
        for q in [[0.0f32, 0.0, 0.0], [0.3, -0.2, 0.1], [1.0, 0.0, 0.0], [0.9, 0.9, 0.9]] {
            assert_eq!(centre_weight(&q, 0.0), 1.0, "{q:?}");
        }
        assert_eq!(centre_weight(&[0.0, 0.0, 0.0], 1.0), 1.0);
        assert!((centre_weight(&[0.0, 0.6, 0.8], 1.0) - 0.01).abs() < 1e-6, "the rim");
        assert!((centre_weight(&[0.5, 0.0, 0.0], 2.0) - (1.0 - 0.99 * 0.25f64).powi(2)).abs() < 1e-12);
        // Past the rim (a member that drifted out of its ball): the rim's weight, never 0 or negative.
        assert_eq!(
            centre_weight(&[2.0, 0.0, 0.0], 1.0),
            centre_weight(&[1.0, 0.0, 0.0], 1.0)
        );
        let mut last = f64::INFINITY;
        for i in 0..=20 {
            let w = centre_weight(&[i as f32 / 20.0, 0.0, 0.0], 1.0);
            assert!(w > 0.0 && w < last, "{i}: {w}");
            last = w;
        }
    }
}
