//! SVG plots of a quality report, like the paper's quantitative figures.

use std::path::Path;

use plotters::prelude::*;

use crate::quality::{mean_chamfer, QualityReport};

const COLOURS: [RGBColor; 8] = [
    RGBColor(0, 0, 0),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

fn err(e: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

/// Mean Chamfer (×1e4, log scale) against noise level, one line per method and setting.
pub fn chamfer_vs_noise(report: &QualityReport, path: &Path) -> std::io::Result<()> {
    let means = mean_chamfer(report);
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for (m, s, l, v) in &means {
        let name = if s == "-" || s == "default" {
            m.clone()
        } else {
            format!("{m} {s}")
        };
        match series.iter_mut().find(|x| x.0 == name) {
            Some(x) => x.1.push((l * 100.0, v * 1e4)),
            None => series.push((name, vec![(l * 100.0, v * 1e4)])),
        }
    }
    for s in &mut series {
        s.1.sort_by(|a, b| a.0.total_cmp(&b.0));
        s.1.retain(|p| p.1 > 0.0);
    }
    let xmax = means.iter().map(|m| m.2 * 100.0).fold(0.0, f64::max).max(0.1);
    let ys: Vec<f64> = series.iter().flat_map(|s| s.1.iter().map(|p| p.1)).collect();
    if ys.is_empty() {
        return Err(err("no denoising measurements (with a Chamfer above 0) to plot"));
    }
    let (ymin, ymax) = (
        ys.iter().cloned().fold(f64::INFINITY, f64::min).max(1e-6),
        ys.iter().cloned().fold(0.0, f64::max).max(1e-5),
    );
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Chamfer measure vs noise level (mean over shapes)", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..xmax * 1.05, (ymin * 0.8..ymax * 1.25).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("noise level (% of diagonal)")
        .y_desc("Chamfer ×1e4")
        .draw()
        .map_err(err)?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(err)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}

/// Mean F1 and F2 per outlier method (best setting of each family per kind), as grouped bars.
pub fn outlier_scores(report: &QualityReport, path: &Path) -> std::io::Result<()> {
    let mut bars: Vec<(String, f64, f64)> = Vec::new();
    for kind in ["gaussian", "uniform"] {
        let keys = report.outlier_settings(kind);
        let mean =
            |m: &str, s: &str, f: fn(&crate::quality::OutlierRow) -> f64| report.outlier_mean(kind, m, s, None, f);
        let mut families: Vec<String> = keys.iter().map(|k| k.0.clone()).collect();
        families.dedup();
        for fam in families {
            let best = keys
                .iter()
                .filter(|k| k.0 == fam)
                .max_by(|a, b| mean(&a.0, &a.1, |r| r.f1).total_cmp(&mean(&b.0, &b.1, |r| r.f1)));
            if let Some((m, s)) = best {
                bars.push((format!("{kind}: {m} {s}"), mean(m, s, |r| r.f1), mean(m, s, |r| r.f2)));
            }
        }
    }
    let root = SVGBackend::new(path, (900, 120 + 40 * bars.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let n = bars.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Outlier detection: F1 (blue) and F2 (orange), best setting per method",
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(35)
        .y_label_area_size(260)
        .build_cartesian_2d(0.0..1.0, 0.0..n)
        .map_err(err)?;
    let labels: Vec<String> = bars.iter().map(|b| b.0.clone()).collect();
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(bars.len().max(1))
        .y_label_formatter(&|y| labels.get(*y as usize).cloned().unwrap_or_default())
        .x_desc("score")
        .draw()
        .map_err(err)?;
    for (i, (_, f1, f2)) in bars.iter().enumerate() {
        let y = i as f64;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, y + 0.1), (*f1, y + 0.45)],
                COLOURS[1].filled(),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, y + 0.5), (*f2, y + 0.85)],
                COLOURS[2].filled(),
            )))
            .map_err(err)?;
    }
    root.present().map_err(err)
}

/// One panel of [`error_picture`]: a cloud and each point's error.
pub struct Panel<'a> {
    /// Points.
    pub points: &'a [[f64; 3]],
    /// Error of each point (its distance to the reference).
    pub errors: &'a [f64],
}

/// Blue (0) → yellow (0.5) → red (1).
fn heat(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64, u: f64| (a + (b - a) * u).round() as u8;
    if t < 0.5 {
        let u = t * 2.0;
        [lerp(40.0, 250.0, u), lerp(70.0, 220.0, u), lerp(200.0, 40.0, u)]
    } else {
        let u = (t - 0.5) * 2.0;
        [lerp(250.0, 210.0, u), lerp(220.0, 30.0, u), lerp(40.0, 30.0, u)]
    }
}

/// A PNG of the panels side by side (the same view and scale for all), each point coloured by its error from 0
/// (blue) to `max_error` and beyond (red); a colour bar runs along the bottom. Orthographic view from 35° azimuth,
/// 25° elevation, nearest point wins.
pub fn error_picture(panels: &[Panel], max_error: f64, path: &Path) -> std::io::Result<()> {
    const SIDE: usize = 600;
    const BAR: usize = 24;
    let (yaw, pitch) = (35f64.to_radians(), 25f64.to_radians());
    let view = |p: &[f64; 3]| {
        let x = p[0] * yaw.cos() - p[1] * yaw.sin();
        let y = p[0] * yaw.sin() + p[1] * yaw.cos();
        // Screen x, screen y (up), depth (towards the viewer).
        (
            x,
            p[2] * pitch.cos() - y * pitch.sin(),
            y * pitch.cos() + p[2] * pitch.sin(),
        )
    };
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in panels.iter().flat_map(|pl| pl.points) {
        let (x, y, _) = view(p);
        lo = [lo[0].min(x), lo[1].min(y)];
        hi = [hi[0].max(x), hi[1].max(y)];
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-12);
    let scale = (SIDE as f64 - 20.0) / span;
    // Centre the drawing in its square.
    let pad = [0, 1].map(|k| ((SIDE as f64 - 20.0) - (hi[k] - lo[k]) * scale) / 2.0);
    let width = SIDE * panels.len().max(1);
    let height = SIDE + BAR;
    let mut rgb = vec![255u8; width * height * 3];
    for (k, pl) in panels.iter().enumerate() {
        let mut depth = vec![f64::NEG_INFINITY; SIDE * SIDE];
        for (p, &e) in pl.points.iter().zip(pl.errors) {
            let (x, y, z) = view(p);
            let px = ((x - lo[0]) * scale + 10.0 + pad[0]) as isize;
            let py = (SIDE as f64 - 10.0 - pad[1] - (y - lo[1]) * scale) as isize;
            let c = heat(e / max_error.max(1e-30));
            for dy in 0..2 {
                for dx in 0..2 {
                    let (u, v) = (px + dx, py + dy);
                    if u < 0 || v < 0 || u >= SIDE as isize || v >= SIDE as isize {
                        continue;
                    }
                    let d = &mut depth[v as usize * SIDE + u as usize];
                    if z > *d {
                        *d = z;
                        let o = (v as usize * width + k * SIDE + u as usize) * 3;
                        rgb[o..o + 3].copy_from_slice(&c);
                    }
                }
            }
        }
    }
    for v in SIDE + 6..height - 4 {
        for u in 10..width - 10 {
            let c = heat((u - 10) as f64 / (width - 20) as f64);
            rgb[(v * width + u) * 3..(v * width + u) * 3 + 3].copy_from_slice(&c);
        }
    }
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, width as u32, height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(err)?;
    w.write_image_data(&rgb).map_err(err)?;
    w.finish().map_err(err)
}
