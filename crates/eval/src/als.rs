//! Airborne LIDAR: the noise real airborne tiles hold, planted into a clean tile with labels, and the figures a
//! surveyor reads off a cleaned tile (what was classed noise, what moved, the canopy height model).
//!
//! Planted noise ([`plant`]): low points 1–40 m under the local ground (multipath), high points 5–150 m over the
//! local top (birds, haze), half each, as singles and as small clusters of 2–4 points within a metre, at the
//! positions of the survey (each beside a real point drawn at random). "Local" is the lowest and highest real
//! point within [`LOCAL_RADIUS`] in XY.

use std::collections::HashMap;
use std::path::Path;

use pointclean_spatial::SplitMix64;

/// Radius (metres, XY) of the neighbourhood whose lowest and highest points are the local ground and top.
pub const LOCAL_RADIUS: f64 = 5.0;

/// What [`plant`] plants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlsNoiseModel {
    /// Planted points, a fraction of the tile's points (half low, half high).
    pub rate: f64,
    /// Share of the planted points that come in clusters (of 2–4) rather than alone.
    pub clustered: f64,
    /// Depth under the local ground, metres.
    pub low: (f64, f64),
    /// Height over the local top, metres.
    pub high: (f64, f64),
    /// Metres per file unit.
    pub metres_per_unit: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for AlsNoiseModel {
    /// 0.2 % of the points (0.1 % low, 0.1 % high), a third of them in clusters, in a file in metres.
    fn default() -> AlsNoiseModel {
        AlsNoiseModel {
            rate: 0.002,
            clustered: 1.0 / 3.0,
            low: (1.0, 40.0),
            high: (5.0, 150.0),
            metres_per_unit: 1.0,
            seed: 0,
        }
    }
}

/// One planted point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Planted {
    /// Position, file units.
    pub xyz: [f64; 3],
    /// The real point it was planted beside (its record is the template of the planted one).
    pub anchor: usize,
    /// Under the ground (else over the top).
    pub low: bool,
}

/// The lowest and highest z of the real points around any position: per cell of [`LOCAL_RADIUS`], over the 3×3
/// cells around it.
struct Envelope {
    cell: f64,
    range: HashMap<(i64, i64), (f64, f64)>,
}

impl Envelope {
    fn new(xyz: &[[f64; 3]], cell: f64) -> Envelope {
        let mut range: HashMap<(i64, i64), (f64, f64)> = HashMap::new();
        for p in xyz {
            let key = ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
            let e = range.entry(key).or_insert((f64::INFINITY, f64::NEG_INFINITY));
            *e = (e.0.min(p[2]), e.1.max(p[2]));
        }
        Envelope { cell, range }
    }

    fn at(&self, x: f64, y: f64) -> (f64, f64) {
        let (cx, cy) = ((x / self.cell).floor() as i64, (y / self.cell).floor() as i64);
        let mut out = (f64::INFINITY, f64::NEG_INFINITY);
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(&(lo, hi)) = self.range.get(&(cx + dx, cy + dy)) {
                    out = (out.0.min(lo), out.1.max(hi));
                }
            }
        }
        out
    }
}

/// Noise planted into the real tile `xyz` by `model` (none for an empty tile); the same model and tile give the
/// same points.
pub fn plant(xyz: &[[f64; 3]], model: &AlsNoiseModel) -> Vec<Planted> {
    if xyz.is_empty() || model.rate <= 0.0 {
        return Vec::new();
    }
    let m = model.metres_per_unit;
    let envelope = Envelope::new(xyz, LOCAL_RADIUS / m);
    let mut rng = SplitMix64::new(model.seed ^ 0xA150_0153);
    let target = (model.rate * xyz.len() as f64).round() as usize;
    let mut out = Vec::with_capacity(target + 4);
    while out.len() < target {
        let low = out.len() % 2 == 0;
        let size = if rng.uniform() < model.clustered {
            2 + (rng.next_u64() % 3) as usize
        } else {
            1
        };
        let anchor = (rng.next_u64() % xyz.len() as u64) as usize;
        let a = xyz[anchor];
        let (ground, top) = envelope.at(a[0], a[1]);
        let (lo, hi) = if low { model.low } else { model.high };
        let off = (lo + rng.uniform() * (hi - lo)) / m;
        let z = if low { ground - off } else { top + off };
        let centre = [a[0], a[1], z];
        for k in 0..size.min(target - out.len()).max(1) {
            let p = if k == 0 {
                centre
            } else {
                // Within a metre of the cluster's first point, and no nearer the survey than it.
                let d = [0, 1, 2].map(|_| (rng.uniform() * 2.0 - 1.0) / m);
                let dz = if low { -d[2].abs() } else { d[2].abs() };
                [centre[0] + d[0], centre[1] + d[1], centre[2] + dz]
            };
            out.push(Planted { xyz: p, anchor, low });
        }
    }
    out
}

/// The canopy height model: the highest z per `cell` × `cell` square in XY of the points not `excluded`.
pub fn canopy_heights(xyz: &[[f64; 3]], excluded: &[bool], cell: f64) -> HashMap<(i64, i64), f64> {
    let mut top: HashMap<(i64, i64), f64> = HashMap::new();
    for (p, &x) in xyz.iter().zip(excluded) {
        if x {
            continue;
        }
        let key = ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
        let e = top.entry(key).or_insert(f64::NEG_INFINITY);
        *e = e.max(p[2]);
    }
    top
}

/// RMS difference of two canopy height models over the cells both hold, and the number of cells only one holds.
pub fn canopy_change(before: &HashMap<(i64, i64), f64>, after: &HashMap<(i64, i64), f64>) -> (f64, usize) {
    let mut sum = 0.0;
    let mut n = 0usize;
    let mut lost = 0usize;
    for (k, &b) in before {
        match after.get(k) {
            Some(&a) => {
                sum += (a - b).powi(2);
                n += 1;
            }
            None => lost += 1,
        }
    }
    lost += after.keys().filter(|k| !before.contains_key(k)).count();
    ((sum / n.max(1) as f64).sqrt(), lost)
}

/// A top view of a tile, for a surveyor to read at a glance: points coloured by height (grey ramp), the flagged
/// ones drawn over them in red, the moved ones in the `moved` colour ramp (yellow → magenta as the move grows to
/// `max_move` file units). Several panels side by side share one view. PNG.
pub struct TopPanel<'a> {
    /// Points.
    pub xyz: &'a [[f64; 3]],
    /// Flagged as noise.
    pub flagged: &'a [bool],
    /// How far each point moved (0 where it did not).
    pub moved: &'a [f64],
}

/// Writes the panels of [`TopPanel`] side by side to `path`.
pub fn top_view(panels: &[TopPanel], max_move: f64, path: &Path) -> std::io::Result<()> {
    const SIDE: usize = 600;
    let all = panels.iter().flat_map(|p| p.xyz.iter());
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in all {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-12);
    let scale = (SIDE - 20) as f64 / span;
    let width = SIDE * panels.len().max(1);
    let mut rgb = vec![255u8; width * SIDE * 3];
    let mut top = vec![f64::NEG_INFINITY; width * SIDE];
    // Ground-truth z range of the survey (flagged points excluded) for the grey ramp.
    let (zlo, zhi) = panels
        .first()
        .map(|p| {
            p.xyz
                .iter()
                .zip(p.flagged)
                .filter(|(_, &f)| !f)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |r, (q, _)| {
                    (r.0.min(q[2]), r.1.max(q[2]))
                })
        })
        .unwrap_or((0.0, 1.0));
    let mut put = |k: usize, p: &[f64; 3], c: [u8; 3], prio: f64, size: isize| {
        let u = ((p[0] - lo[0]) * scale + 10.0) as isize;
        let v = (SIDE as f64 - 10.0 - (p[1] - lo[1]) * scale) as isize;
        for dy in 0..size {
            for dx in 0..size {
                let (x, y) = (u + dx - size / 2, v + dy - size / 2);
                if x < 0 || y < 0 || x >= SIDE as isize || y >= SIDE as isize {
                    continue;
                }
                let o = y as usize * width + k * SIDE + x as usize;
                if prio >= top[o] {
                    top[o] = prio;
                    rgb[o * 3..o * 3 + 3].copy_from_slice(&c);
                }
            }
        }
    };
    for (k, panel) in panels.iter().enumerate() {
        for (i, p) in panel.xyz.iter().enumerate() {
            let t = ((p[2] - zlo) / (zhi - zlo).max(1e-12)).clamp(0.0, 1.0);
            let g = (60.0 + 170.0 * t) as u8;
            put(k, p, [g, g, g], t, 1);
            let d = panel.moved[i];
            if d > 0.0 {
                let u = (d / max_move.max(1e-30)).clamp(0.0, 1.0);
                let c = [230, (220.0 * (1.0 - u)) as u8, (40.0 + 180.0 * u) as u8];
                put(k, p, c, 2.0 + u, 2);
            }
        }
        for (i, p) in panel.xyz.iter().enumerate() {
            if panel.flagged[i] {
                put(k, p, [220, 20, 20], 10.0, 5);
            }
        }
    }
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, width as u32, SIDE as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let err = |e: png::EncodingError| std::io::Error::other(e.to_string());
    let mut w = enc.write_header().map_err(err)?;
    w.write_image_data(&rgb).map_err(err)?;
    w.finish().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(n: usize) -> Vec<[f64; 3]> {
        (0..n * n)
            .map(|i| [(i % n) as f64, (i / n) as f64, 50.0 + ((i % n) as f64 * 0.1).sin()])
            .collect()
    }

    #[test]
    fn planted_noise_lies_under_the_ground_and_over_the_top() {
        let xyz = flat(60);
        let model = AlsNoiseModel {
            rate: 0.05,
            seed: 3,
            ..AlsNoiseModel::default()
        };
        let planted = plant(&xyz, &model);
        assert_eq!(planted.len(), 180);
        assert_eq!(planted, plant(&xyz, &model), "seeded");
        for p in &planted {
            if p.low {
                assert!(p.xyz[2] < 49.0 - 1.0 + 1e-9, "{p:?}");
            } else {
                assert!(p.xyz[2] > 51.0 + 5.0 - 1e-9, "{p:?}");
            }
        }
        assert!(planted.iter().filter(|p| p.low).count() >= 80);
    }

    #[test]
    fn canopy_change_counts_moved_tops() {
        let xyz = flat(10);
        let none = vec![false; xyz.len()];
        let before = canopy_heights(&xyz, &none, 1.0);
        let mut up = xyz.clone();
        for p in &mut up {
            p[2] += 0.5;
        }
        let (rms, lost) = canopy_change(&before, &canopy_heights(&up, &none, 1.0));
        assert!((rms - 0.5).abs() < 1e-9 && lost == 0);
    }
}
