//! `pointclean info`: what a file holds, streamed once (bounds and classes are counted, not trusted from headers).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use pointclean_io::{columns, Attributes, PointChunk, SourceInfo};
use serde::Serialize;

use crate::progress::Progress;

#[derive(Serialize)]
struct Report {
    file: PathBuf,
    format: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    version: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    point_format: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    encoding: Option<String>,
    points: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    header_points: Option<u64>,
    bbox: Option<[[f64; 3]; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    scale: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    offset: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    crs: Option<Crs>,
    coordinates: String,
    attributes: Vec<Attribute>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    vlrs: Vec<VlrInfo>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    other_elements: Vec<(String, u64)>,
    #[serde(skip_serializing_if = "Option::is_none")]
    classification: Option<BTreeMap<u8, u64>>,
}

#[derive(Serialize)]
struct Attribute {
    name: String,
    #[serde(rename = "type")]
    ty: String,
}

#[derive(Serialize)]
struct VlrInfo {
    user_id: String,
    record_id: u16,
    description: String,
    bytes: usize,
    extended: bool,
}

#[derive(Serialize, Default)]
struct Crs {
    #[serde(skip_serializing_if = "Option::is_none")]
    wkt: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    epsg_horizontal: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    epsg_vertical: Option<u16>,
}

pub fn run(files: &[PathBuf], json: bool) -> Result<()> {
    let mut reports = Vec::new();
    for f in files {
        let r = describe(f)?;
        if !json {
            print_text(&r);
        }
        reports.push(r);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    }
    Ok(())
}

fn describe(path: &Path) -> Result<Report> {
    let mut source = pointclean_io::open(path)?;
    let info = source.info().clone();
    let class_dim = info.schema.find("classification");
    let mut classes: BTreeMap<u8, u64> = BTreeMap::new();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut count = 0u64;
    let mut chunk = PointChunk::default();
    let progress = Progress::new(&format!("reading {}", path.display()), info.point_count);
    while source.read_chunk(pointclean_io::DEFAULT_CHUNK_POINTS, &mut chunk)? > 0 {
        count += chunk.len() as u64;
        progress.inc(chunk.len() as u64);
        for p in &chunk.xyz {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        match (&chunk.attributes, class_dim) {
            (Attributes::Las(data), _) => {
                for c in data.classification() {
                    *classes.entry(c).or_default() += 1;
                }
            }
            (_, Some(d)) => {
                for &c in &columns(&info, &chunk)?[d] {
                    *classes.entry(c as u8).or_default() += 1;
                }
            }
            _ => {}
        }
    }
    progress.finish();
    Ok(report(
        &info,
        count,
        (count > 0).then_some([lo, hi]),
        (class_dim.is_some()).then_some(classes),
    ))
}

fn report(
    info: &SourceInfo,
    count: u64,
    bbox: Option<[[f64; 3]; 2]>,
    classification: Option<BTreeMap<u8, u64>>,
) -> Report {
    let mut r = Report {
        file: info.path.clone(),
        format: info.format.to_string(),
        version: None,
        point_format: None,
        encoding: None,
        points: count,
        header_points: info.point_count,
        bbox,
        scale: None,
        offset: None,
        crs: None,
        coordinates: info.schema.xyz.to_string(),
        attributes: info
            .schema
            .dims
            .iter()
            .map(|d| Attribute {
                name: d.name.clone(),
                ty: d.ty.to_string(),
            })
            .collect(),
        vlrs: Vec::new(),
        other_elements: Vec::new(),
        classification,
    };
    if let Some(h) = &info.las_header {
        let v = h.version();
        r.version = Some(format!("{}.{}", v.major, v.minor));
        r.point_format = h.point_format().to_u8().ok();
        let t = h.transforms();
        r.scale = Some([t.x.scale, t.y.scale, t.z.scale]);
        r.offset = Some([t.x.offset, t.y.offset, t.z.offset]);
        r.coordinates = "int32 (scaled)".into();
        let mut crs = Crs::default();
        if let Some(wkt) = h.get_wkt_crs_bytes() {
            crs.wkt = Some(String::from_utf8_lossy(wkt).trim_end_matches('\0').to_string());
        }
        if let Ok(Some(geo)) = h.get_geotiff_crs() {
            // GeoTIFF's 32767 means "user-defined", not an EPSG code.
            let epsg = |v: Option<u16>| v.filter(|&c| c != 32767);
            crs.epsg_horizontal =
                epsg(geo.get_projected_crs_geo_key_value()).or_else(|| epsg(geo.get_geodetic_crs_geo_key_value()));
            crs.epsg_vertical = epsg(geo.get_vertical_crs_geo_key_value());
        }
        if crs.wkt.is_some() || crs.epsg_horizontal.is_some() || crs.epsg_vertical.is_some() {
            r.crs = Some(crs);
        }
        let vlr = |v: &las::Vlr, extended| VlrInfo {
            user_id: v.user_id.clone(),
            record_id: v.record_id,
            description: v.description.clone(),
            bytes: v.data.len(),
            extended,
        };
        r.vlrs = h
            .vlrs()
            .iter()
            .map(|v| vlr(v, false))
            .chain(h.evlrs().iter().map(|v| vlr(v, true)))
            .collect();
    }
    if let Some(p) = &info.ply {
        r.encoding = Some(format!("{:?}", p.encoding));
        r.other_elements = p.dropped_elements().map(|e| (e.name.clone(), e.count)).collect();
    }
    r
}

fn print_text(r: &Report) {
    println!("{}", r.file.display());
    let mut fmt = r.format.clone();
    if let Some(v) = &r.version {
        fmt.push_str(&format!(" {v}"));
    }
    if let Some(pf) = r.point_format {
        fmt.push_str(&format!(", point format {pf}"));
    }
    if let Some(e) = &r.encoding {
        fmt.push_str(&format!(", {e}"));
    }
    println!("  format:      {fmt}");
    match r.header_points {
        Some(h) if h != r.points => println!("  points:      {} (header says {h})", r.points),
        _ => println!("  points:      {}", r.points),
    }
    if let Some([lo, hi]) = r.bbox {
        // LAS coordinates are shown to their scale's precision; floats as stored.
        let show = |v: &[f64; 3]| match r.scale {
            Some(s) => (0..3)
                .map(|k| format!("{:.*}", (-s[k].log10()).ceil().clamp(0.0, 12.0) as usize, v[k]))
                .collect::<Vec<_>>()
                .join(" "),
            None => format!("{} {} {}", v[0], v[1], v[2]),
        };
        println!("  bbox min:    {}", show(&lo));
        println!("  bbox max:    {}", show(&hi));
        let d = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt();
        println!("  diagonal:    {d}");
    }
    if let (Some(s), Some(o)) = (r.scale, r.offset) {
        println!("  scale:       {} {} {}", s[0], s[1], s[2]);
        println!("  offset:      {} {} {}", o[0], o[1], o[2]);
    }
    match &r.crs {
        Some(c) => {
            if let Some(e) = c.epsg_horizontal {
                println!(
                    "  crs:         EPSG:{e}{}",
                    c.epsg_vertical.map(|v| format!(" + EPSG:{v}")).unwrap_or_default()
                );
            }
            if let Some(w) = &c.wkt {
                let short: String = w.chars().take(100).collect();
                println!("  crs wkt:     {short}{}", if w.len() > 100 { "..." } else { "" });
            }
        }
        None => println!("  crs:         none"),
    }
    println!("  coordinates: {}", r.coordinates);
    let attrs: Vec<String> = r.attributes.iter().map(|a| format!("{} ({})", a.name, a.ty)).collect();
    println!(
        "  attributes:  {}",
        if attrs.is_empty() {
            "none".to_string()
        } else {
            attrs.join(", ")
        }
    );
    for v in &r.vlrs {
        println!(
            "  {}:        {} {} \"{}\" ({} bytes)",
            if v.extended { "evlr" } else { "vlr " },
            v.user_id,
            v.record_id,
            v.description,
            v.bytes
        );
    }
    for (name, n) in &r.other_elements {
        println!("  element:     {name} ({n}), not read as points");
    }
    if let Some(c) = &r.classification {
        let parts: Vec<String> = c.iter().map(|(k, v)| format!("{k}:{v}")).collect();
        println!("  classes:     {}", parts.join(" "));
    }
}
