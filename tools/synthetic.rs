//! A deterministic synthetic airborne scan, shared by tests, benches and the README sample (included with
//! `#[path]`, so it is not part of any crate's API).
//!
//! Ground is a gently rolling surface over a `side × side` metre square at UTM-like offsets, with a flat-roofed
//! building in the middle; every point has intensity, returns, classification (2 ground, 6 building), GPS time,
//! scan angle, point source id and RGB, so every LAS point format 3 field is exercised.
#![allow(dead_code)]

use std::path::Path;

/// splitmix64: tiny, deterministic, good enough for test data.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// The scan's points, in acquisition order.
pub fn scan_points(n: usize, seed: u64) -> Vec<las::Point> {
    scan_iter(n, seed).collect()
}

/// [`scan_points`] one at a time, for scans larger than memory.
pub fn scan_iter(n: usize, seed: u64) -> impl Iterator<Item = las::Point> {
    let mut rng = Rng::new(seed);
    let side = (n as f64).sqrt() * 0.5; // two points per square metre
    let (ox, oy) = (500_000.0, 4_100_000.0);
    (0..n).map(move |i| {
        let x = rng.uniform() * side;
        let y = rng.uniform() * side;
        let ground = 100.0 + 2.0 * (x * 0.05).sin() + 1.5 * (y * 0.07).cos();
        let in_building = (x - side * 0.5).abs() < side * 0.1 && (y - side * 0.5).abs() < side * 0.15;
        let z = if in_building { ground + 8.0 } else { ground } + (rng.uniform() - 0.5) * 0.05;
        let class = if in_building { 6 } else { 2 };
        let shade = ((z - 95.0) * 4000.0).clamp(0.0, 65535.0) as u16;
        las::Point {
            x: ((ox + x) * 100.0).round() / 100.0,
            y: ((oy + y) * 100.0).round() / 100.0,
            z: (z * 100.0).round() / 100.0,
            intensity: (rng.next_u64() % 4096) as u16,
            return_number: 1,
            number_of_returns: 1,
            classification: las::point::Classification::new(class).expect("valid class"),
            scan_angle: ((rng.next_u64() % 41) as f32) - 20.0,
            point_source_id: 7,
            gps_time: Some(300_000.0 + i as f64 * 1e-5),
            color: Some(las::Color {
                red: shade,
                green: shade / 2,
                blue: 65535 - shade,
            }),
            ..Default::default()
        }
    })
}

/// Writes the scan as LAS 1.2 point format 3 (LAZ when `path` ends in `.laz`).
pub fn write_scan(path: &Path, n: usize, seed: u64) {
    write_points(path, scan_points(n, seed));
}

/// The scan with `fraction` of its points turned into outliers, as real scans have them: low points (multipath,
/// below the ground) and high points (birds, haze), 3–30 m off the surface, classification 1 (unclassified).
pub fn noisy_scan_points(n: usize, seed: u64, fraction: f64) -> Vec<las::Point> {
    noisy_scan_iter(n, seed, fraction).collect()
}

/// [`noisy_scan_points`] one at a time.
pub fn noisy_scan_iter(n: usize, seed: u64, fraction: f64) -> impl Iterator<Item = las::Point> {
    let mut rng = Rng::new(seed ^ 0x0071_1E25);
    scan_iter(n, seed).map(move |mut p| {
        if rng.uniform() < fraction {
            let off = 3.0 + 27.0 * rng.uniform();
            p.z += if rng.uniform() < 0.5 { -off } else { off };
            p.z = (p.z * 100.0).round() / 100.0;
            p.classification = las::point::Classification::new(1).expect("valid class");
        }
        p
    })
}

/// Writes `points` as LAS 1.2 point format 3 (LAZ when `path` ends in `.laz`), always the same bytes for the same
/// points (no creation date).
pub fn write_points(path: &Path, points: impl IntoIterator<Item = las::Point>) {
    try_write_points(path, points).expect("write the scan file");
}

/// [`write_points`], returning the writer's error (for a command writing where its user said).
pub fn try_write_points(path: &Path, points: impl IntoIterator<Item = las::Point>) -> las::Result<()> {
    let mut builder = las::Builder::from((1, 2));
    builder.point_format = las::point::Format::new(3)?;
    builder.point_format.is_compressed = path.extension().is_some_and(|e| e == "laz");
    let t = |offset| las::Transform { scale: 0.01, offset };
    builder.transforms = las::Vector {
        x: t(500_000.0),
        y: t(4_100_000.0),
        z: t(0.0),
    };
    builder.generating_software = "pointclean synthetic".into();
    builder.system_identifier = "synthetic scan".into();
    builder.date = None;
    let header = builder.into_header()?;
    let mut writer = las::Writer::from_path(path, header)?;
    for p in points {
        writer.write_point(p)?;
    }
    writer.close()
}

/// The README's sample: a small classified airborne tile (16 m × 16 m, ~2,600 points) with noisy ground (class 2,
/// σ 12 cm), a flat roof (class 6), four trees whose pulses return two or three times (crown, inside the crown,
/// the ground under it; class 5 above the ground), and eight noise points of class 1: four 3–12 m under the ground,
/// four 15–40 m over the top.
pub fn airborne_sample_points(seed: u64) -> Vec<las::Point> {
    let mut rng = Rng::new(seed);
    let side = 16.0;
    let (ox, oy) = (500_000.0, 4_100_000.0);
    let ground = |x: f64, y: f64| 100.0 + 0.6 * (x * 0.3).sin() + 0.4 * (y * 0.25).cos();
    let roof = |x: f64, y: f64| (1.5..6.5).contains(&x) && (9.0..14.5).contains(&y);
    let trees = [(10.0, 4.0, 9.0), (13.0, 8.0, 11.0), (11.5, 12.5, 8.0), (4.0, 4.0, 10.0)];
    let gauss = |rng: &mut Rng| {
        // Box–Muller.
        let (u, v) = (rng.uniform().max(1e-12), rng.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let mut pts = Vec::new();
    let mut push = |x: f64, y: f64, z: f64, class: u8, r: u8, n: u8, t: usize| {
        let q = |v: f64| (v * 100.0).round() / 100.0;
        pts.push(las::Point {
            x: q(ox + x),
            y: q(oy + y),
            z: q(z),
            intensity: 200 + (t % 300) as u16,
            return_number: r,
            number_of_returns: n,
            classification: las::point::Classification::new(class).expect("valid class"),
            scan_angle: 5.0,
            point_source_id: 7,
            gps_time: Some(300_000.0 + t as f64 * 1e-5),
            color: Some(las::Color {
                red: 30_000,
                green: 30_000,
                blue: 30_000,
            }),
            ..Default::default()
        });
    };
    let mut t = 0;
    for _ in 0..1900 {
        let (x, y) = (rng.uniform() * side, rng.uniform() * side);
        t += 1;
        if roof(x, y) {
            push(x, y, ground(4.0, 11.75) + 6.0 + 0.12 * gauss(&mut rng), 6, 1, 1, t);
        } else {
            push(x, y, ground(x, y) + 0.12 * gauss(&mut rng), 2, 1, 1, t);
        }
    }
    for &(cx, cy, h) in &trees {
        for _ in 0..170 {
            let (a, d) = (rng.uniform() * std::f64::consts::TAU, 2.5 * rng.uniform().sqrt());
            let (x, y) = (cx + d * a.cos(), cy + d * a.sin());
            let top = ground(x, y) + h - 1.5 * (d / 2.5).powi(2);
            let returns = 2 + (rng.next_u64() % 2) as u8;
            t += 1;
            push(x, y, top + 0.1 * gauss(&mut rng), 5, 1, returns, t);
            if returns == 3 {
                push(x, y, top - 1.0 - 3.0 * rng.uniform(), 5, 2, 3, t);
            }
            push(x, y, ground(x, y) + 0.12 * gauss(&mut rng), 2, returns, returns, t);
        }
    }
    for k in 0..8 {
        let (x, y) = (1.0 + rng.uniform() * (side - 2.0), 1.0 + rng.uniform() * (side - 2.0));
        t += 1;
        let z = if k % 2 == 0 {
            ground(x, y) - 3.0 - 9.0 * rng.uniform()
        } else {
            ground(x, y) + 20.0 + 15.0 + 25.0 * rng.uniform()
        };
        push(x, y, z, 1, 1, 1, t);
    }
    pts
}

/// A LAS 1.2 file (point format 1) of a small scan whose pulses return up to 7 times: every tenth point is
/// return 6 of 7 and every tenth (the next) return 7 of 7, as real producers write them. The las crate cannot
/// write such records, so they are written as returns 1 of 1 and their return byte set afterwards.
pub fn write_high_returns(path: &Path) {
    let points: Vec<las::Point> = scan_points(2_000, 7)
        .into_iter()
        .map(|mut p| {
            p.return_number = 1;
            p.number_of_returns = 1;
            p.gps_time = Some(p.gps_time.unwrap_or(0.0));
            p.color = None;
            p
        })
        .collect();
    let mut builder = las::Builder::from((1, 2));
    builder.point_format = las::point::Format::new(1).expect("format 1");
    let t = |offset| las::Transform { scale: 0.01, offset };
    builder.transforms = las::Vector {
        x: t(500_000.0),
        y: t(4_100_000.0),
        z: t(0.0),
    };
    builder.date = None;
    let header = builder.into_header().expect("valid header");
    let n = points.len();
    {
        let mut writer = las::Writer::from_path(path, header).expect("create the file");
        for p in points {
            writer.write_point(p).expect("write a point");
        }
        writer.close().expect("close the file");
    }
    let mut bytes = std::fs::read(path).expect("read it back");
    let start = u32::from_le_bytes(bytes[96..100].try_into().expect("4 bytes")) as usize;
    let rl = u16::from_le_bytes(bytes[105..107].try_into().expect("2 bytes")) as usize;
    for i in 0..n {
        let (r, of) = match i % 10 {
            0 => (6u8, 7u8),
            1 => (7, 7),
            _ => continue,
        };
        bytes[start + i * rl + 14] = r | (of << 3);
    }
    std::fs::write(path, bytes).expect("patch the returns");
}
