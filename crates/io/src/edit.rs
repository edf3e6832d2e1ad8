//! Changing points between a source and a sink: new coordinates, a classification and the withheld flag, dropping
//! points, one added attribute. Everything not named here travels untouched: LAS records keep every other byte.

use las::{PointData, PointDataBuilder, Vlr};

use crate::chunk::{Attributes, PointChunk};
use crate::error::{Error, Location, Result};
use crate::las::{DESCRIPTOR_LEN, EXTRA_BYTES_RECORD};
use crate::schema::{Dimension, ScalarType};
use crate::source::SourceInfo;

/// The name of the classification attribute of column formats (as `info` and `convert` name the LAS field).
pub const CLASSIFICATION: &str = "classification";

/// Replaces the coordinates of `chunk`'s points. LAS records are re-quantised with the header's scale and offset
/// (and `chunk.xyz` holds the quantised values afterwards); a coordinate that does not fit the record is an error
/// naming the point.
pub fn set_xyz(info: &SourceInfo, chunk: &mut PointChunk, xyz: &[[f64; 3]]) -> Result<()> {
    assert_eq!(xyz.len(), chunk.len(), "one position per point");
    match &mut chunk.attributes {
        Attributes::Las(data) => {
            let t = *data.transforms();
            let rl = data.record_len();
            let n = data.len();
            let bytes = data.resize_for(n);
            let tf = [t.x, t.y, t.z];
            for (i, (rec, p)) in bytes.chunks_exact_mut(rl).zip(xyz).enumerate() {
                for k in 0..3 {
                    let v = ((p[k] - tf[k].offset) / tf[k].scale).round();
                    if !(v >= i32::MIN as f64 && v <= i32::MAX as f64) {
                        return Err(Error::malformed(
                            &info.path,
                            Location::Point(chunk.index[i]),
                            format!("coordinate {} does not fit the file's scale and offset", p[k]),
                        ));
                    }
                    let v = v as i32;
                    rec[k * 4..k * 4 + 4].copy_from_slice(&v.to_le_bytes());
                    chunk.xyz[i][k] = v as f64 * tf[k].scale + tf[k].offset;
                }
            }
        }
        _ => chunk.xyz.copy_from_slice(xyz),
    }
    Ok(())
}

/// Sets the classification of the points `which` (chunk positions) to `class`, and their withheld flag when
/// `withheld`. LAS records: the class field of their format (5 bits in formats 0–5, so `class` ≤ 31 there);
/// column formats: the `classification` column, which must exist (see [`with_dimension`]).
pub fn classify(info: &SourceInfo, chunk: &mut PointChunk, which: &[usize], class: u8, withheld: bool) -> Result<()> {
    match &mut chunk.attributes {
        Attributes::Las(data) => {
            let extended = data.format().is_extended;
            if !extended && class > 31 {
                return Err(Error::unsupported(
                    &info.path,
                    format!("class {class} does not fit point format {} (0–31)", data.format()),
                ));
            }
            let rl = data.record_len();
            let n = data.len();
            let bytes = data.resize_for(n);
            for &i in which {
                let rec = &mut bytes[i * rl..(i + 1) * rl];
                if extended {
                    rec[16] = class;
                    if withheld {
                        rec[15] |= 0b0000_0100;
                    }
                } else {
                    rec[15] = (rec[15] & 0b1110_0000) | class;
                    if withheld {
                        rec[15] |= 0b1000_0000;
                    }
                }
            }
        }
        Attributes::Columns(cols) => {
            let c = info
                .schema
                .find(CLASSIFICATION)
                .ok_or_else(|| Error::unsupported(&info.path, "the points have no classification attribute to set"))?;
            for &i in which {
                cols[c][i] = class as f64;
            }
            if withheld {
                if let Some(w) = info.schema.find("withheld") {
                    for &i in which {
                        cols[w][i] = 1.0;
                    }
                }
            }
        }
        Attributes::None => {
            return Err(Error::unsupported(
                &info.path,
                "the points have no classification attribute to set",
            ))
        }
    }
    Ok(())
}

/// The classification of every point of `chunk` (`None` where the source has none).
pub fn classification(info: &SourceInfo, chunk: &PointChunk) -> Option<Vec<u8>> {
    match &chunk.attributes {
        Attributes::Las(data) => Some(data.classification().collect()),
        Attributes::Columns(cols) => {
            let c = info.schema.find(CLASSIFICATION)?;
            Some(cols[c].iter().map(|&v| v.clamp(0.0, 255.0) as u8).collect())
        }
        Attributes::None => None,
    }
}

/// The return number and number of returns of every point of `chunk`, as the record holds them (`None` where the
/// source is not LAS). A number of returns of 0 (some producers' "unknown") is passed on as 0.
pub fn returns(chunk: &PointChunk) -> Option<Vec<[u8; 2]>> {
    match &chunk.attributes {
        Attributes::Las(data) => Some(
            data.return_number()
                .zip(data.number_of_returns())
                .map(|(r, n)| [r, n])
                .collect(),
        ),
        _ => None,
    }
}

/// Keeps the points for which `keep` is true, in order.
pub fn retain(chunk: &mut PointChunk, keep: &[bool]) -> Result<()> {
    assert_eq!(keep.len(), chunk.len(), "one flag per point");
    let mut it = keep.iter();
    chunk.index.retain(|_| *it.next().expect("one flag per point"));
    let mut it = keep.iter();
    chunk.xyz.retain(|_| *it.next().expect("one flag per point"));
    match &mut chunk.attributes {
        Attributes::Las(data) => {
            let rl = data.record_len();
            let bytes: Vec<u8> = data
                .raw_bytes()
                .chunks_exact(rl)
                .zip(keep)
                .filter(|(_, &k)| k)
                .flat_map(|(r, _)| r.iter().copied())
                .collect();
            *data = rebuild(data, bytes)?;
        }
        Attributes::Columns(cols) => {
            for col in cols {
                let mut it = keep.iter();
                col.retain(|_| *it.next().expect("one flag per point"));
            }
        }
        Attributes::None => {}
    }
    Ok(())
}

fn rebuild(like: &PointData, bytes: Vec<u8>) -> Result<PointData> {
    PointDataBuilder::new()
        .with_format(*like.format())
        .with_transforms(*like.transforms())
        .build_from_bytes(bytes)
        .map_err(|e| Error::Las {
            path: "<records>".into(),
            location: Location::Byte(0),
            source: e,
        })
}

/// The description of points that carry one more attribute, `dim`, after every existing one: for LAS, one more
/// extra-bytes field (declared in the Extra Bytes VLR); for column formats, one more column. The attribute must not
/// exist yet. Use [`push_attribute`] on each chunk.
pub fn with_dimension(info: &SourceInfo, dim: Dimension) -> Result<SourceInfo> {
    if info.schema.find(&dim.name).is_some() {
        return Err(Error::unsupported(
            &info.path,
            format!("the points already have an attribute named {}", dim.name),
        ));
    }
    let mut out = info.clone();
    if let Some(header) = &info.las_header {
        let code = crate::las::type_code(dim.ty);
        let mut builder = las::Builder::from(header.clone());
        builder.point_format.extra_bytes += dim.ty.size() as u16;
        let mut d = [0u8; DESCRIPTOR_LEN];
        d[2] = code;
        let name = dim.name.as_bytes();
        let n = name.len().min(31);
        d[4..4 + n].copy_from_slice(&name[..n]);
        let is_eb = |v: &Vlr| v.user_id == "LASF_Spec" && v.record_id == EXTRA_BYTES_RECORD;
        match builder.vlrs.iter_mut().find(|v| is_eb(v)) {
            Some(v) => v.data.extend_from_slice(&d),
            None => {
                if header.point_format().extra_bytes > 0 {
                    // Undeclared extra bytes: declare them as opaque bytes first, so ours lands after them.
                    let mut opaque = [0u8; DESCRIPTOR_LEN];
                    opaque[3] = header.point_format().extra_bytes as u8;
                    builder.vlrs.push(Vlr {
                        user_id: "LASF_Spec".into(),
                        record_id: EXTRA_BYTES_RECORD,
                        description: "Extra Bytes".into(),
                        data: opaque.to_vec(),
                    });
                    builder.vlrs.last_mut().expect("just pushed").data.extend_from_slice(&d);
                } else {
                    builder.vlrs.push(Vlr {
                        user_id: "LASF_Spec".into(),
                        record_id: EXTRA_BYTES_RECORD,
                        description: "Extra Bytes".into(),
                        data: d.to_vec(),
                    });
                }
            }
        }
        builder.vlrs.retain(|v| !las::laz::is_laszip_vlr(v));
        let header = builder.into_header().map_err(|e| Error::Las {
            path: info.path.clone(),
            location: Location::Byte(0),
            source: e,
        })?;
        out.las_header = Some(header);
    }
    out.schema.dims.push(dim);
    Ok(out)
}

/// Appends the values of the attribute added by [`with_dimension`] to `chunk`'s points (`target` is what that
/// call returned).
pub fn push_attribute(target: &SourceInfo, chunk: &mut PointChunk, values: &[f64]) -> Result<()> {
    assert_eq!(values.len(), chunk.len(), "one value per point");
    let dim = target.schema.dims.last().expect("with_dimension added one").clone();
    if !values.iter().all(|&v| dim.ty.holds(v)) {
        return Err(Error::unsupported(
            &target.path,
            format!("a value of {} does not fit its type {:?}", dim.name, dim.ty),
        ));
    }
    match &mut chunk.attributes {
        Attributes::Las(data) => {
            let header = target.las_header.as_ref().expect("a LAS target has a header");
            let rl = data.record_len();
            let mut bytes = Vec::with_capacity(data.len() * (rl + dim.ty.size()));
            for (r, &v) in data.raw_bytes().chunks_exact(rl).zip(values) {
                bytes.extend_from_slice(r);
                dim.ty.encode(v, false, &mut bytes);
            }
            let mut format = *header.point_format();
            format.is_compressed = data.format().is_compressed;
            *data = PointDataBuilder::new()
                .with_format(format)
                .with_transforms(*data.transforms())
                .build_from_bytes(bytes)
                .map_err(|e| Error::Las {
                    path: target.path.clone(),
                    location: Location::Byte(0),
                    source: e,
                })?;
        }
        Attributes::Columns(cols) => cols.push(values.to_vec()),
        Attributes::None => {
            let mut cols = vec![vec![0.0; chunk.len()]; target.schema.dims.len() - 1];
            cols.push(values.to_vec());
            chunk.attributes = Attributes::Columns(cols);
        }
    }
    Ok(())
}

/// A float attribute (for scores).
pub fn float_dimension(name: &str) -> Dimension {
    Dimension::new(name, ScalarType::F32)
}
