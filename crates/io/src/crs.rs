//! What a file's coordinate reference system says about its units: the metres in one horizontal unit, from the
//! GeoTIFF keys (`ProjLinearUnitsGeoKey`) or the WKT of a LAS header. Airborne rules are stated in metres (noise
//! 1 m below the ground); a file in feet needs them converted.

use las::Header;

/// GeoTIFF key `ProjLinearUnitsGeoKey`.
const PROJ_LINEAR_UNITS: u16 = 3076;

/// Metres per horizontal file unit, where the header says: 1 for metres, 0.3048 for the international foot,
/// 1200/3937 for the US survey foot. `None` where it has no CRS or names no linear unit it can be read from.
pub fn metres_per_unit(header: &Header) -> Option<f64> {
    geotiff_unit(header).or_else(|| wkt_unit(header))
}

/// The metres per unit a run uses: `given` (an option) where there is one, else the header's CRS, else 1 (a file
/// without a readable unit is taken to be in metres); and which of the three it was: `option`, `crs`, `assumed`.
pub fn resolve_metres_per_unit(given: Option<f64>, header: Option<&Header>) -> (f64, &'static str) {
    match (given, header.and_then(metres_per_unit)) {
        (Some(m), _) => (m, "option"),
        (None, Some(m)) => (m, "crs"),
        (None, None) => (1.0, "assumed"),
    }
}

fn geotiff_unit(header: &Header) -> Option<f64> {
    let crs = header.get_geotiff_crs().ok()??;
    let key = crs.entries.iter().find(|e| e.id == PROJ_LINEAR_UNITS)?;
    let code = match key.data {
        las::crs::GeoTiffData::U16(c) => c,
        _ => return None,
    };
    epsg_unit(code)
}

/// Metres in the EPSG linear unit `code`.
fn epsg_unit(code: u16) -> Option<f64> {
    match code {
        9001 => Some(1.0),
        9002 => Some(0.3048),
        9003 => Some(1200.0 / 3937.0),
        9036 => Some(1000.0),
        _ => None,
    }
}

/// The first `UNIT["name", factor]` of the WKT whose factor is a length (angular units are ~0.0175 radians).
fn wkt_unit(header: &Header) -> Option<f64> {
    let wkt = String::from_utf8_lossy(header.get_wkt_crs_bytes()?).into_owned();
    wkt_linear_unit(&wkt)
}

/// The linear unit (metres per unit) of a WKT text itself.
pub fn wkt_linear_unit(wkt: &str) -> Option<f64> {
    let mut rest = wkt;
    while let Some(at) = rest.find("UNIT[") {
        rest = &rest[at + 5..];
        let end = rest.find(']').unwrap_or(rest.len());
        let factor = rest[..end]
            .rsplit(',')
            .find_map(|f| f.trim().trim_matches('"').parse::<f64>().ok());
        if let Some(f) = factor.filter(|f| *f > 0.1 && f.is_finite()) {
            return Some(f);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wkt_units_skip_angles_and_read_feet() {
        let wkt = r#"PROJCS["x",GEOGCS["g",UNIT["degree",0.0174532925199433]],UNIT["foot",0.3048]]"#;
        assert_eq!(wkt_linear_unit(wkt), Some(0.3048));
        assert_eq!(
            wkt_linear_unit(r#"GEOGCS["g",UNIT["degree",0.0174532925199433]]"#),
            None
        );
        assert_eq!(epsg_unit(9003), Some(1200.0 / 3937.0));
    }
}
