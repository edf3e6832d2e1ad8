//! The denoising passes over a tile's kept points: each point's passes, step, patch scale and jet weight from its
//! noise estimate ([`PassSchedule`]), each pass's displacements from the denoiser at the points' scales minus the
//! mean over their inflation neighbours, and the local jet blended into the final positions.

use std::time::Instant;

use pointclean_spatial::{par_map, Cloud, Jet};

use crate::error::Result;
use crate::inflation::{inflation_neighbours, Lists};
use crate::network::Network;
use crate::noise::{noise_estimates, Fits};
use crate::predict::predict;
use crate::reach::Reach;
use crate::schedule::{JET_MAX_POINTS, JET_NEIGHBOURS};
use crate::settings::Settings;
use crate::tile::{TileInput, TileStats};
use crate::Cancel;

/// The kept points being denoised (`members` of the tile, in tile order) on their input positions.
struct Members<'a> {
    /// Tile indices.
    index: &'a [usize],
    cloud: Cloud,
    /// Distance to the core.
    dist: Vec<f64>,
    /// Inflation neighbourhoods (member indices).
    neighbours: Lists,
}

/// What the schedule gives each member.
struct PerPoint {
    passes: Vec<f64>,
    steps: Vec<f64>,
    /// Radius of the denoiser's patches centred on the point, a fraction of r.
    scales: Vec<f64>,
    /// Jet weight and points.
    jets: Vec<(f64, usize)>,
}

/// Denoises the core points among `members` (tile indices of the kept points within the passes' margin) into
/// `pos`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn denoise(
    tile: &TileInput,
    members: &[usize],
    net: &Network,
    s: &Settings,
    reach: &Reach,
    out: Out,
    cancel: &Cancel,
    stats: &mut TileStats,
) -> Result<()> {
    let (r, eps) = (s.radius, 1e-9 * s.radius);
    let t = Instant::now();
    let sub_xyz: Vec<[f64; 3]> = members.iter().map(|&i| tile.xyz[i]).collect();
    let cloud = Cloud::new(sub_xyz.clone(), members.iter().map(|&i| tile.original[i]).collect());
    let dist: Vec<f64> = members.iter().map(|&i| tile.dist[i]).collect();
    let knn_margin = (reach.passes - 1) as f64 * reach.pass * r;
    // The noise estimate of a point that moves reads the lists of its neighbours, up to r further out.
    let list_margin = knn_margin + if s.schedule.is_some() { r } else { 0.0 };
    let neighbours = inflation_neighbours(&cloud, &dist, list_margin + eps, s);
    let m = Members {
        index: members,
        cloud,
        dist,
        neighbours,
    };
    let per = per_point(&m, s, reach, list_margin + eps, knn_margin + eps);
    stats.neighbour_seconds += t.elapsed().as_secs_f64();
    let mut cur = sub_xyz;
    for pass in 1..=reach.passes {
        cancel.check()?;
        if !one_pass(&m, &per, net, s, reach, pass, &mut cur, cancel, stats)? {
            break;
        }
    }
    blend_jets(tile, &m, &per, &cur, s, out, stats);
    Ok(())
}

/// Where [`denoise`] writes each core point's result: its position and its passes.
pub(crate) struct Out<'a> {
    pub pos: &'a mut [[f64; 3]],
    pub passes: &'a mut [f32],
}

/// Each member's passes, step, patch scale and jet from its noise estimate (without a schedule: every pass at
/// the radius, no jet).
fn per_point(m: &Members, s: &Settings, reach: &Reach, fit_margin: f64, margin: f64) -> PerPoint {
    let n = m.index.len();
    let mut per = PerPoint {
        passes: vec![reach.passes as f64; n],
        steps: vec![1.0; n],
        scales: vec![1.0; n],
        jets: vec![(0.0, JET_NEIGHBOURS); n],
    };
    let Some(schedule) = &s.schedule else {
        return per;
    };
    let fits = Fits::of(schedule);
    let noise = noise_estimates(&m.cloud, &m.neighbours, &m.dist, fit_margin, margin, fits, s);
    for (j, &e) in noise.iter().enumerate() {
        let plan = schedule.plan(e, s.radius);
        per.jets[j] = (plan.jet, plan.jet_points);
        per.passes[j] = plan.passes.min(reach.passes as f64);
        per.steps[j] = plan.step;
        per.scales[j] = plan.scale;
    }
    per
}

/// Pass `pass`: moves the members that still move and are within the pass's margin by their inflated
/// displacement times their step; `false` where none moves (the passes are over).
#[allow(clippy::too_many_arguments)]
fn one_pass(
    m: &Members,
    per: &PerPoint,
    net: &Network,
    s: &Settings,
    reach: &Reach,
    pass: usize,
    cur: &mut [[f64; 3]],
    cancel: &Cancel,
    stats: &mut TileStats,
) -> Result<bool> {
    let (r, eps) = (s.radius, 1e-9 * s.radius);
    let m_out = (reach.passes - pass) as f64 * reach.pass * r;
    let done = (pass - 1) as f64;
    let moving: Vec<bool> = (0..cur.len())
        .map(|i| m.dist[i] <= m_out + eps && per.passes[i] > done)
        .collect();
    if !moving.contains(&true) {
        return Ok(false);
    }
    // The displacements the moving points need: their own and their inflation neighbours'; without a schedule,
    // everything within r of the points that move.
    let need: Vec<bool> = if s.schedule.is_some() {
        let mut need = moving.clone();
        for i in (0..cur.len()).filter(|&i| moving[i]) {
            for &j in m.neighbours.of(i) {
                need[j as usize] = true;
            }
        }
        need
    } else {
        m.dist.iter().map(|&d| d <= m_out + r + eps).collect()
    };
    // Each displacement from the patches around the point, each cut at its centre's own scale, in radii.
    let d = predict(
        net,
        &m.cloud,
        cur,
        &m.dist,
        &need,
        Some(&per.scales),
        m_out + r,
        pass as u64,
        s,
        cancel,
        stats,
    )?;
    let t = Instant::now();
    // Inflated: minus the mean displacement of the point's neighbours, in file units.
    let mut shift = vec![[0f64; 3]; cur.len()];
    for i in (0..cur.len()).filter(|&i| moving[i]) {
        let list = m.neighbours.of(i);
        let mut mean = [0f64; 3];
        for &j in list {
            for (c, v) in mean.iter_mut().enumerate() {
                *v += d[j as usize * 3 + c] as f64;
            }
        }
        let inv = 1.0 / list.len().max(1) as f64;
        for c in 0..3 {
            shift[i][c] = (d[i * 3 + c] as f64 - mean[c] * inv) * r;
        }
    }
    stats.neighbour_seconds += t.elapsed().as_secs_f64();
    // In place: a point's new position reads only the displacements, never another point's position.
    for i in (0..cur.len()).filter(|&i| moving[i]) {
        let step = (per.passes[i] - done).min(1.0) * per.steps[i];
        for c in 0..3 {
            cur[i][c] += shift[i][c] * step;
        }
    }
    Ok(true)
}

/// The final positions of the core members: their denoised position `cur` blended with their projection onto
/// the local jet of the input positions within r where the schedule gives one (exact in any tile).
fn blend_jets(
    tile: &TileInput,
    m: &Members,
    per: &PerPoint,
    cur: &[[f64; 3]],
    s: &Settings,
    out: Out,
    stats: &mut TileStats,
) {
    let t = Instant::now();
    let xyz = m.cloud.xyz();
    let jet = par_map(m.index.len(), s.threads, |j| {
        let (w, points) = per.jets[j];
        (w > 0.0 && m.index[j] < tile.core).then(|| {
            let list = m.neighbours.of(j);
            let near = &list[..list.len().min(points)];
            Jet::<JET_MAX_POINTS>::fit(near.iter().map(|&q| xyz[q as usize])).project(xyz[j])
        })
    });
    stats.neighbour_seconds += t.elapsed().as_secs_f64();
    for (j, &i) in m.index.iter().enumerate() {
        if i < tile.core {
            stats.core_passes += per.passes[j];
            out.passes[i] = per.passes[j] as f32;
            let w = per.jets[j].0;
            out.pos[i] = match jet[j] {
                Some(p) => [0, 1, 2].map(|k| (1.0 - w) * cur[j][k] + w * p[k]),
                None => cur[j],
            };
        }
    }
}
