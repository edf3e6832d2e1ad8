//! Round trips over real and generated files, and every error path on small corrupted fixtures.

#[path = "../../../tools/synthetic.rs"]
mod synthetic;

use std::path::{Path, PathBuf};

use pointclean_io::ply::PlyEncoding;
use pointclean_io::{
    create, open, read_all, Attributes, Dimension, Error, Format, Location, Mesh, MeshFormat, PointChunk, PointSink,
    ScalarType, Schema, SinkOptions, SourceInfo,
};

/// `../shared/data/las` (tests that read it are ignored, with that reason, where it is absent).
fn shared_las() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/las")
}

/// Every record's raw bytes, and the header, read in chunks of `chunk` points (indices checked on the way).
fn las_records(path: &Path, chunk: usize) -> (las::Header, Vec<u8>) {
    let mut source = open(path).unwrap();
    let header = source.info().las_header.clone().unwrap();
    let mut bytes = Vec::new();
    let mut c = PointChunk::default();
    let mut next = 0u64;
    while source.read_chunk(chunk, &mut c).unwrap() > 0 {
        assert!(c.len() <= chunk);
        assert_eq!(c.index, (next..next + c.len() as u64).collect::<Vec<_>>());
        next += c.len() as u64;
        match &c.attributes {
            Attributes::Las(d) => bytes.extend_from_slice(d.raw_bytes()),
            _ => panic!("LAS source without LAS records"),
        }
    }
    assert_eq!(next, header.number_of_points());
    (header, bytes)
}

/// A rewritten header's bounds are recomputed from the points (by the las crate, to within one scale step): they
/// must match the data's real extent (some
/// inputs' own headers are off by a few millimetres, e.g. lone-star.laz).
fn assert_bounds_match_data(path: &Path) {
    let (info, all) = read_all(path).unwrap();
    let h = info.las_header.unwrap();
    let (b, t) = (h.bounds(), h.transforms());
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &all.xyz {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let got = [[b.min.x, b.min.y, b.min.z], [b.max.x, b.max.y, b.max.z]];
    let scale = [t.x.scale, t.y.scale, t.z.scale];
    for k in 0..3 {
        assert!(
            (got[0][k] - lo[k]).abs() <= scale[k] * 1.01 && (got[1][k] - hi[k]).abs() <= scale[k] * 1.01,
            "{}: bounds {b:?} vs data {lo:?} {hi:?}",
            path.display()
        );
    }
}

fn convert(input: &Path, output: &Path) -> u64 {
    let mut source = open(input).unwrap();
    let mut sink = create(output, source.info(), &SinkOptions::default()).unwrap();
    let mut c = PointChunk::default();
    while source.read_chunk(4096, &mut c).unwrap() > 0 {
        sink.write_chunk(&c).unwrap();
    }
    sink.finish().unwrap()
}

/// Header fields that must survive a rewrite (all but compression, offsets, and what the writer recomputes).
fn assert_headers_equal(a: &las::Header, b: &las::Header, what: &str) {
    let strip = |h: &las::Header| -> Vec<las::Vlr> {
        h.vlrs()
            .iter()
            .filter(|v| !las::laz::is_laszip_vlr(v))
            .cloned()
            .collect()
    };
    assert_eq!(a.version(), b.version(), "{what}: version");
    let (mut fa, mut fb) = (*a.point_format(), *b.point_format());
    fa.is_compressed = false;
    fb.is_compressed = false;
    assert_eq!(fa, fb, "{what}: point format");
    assert_eq!(a.transforms(), b.transforms(), "{what}: scale/offset");
    assert_eq!(strip(a), strip(b), "{what}: vlrs");
    assert_eq!(a.evlrs(), b.evlrs(), "{what}: evlrs");
    assert_eq!(a.number_of_points(), b.number_of_points(), "{what}: count");
    assert_eq!(a.guid(), b.guid(), "{what}: guid");
    assert_eq!(a.system_identifier(), b.system_identifier(), "{what}: system id");
    assert_eq!(a.generating_software(), b.generating_software(), "{what}: software");
    assert_eq!(a.file_source_id(), b.file_source_id(), "{what}: file source id");
    assert_eq!(a.date(), b.date(), "{what}: date");
    assert_eq!(a.gps_time_type(), b.gps_time_type(), "{what}: gps time type");
    // Points-by-return are recomputed by the writer from the records (some inputs' headers disagree with their
    // own data, e.g. simple1_4.las), like the bounds.
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn las_and_laz_round_trips_are_lossless_on_every_shared_file() {
    let dir = shared_las();
    let tmp = tempfile::tempdir().unwrap();
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            // The tile catalogue (bcts/): 2.8M points, too many for this test; the pipeline's tests read it.
            continue;
        }
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let (h0, r0) = las_records(&path, 10_000);
        // LAS → LAS
        let las_out = tmp.path().join(format!("{name}.las"));
        convert(&path, &las_out);
        let (h1, r1) = las_records(&las_out, 777);
        assert_headers_equal(&h0, &h1, &format!("{name} → las"));
        assert!(r0 == r1, "{name}: records differ after LAS→LAS");
        // → LAZ → LAS → LAZ
        let laz_out = tmp.path().join(format!("{name}.laz"));
        convert(&las_out, &laz_out);
        let back = tmp.path().join(format!("{name}.back.las"));
        convert(&laz_out, &back);
        let laz2 = tmp.path().join(format!("{name}.2.laz"));
        convert(&back, &laz2);
        for p in [&laz_out, &back, &laz2] {
            let (h, r) = las_records(p, 5000);
            assert_headers_equal(&h0, &h, &format!("{name} → {}", p.display()));
            assert!(r0 == r, "{name}: records differ in {}", p.display());
        }
        for p in [&las_out, &laz_out, &back, &laz2] {
            assert_bounds_match_data(p);
        }
        assert!(
            open(&laz_out)
                .unwrap()
                .info()
                .las_header
                .as_ref()
                .unwrap()
                .point_format()
                .is_compressed
        );
        n += 1;
    }
    assert!(n >= 10, "only {n} files in {}", dir.display());
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn laz_decodes_to_its_las_twin() {
    let dir = shared_las();
    let twins = [("autzen_trim.las", "autzen_trim.laz"), ("simple.las", "simple.laz")];
    for (las_name, laz_name) in twins {
        let (ha, ra) = las_records(&dir.join(las_name), 1 << 20);
        let (hb, rb) = las_records(&dir.join(laz_name), 3333);
        assert_eq!(ha.number_of_points(), hb.number_of_points());
        assert_eq!(ha.transforms(), hb.transforms());
        assert!(ra == rb, "{laz_name} does not decode to {las_name}");
    }
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn las_to_ply_to_las_keeps_every_field() {
    let dir = shared_las();
    let tmp = tempfile::tempdir().unwrap();
    for name in ["simple.las", "test1_4.las", "simple1_4.las", "vegetation_1_3.las"] {
        let src = dir.join(name);
        let ply = tmp.path().join(format!("{name}.ply"));
        convert(&src, &ply);
        let (info0, all0) = read_all(&src).unwrap();
        let (info1, all1) = read_all(&ply).unwrap();
        assert_eq!(info0.schema.dims, info1.schema.dims, "{name}: attributes");
        assert!(all0.xyz == all1.xyz, "{name}: coordinates");
        let (Attributes::Columns(c0), Attributes::Columns(c1)) = (&all0.attributes, &all1.attributes) else {
            panic!()
        };
        assert!(c0 == c1, "{name}: attribute values");
        // And back to LAS: every point's fields equal the original's.
        let back = tmp.path().join(format!("{name}.back.las"));
        convert(&ply, &back);
        let (_, all2) = read_all(&back).unwrap();
        let Attributes::Columns(c2) = &all2.attributes else {
            panic!()
        };
        assert!(c0 == c2, "{name}: fields after PLY→LAS");
        for (a, b) in all0.xyz.iter().zip(&all2.xyz) {
            for k in 0..3 {
                assert!(
                    (a[k] - b[k]).abs() < 1e-6 * a[k].abs().max(1.0),
                    "{name}: {a:?} vs {b:?}"
                );
            }
        }
    }
}

/// A generated cloud with float coordinates and attributes of every PLY type.
fn generated_cloud(n: usize) -> (SourceInfo, PointChunk) {
    let mut rng = synthetic::Rng::new(7);
    let types = [
        ("nx", ScalarType::F32),
        ("quality", ScalarType::F64),
        ("red", ScalarType::U8),
        ("flag", ScalarType::I8),
        ("label", ScalarType::U16),
        ("offset", ScalarType::I16),
        ("id", ScalarType::U32),
        ("delta", ScalarType::I32),
    ];
    let schema = Schema {
        xyz: ScalarType::F32,
        dims: types.iter().map(|(n, t)| Dimension::new(*n, *t)).collect(),
    };
    let mut chunk = PointChunk::default();
    let mut cols = vec![Vec::new(); types.len()];
    for i in 0..n {
        chunk.index.push(i as u64);
        chunk
            .xyz
            .push([0, 1, 2].map(|_| (rng.uniform() * 200.0 - 100.0) as f32 as f64));
        for (c, (_, t)) in cols.iter_mut().zip(types) {
            let u = rng.uniform();
            c.push(match t {
                ScalarType::F32 => (u * 2.0 - 1.0) as f32 as f64,
                ScalarType::F64 => u * 1e9,
                ScalarType::U8 => (u * 255.0).floor(),
                ScalarType::I8 => (u * 255.0).floor() - 128.0,
                ScalarType::U16 => (u * 65535.0).floor(),
                ScalarType::I16 => (u * 65535.0).floor() - 32768.0,
                ScalarType::U32 => (u * 4e9).floor(),
                ScalarType::I32 => (u * 4e9).floor() - 2e9,
            });
        }
    }
    chunk.attributes = Attributes::Columns(cols);
    let info = SourceInfo {
        path: "generated".into(),
        format: Format::Ply,
        point_count: Some(n as u64),
        schema,
        las_header: None,
        ply: None,
    };
    (info, chunk)
}

fn write(path: &Path, info: &SourceInfo, chunk: &PointChunk, options: &SinkOptions) {
    let mut sink: Box<dyn PointSink> = create(path, info, options).unwrap();
    sink.write_chunk(chunk).unwrap();
    assert_eq!(sink.finish().unwrap(), chunk.len() as u64);
}

#[test]
fn ply_round_trips_in_all_three_encodings() {
    let tmp = tempfile::tempdir().unwrap();
    let (info, chunk) = generated_cloud(2000);
    for enc in [
        PlyEncoding::Ascii,
        PlyEncoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian,
    ] {
        let path = tmp.path().join(format!("{enc:?}.ply"));
        write(
            &path,
            &info,
            &chunk,
            &SinkOptions {
                ply_encoding: enc,
                ..Default::default()
            },
        );
        let (back_info, back) = read_all(&path).unwrap();
        assert_eq!(back_info.ply.as_ref().unwrap().encoding, enc);
        assert_eq!(back_info.schema, info.schema, "{enc:?}");
        assert!(back.xyz == chunk.xyz, "{enc:?}: coordinates differ");
        let (Attributes::Columns(a), Attributes::Columns(b)) = (&back.attributes, &chunk.attributes) else {
            panic!()
        };
        assert!(a == b, "{enc:?}: attributes differ");
        // Read again in small chunks: same points, indices in order.
        let mut source = open(&path).unwrap();
        let mut c = PointChunk::default();
        let mut seen = 0;
        while source.read_chunk(333, &mut c).unwrap() > 0 {
            assert_eq!(c.index[0], seen as u64);
            assert_eq!(c.xyz[..], chunk.xyz[seen..seen + c.len()]);
            seen += c.len();
        }
        assert_eq!(seen, 2000);
    }
}

#[test]
fn xyz_round_trip_keeps_extra_columns() {
    let tmp = tempfile::tempdir().unwrap();
    let (mut info, chunk) = generated_cloud(500);
    info.point_count = None;
    for ext in ["xyz", "csv"] {
        let path = tmp.path().join(format!("cloud.{ext}"));
        write(&path, &info, &chunk, &SinkOptions::default());
        let (back_info, back) = read_all(&path).unwrap();
        let names: Vec<_> = back_info.schema.dims.iter().map(|d| d.name.clone()).collect();
        assert_eq!(
            names,
            info.schema.dims.iter().map(|d| d.name.clone()).collect::<Vec<_>>()
        );
        assert!(back.xyz == chunk.xyz, "{ext}: coordinates differ");
        let (Attributes::Columns(a), Attributes::Columns(b)) = (&back.attributes, &chunk.attributes) else {
            panic!()
        };
        for (ca, cb) in a.iter().zip(b) {
            for (x, y) in ca.iter().zip(cb) {
                assert!(x == y || (*x as f32) == (*y as f32), "{x} vs {y}");
            }
        }
    }
}

#[test]
fn xyz_reads_plain_comma_and_commented_text() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("a.txt");
    std::fs::write(&p, "# a comment\n1 2 3\n\n4,5,6 # trailing\n  7\t8 9\n").unwrap();
    let (info, all) = read_all(&p).unwrap();
    assert!(info.schema.dims.is_empty());
    assert_eq!(all.xyz, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]);
    let p = tmp.path().join("b.csv");
    std::fs::write(&p, "X,Y,Z,intensity\n1,2,3,4\n").unwrap();
    let (info, all) = read_all(&p).unwrap();
    assert_eq!(info.schema.dims[0].name, "intensity");
    assert_eq!(all.xyz, vec![[1.0, 2.0, 3.0]]);
    let p = tmp.path().join("c.xyz");
    std::fs::write(&p, "1 2 3 0.5 7\n").unwrap();
    let (info, _) = read_all(&p).unwrap();
    assert_eq!(
        info.schema.dims.iter().map(|d| d.name.as_str()).collect::<Vec<_>>(),
        ["field4", "field5"]
    );
}

#[test]
fn ply_to_las_maps_known_names_and_keeps_the_rest_as_extra_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let (info, chunk) = generated_cloud(300);
    let ply = tmp.path().join("a.ply");
    write(&ply, &info, &chunk, &SinkOptions::default());
    let las_path = tmp.path().join("a.laz");
    convert(&ply, &las_path);
    let (back_info, back) = read_all(&las_path).unwrap();
    let header = back_info.las_header.as_ref().unwrap();
    assert_eq!(header.point_format().to_u8().unwrap(), 0);
    // `red` alone is not a colour; every generated attribute is an extra-bytes dimension with its own type.
    let names: Vec<_> = back_info.schema.dims.iter().map(|d| (d.name.as_str(), d.ty)).collect();
    for d in &info.schema.dims {
        assert!(
            names.contains(&(d.name.as_str(), d.ty)),
            "{} missing from {names:?}",
            d.name
        );
    }
    let (Attributes::Columns(a), Attributes::Columns(b)) = (&back.attributes, &chunk.attributes) else {
        panic!()
    };
    for (k, d) in info.schema.dims.iter().enumerate() {
        let j = back_info.schema.find(&d.name).unwrap();
        assert!(a[j] == b[k], "{} differs", d.name);
    }
    for (p, q) in back.xyz.iter().zip(&chunk.xyz) {
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() <= 1e-5, "{p:?} {q:?}");
        }
    }
}

#[test]
fn synthetic_scan_round_trips_through_every_format() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("scan.laz");
    synthetic::write_scan(&src, 5000, 1);
    let (info0, all0) = read_all(&src).unwrap();
    let Attributes::Columns(c0) = &all0.attributes else {
        panic!()
    };
    for ext in ["ply", "xyz", "csv"] {
        let mid = tmp.path().join(format!("scan.{ext}"));
        convert(&src, &mid);
        let back = tmp.path().join(format!("scan.{ext}.las"));
        convert(&mid, &back);
        let (info2, all2) = read_all(&back).unwrap();
        assert_eq!(
            info2.las_header.as_ref().unwrap().point_format().to_u8().unwrap(),
            3,
            "{ext}"
        );
        let Attributes::Columns(c2) = &all2.attributes else {
            panic!()
        };
        for (k, d) in info0.schema.dims.iter().enumerate() {
            let j = info2
                .schema
                .find(&d.name)
                .unwrap_or_else(|| panic!("{ext}: {} lost", d.name));
            assert!(c0[k] == c2[j], "{ext}: {} differs", d.name);
        }
        for (a, b) in all0.xyz.iter().zip(&all2.xyz) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-6, "{ext}: {a:?} {b:?}");
            }
        }
    }
}

// ---------------------------------------------------------------- error paths

fn open_err(path: &Path) -> Error {
    match read_all(path) {
        Ok(_) => panic!("{} read without error", path.display()),
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.contains(&path.display().to_string()),
                "error does not name the file: {msg}"
            );
            e
        }
    }
}

#[test]
fn truncated_and_lying_las_files_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good.las");
    synthetic::write_scan(&good, 1000, 2);
    let bytes = std::fs::read(&good).unwrap();
    // Cut in the middle of the points.
    let cut = tmp.path().join("cut.las");
    std::fs::write(&cut, &bytes[..bytes.len() - 500]).unwrap();
    let e = open_err(&cut);
    assert!(matches!(e, Error::Truncated { .. }), "{e}");
    // A header that claims more points than the file holds (legacy count at byte 107).
    let mut lying = bytes.clone();
    lying[107..111].copy_from_slice(&2000u32.to_le_bytes());
    let liar = tmp.path().join("liar.las");
    std::fs::write(&liar, &lying).unwrap();
    let e = open_err(&liar);
    assert!(
        matches!(e, Error::Truncated { .. }) && e.to_string().contains("2000"),
        "{e}"
    );
    // Cut inside the header.
    let stub = tmp.path().join("stub.las");
    std::fs::write(&stub, &bytes[..50]).unwrap();
    let e = open_err(&stub);
    assert!(matches!(e, Error::Las { .. }), "{e}");
    // A compressed file cut short.
    let laz = tmp.path().join("good.laz");
    synthetic::write_scan(&laz, 60_000, 3);
    let zb = std::fs::read(&laz).unwrap();
    let cutz = tmp.path().join("cut.laz");
    std::fs::write(&cutz, &zb[..zb.len() / 2]).unwrap();
    open_err(&cutz);
    // Named LAS, is not.
    let fake = tmp.path().join("fake.las");
    std::fs::write(&fake, "1 2 3\n").unwrap();
    assert!(matches!(open_err(&fake), Error::UnknownFormat { .. }));
    // A mesh is not read as text coordinates: it says what it is.
    let mesh = tmp.path().join("cup.off");
    std::fs::write(&mesh, "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
    let e = open_err(&mesh);
    assert!(
        matches!(e, Error::UnknownFormat { .. }) && e.to_string().contains("a mesh (OFF)"),
        "{e}"
    );
}

fn ply_bytes(header_extra: &str, body: &[u8], encoding: &str, count: usize) -> Vec<u8> {
    let mut b = format!(
        "ply\nformat {encoding} 1.0\n{header_extra}element vertex {count}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    .into_bytes();
    b.extend_from_slice(body);
    b
}

#[test]
fn corrupted_ply_files_are_errors_with_a_location() {
    let tmp = tempfile::tempdir().unwrap();
    let f = |name: &str, bytes: Vec<u8>| {
        let p = tmp.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let floats = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    // Binary body shorter than the header says.
    let e = open_err(&f(
        "short.ply",
        ply_bytes("", &floats(&[1.0, 2.0, 3.0, 4.0]), "binary_little_endian", 2),
    ));
    assert!(
        matches!(
            e,
            Error::Truncated {
                location: Location::Byte(_),
                ..
            }
        ),
        "{e}"
    );
    // More data than declared.
    let e = open_err(&f(
        "long.ply",
        ply_bytes("", &floats(&[1.0; 9]), "binary_little_endian", 2),
    ));
    assert!(matches!(e, Error::Malformed { .. }), "{e}");
    // NaN coordinate.
    let e = open_err(&f(
        "nan.ply",
        ply_bytes("", &floats(&[1.0, f32::NAN, 3.0]), "binary_little_endian", 1),
    ));
    assert!(matches!(e, Error::NonFinite { index: 0, .. }), "{e}");
    // Unknown type, with its header line.
    let e = open_err(&f(
        "type.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n1\n".to_vec(),
    ));
    assert!(
        matches!(
            e,
            Error::UnknownPlyType {
                location: Location::Line(4),
                ..
            }
        ),
        "{e}"
    );
    // Ascii rows: too few rows, a bad number, a short row, infinity.
    let e = open_err(&f("rows.ply", ply_bytes("", b"1 2 3\n", "ascii", 2)));
    assert!(
        matches!(
            e,
            Error::Truncated {
                location: Location::Line(9),
                ..
            }
        ),
        "{e}"
    );
    let e = open_err(&f(
        "word.ply",
        ply_bytes("comment hi\n", b"1 2 3\n1 two 3\n", "ascii", 2),
    ));
    assert!(
        matches!(
            e,
            Error::Malformed {
                location: Location::Line(10),
                ..
            }
        ),
        "{e}"
    );
    let e = open_err(&f("row.ply", ply_bytes("", b"1 2\n", "ascii", 1)));
    assert!(
        matches!(
            e,
            Error::Malformed {
                location: Location::Line(8),
                ..
            }
        ),
        "{e}"
    );
    let e = open_err(&f("inf.ply", ply_bytes("", b"1 inf 3\n", "ascii", 1)));
    assert!(matches!(e, Error::NonFinite { .. }), "{e}");
    // Header problems.
    let e = open_err(&f("noend.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n".to_vec()));
    assert!(matches!(e, Error::Truncated { .. }), "{e}");
    let e = open_err(&f(
        "noxyz.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n".to_vec(),
    ));
    assert!(matches!(e, Error::Malformed { .. }), "{e}");
    let e = open_err(&f(
        "fmt.ply",
        b"ply\nformat binary_middle_endian 1.0\nend_header\n".to_vec(),
    ));
    assert!(
        matches!(
            e,
            Error::Malformed {
                location: Location::Line(2),
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn corrupted_text_files_are_errors_with_a_line() {
    let tmp = tempfile::tempdir().unwrap();
    let f = |name: &str, text: &str| {
        let p = tmp.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let e = open_err(&f("nan.xyz", "1 2 3\n4 nan 6\n"));
    assert!(
        matches!(
            e,
            Error::NonFinite {
                location: Location::Line(2),
                index: 1,
                ..
            }
        ),
        "{e}"
    );
    let e = open_err(&f("cols.xyz", "1 2 3\n4 5\n"));
    assert!(
        matches!(
            e,
            Error::Malformed {
                location: Location::Line(2),
                ..
            }
        ),
        "{e}"
    );
    let e = open_err(&f("word.xyz", "1 2 3\n4 5 six\n"));
    assert!(
        matches!(
            e,
            Error::Malformed {
                location: Location::Line(2),
                ..
            }
        ),
        "{e}"
    );
    let e = open_err(&f("two.xyz", "1 2\n"));
    assert!(
        matches!(
            e,
            Error::Malformed {
                location: Location::Line(1),
                ..
            }
        ),
        "{e}"
    );
    let p = tmp.path().join("bin.xyz");
    std::fs::write(&p, [0xffu8, 0xfe, 0x00, 0x01]).unwrap();
    open_err(&p);
}

// ---------------------------------------------------------------- meshes

const CUBE_V: [[f64; 3]; 8] = [
    [0., 0., 0.],
    [1., 0., 0.],
    [1., 1., 0.],
    [0., 1., 0.],
    [0., 0., 1.],
    [1., 0., 1.],
    [1., 1., 1.],
    [0., 1., 1.],
];
const CUBE_Q: [[u32; 4]; 6] = [
    [0, 3, 2, 1],
    [4, 5, 6, 7],
    [0, 1, 5, 4],
    [1, 2, 6, 5],
    [2, 3, 7, 6],
    [3, 0, 4, 7],
];

fn cube_files(dir: &Path) -> Vec<PathBuf> {
    let mut obj = String::from("# cube\n");
    let mut off = String::from("OFF\n8 6 12\n");
    let mut ply = String::from("ply\nformat ascii 1.0\nelement vertex 8\nproperty double x\nproperty double y\nproperty double z\nelement face 6\nproperty list uchar int vertex_indices\nend_header\n");
    for v in CUBE_V {
        obj += &format!("v {} {} {}\n", v[0], v[1], v[2]);
        off += &format!("{} {} {}\n", v[0], v[1], v[2]);
        ply += &format!("{} {} {}\n", v[0], v[1], v[2]);
    }
    for q in CUBE_Q {
        obj += &format!("f {}/1 {} {} {}\n", q[0] + 1, q[1] + 1, q[2] + 1, q[3] + 1);
        off += &format!("4 {} {} {} {}\n", q[0], q[1], q[2], q[3]);
        ply += &format!("4 {} {} {} {}\n", q[0], q[1], q[2], q[3]);
    }
    let mut bply = b"ply\nformat binary_big_endian 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\nelement face 6\nproperty list uchar uint vertex_indices\nend_header\n".to_vec();
    for v in CUBE_V {
        for c in v {
            bply.extend_from_slice(&(c as f32).to_be_bytes());
        }
    }
    for q in CUBE_Q {
        bply.push(4);
        for i in q {
            bply.extend_from_slice(&i.to_be_bytes());
        }
    }
    let tris: Vec<[u32; 3]> = CUBE_Q
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    let mut stl = String::from("solid cube\n");
    let mut bstl = vec![0u8; 80];
    bstl.extend_from_slice(&(tris.len() as u32).to_le_bytes());
    for t in &tris {
        stl += "facet normal 0 0 0\nouter loop\n";
        bstl.extend_from_slice(&[0u8; 12]);
        for &i in t {
            let v = CUBE_V[i as usize];
            stl += &format!("vertex {} {} {}\n", v[0], v[1], v[2]);
            for c in v {
                bstl.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        stl += "endloop\nendfacet\n";
        bstl.extend_from_slice(&[0u8; 2]);
    }
    stl += "endsolid cube\n";
    let files: Vec<(&str, Vec<u8>)> = vec![
        ("cube.obj", obj.into_bytes()),
        ("cube.off", off.into_bytes()),
        ("cube.ply", ply.into_bytes()),
        ("cube_be.ply", bply),
        ("cube.stl", stl.into_bytes()),
        ("cube_bin.stl", bstl),
    ];
    files
        .into_iter()
        .map(|(n, b)| {
            let p = dir.join(n);
            std::fs::write(&p, b).unwrap();
            p
        })
        .collect()
}

#[test]
fn every_mesh_format_reads_the_same_cube() {
    let tmp = tempfile::tempdir().unwrap();
    for p in cube_files(tmp.path()) {
        let m = Mesh::read(&p).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.vertices.len(), 8, "{}", p.display());
        assert_eq!(m.triangles.len(), 12, "{}", p.display());
        assert!((m.area() - 6.0).abs() < 1e-12, "{}: area {}", p.display(), m.area());
    }
}

#[test]
fn corrupted_meshes_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: [(&str, &[u8], MeshFormat); 6] = [
        ("range.obj", b"v 0 0 0\nv 1 0 0\nf 1 2 3\n", MeshFormat::Obj),
        ("nan.obj", b"v 0 0 nan\n", MeshFormat::Obj),
        ("count.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n", MeshFormat::Off),
        ("cut.stl", b"solid x\nfacet normal 0 0 0\nouter loop\nvertex 0 0 0\n", MeshFormat::Stl),
        ("tiny.stl", &[1, 2, 3], MeshFormat::Stl),
        ("face.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 0 5\n", MeshFormat::Ply),
    ];
    for (name, bytes, format) in cases {
        let p = tmp.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let e = Mesh::from_bytes(&p, bytes, format).expect_err(name);
        assert!(e.to_string().contains(name), "{e}");
    }
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn shared_meshes_have_their_documented_sizes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/shapes");
    for (name, nv, nf) in [
        ("stanford-bunny.obj", 35947, 69451),
        ("fandisk.obj", 6475, 12946),
        ("bunny_decimated.off", 3485, 6966),
    ] {
        let m = Mesh::read(&dir.join(name)).unwrap();
        assert_eq!((m.vertices.len(), m.triangles.len()), (nv, nf), "{name}");
    }
    let meshes = dir.join("../meshes");
    let mut n = 0;
    for e in std::fs::read_dir(&meshes).unwrap() {
        let p = e.unwrap().path();
        if MeshFormat::from_extension(&p).is_some() {
            let m = Mesh::read(&p).unwrap_or_else(|e| panic!("{e}"));
            assert!(!m.triangles.is_empty() && m.area() > 0.0, "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 30, "{n} meshes");
}

#[test]
fn output_appears_only_when_finished() {
    let tmp = tempfile::tempdir().unwrap();
    let (info, chunk) = generated_cloud(10);
    let path = tmp.path().join("x.ply");
    {
        let mut sink = create(&path, &info, &SinkOptions::default()).unwrap();
        sink.write_chunk(&chunk).unwrap();
        // dropped without finish
    }
    assert!(!path.exists());
    assert_eq!(
        std::fs::read_dir(tmp.path()).unwrap().count(),
        0,
        "temporary file left behind"
    );
    // A sink that was promised 10 points but got 5 refuses to finish.
    let mut half = chunk.clone();
    half.xyz.truncate(5);
    half.index.truncate(5);
    if let Attributes::Columns(c) = &mut half.attributes {
        c.iter_mut().for_each(|c| c.truncate(5));
    }
    let mut sink = create(&path, &info, &SinkOptions::default()).unwrap();
    sink.write_chunk(&half).unwrap();
    assert!(sink.finish().is_err());
    assert!(!path.exists());
}

/// A point with every field of `format` set to a non-default value.
fn full_point(i: usize, format: &las::point::Format) -> las::Point {
    let f = i as f64;
    las::Point {
        x: 1000.0 + f * 0.01,
        y: 2000.0 - f * 0.02,
        z: 30.0 + (f * 0.37).sin(),
        intensity: (i * 7 % 65536) as u16,
        return_number: (i % 5 + 1) as u8,
        number_of_returns: 5,
        scan_direction: if i.is_multiple_of(2) {
            las::point::ScanDirection::LeftToRight
        } else {
            las::point::ScanDirection::RightToLeft
        },
        is_edge_of_flight_line: i.is_multiple_of(3),
        classification: las::point::Classification::new((i % 11) as u8 + 1).unwrap(),
        is_synthetic: i.is_multiple_of(4),
        is_key_point: i.is_multiple_of(5),
        is_withheld: i.is_multiple_of(6),
        is_overlap: format.is_extended && i.is_multiple_of(7),
        scanner_channel: if format.is_extended { (i % 4) as u8 } else { 0 },
        scan_angle: if format.is_extended {
            (i % 100) as f32 * 0.006 * 10.0
        } else {
            (i % 60) as f32 - 30.0
        },
        user_data: (i % 256) as u8,
        point_source_id: (i * 13 % 65536) as u16,
        gps_time: format.has_gps_time.then_some(1e5 + f * 1e-3),
        color: format.has_color.then_some(las::Color {
            red: i as u16,
            green: (i * 3) as u16,
            blue: (i * 5) as u16,
        }),
        waveform: format.has_waveform.then_some(las::raw::point::Waveform {
            wave_packet_descriptor_index: 1,
            byte_offset_to_waveform_data: 1000 + i as u64,
            waveform_packet_size_in_bytes: 256,
            return_point_waveform_location: 0.5,
            x_t: 0.1,
            y_t: -0.2,
            z_t: 0.9,
        }),
        nir: format.has_nir.then_some((i * 11) as u16),
        extra_bytes: (0..format.extra_bytes).map(|b| (i as u16 + b) as u8).collect(),
    }
}

#[test]
fn every_point_format_round_trips_losslessly() {
    let tmp = tempfile::tempdir().unwrap();
    for n in 0u8..=10 {
        let mut format = las::point::Format::new(n).unwrap();
        format.extra_bytes = 3;
        let mut builder = las::Builder::from((
            1,
            if n >= 6 {
                4
            } else if n >= 4 {
                3
            } else {
                2
            },
        ));
        builder.point_format = format;
        builder.transforms = las::Vector {
            x: las::Transform {
                scale: 0.001,
                offset: 1000.0,
            },
            y: las::Transform {
                scale: 0.001,
                offset: 2000.0,
            },
            z: las::Transform {
                scale: 0.0001,
                offset: 0.0,
            },
        };
        builder.vlrs.push(las::Vlr {
            user_id: "pointclean".into(),
            record_id: 7,
            description: "test vlr".into(),
            data: vec![1, 2, 3],
        });
        if n >= 6 {
            builder.evlrs.push(las::Vlr {
                user_id: "pointclean".into(),
                record_id: 8,
                description: "test evlr".into(),
                data: vec![9; 70_000],
            });
        }
        let header = builder.into_header().unwrap();
        let src = tmp.path().join(format!("f{n}.las"));
        let mut w = las::Writer::from_path(&src, header).unwrap();
        for i in 0..500 {
            w.write_point(full_point(i, &format)).unwrap();
        }
        w.close().unwrap();
        drop(w);
        let (h0, r0) = las_records(&src, 128);
        assert_eq!(h0.point_format().to_u8().unwrap(), n);
        let las_out = tmp.path().join(format!("f{n}.out.las"));
        convert(&src, &las_out);
        let laz_out = tmp.path().join(format!("f{n}.laz"));
        convert(&src, &laz_out);
        let back = tmp.path().join(format!("f{n}.back.las"));
        convert(&laz_out, &back);
        for p in [&las_out, &laz_out, &back] {
            let (h, r) = las_records(p, 100);
            assert_headers_equal(&h0, &h, &format!("format {n} → {}", p.display()));
            assert!(r == r0, "format {n}: records differ in {}", p.display());
        }
        // Through PLY and back: every field of every point survives.
        let ply = tmp.path().join(format!("f{n}.ply"));
        convert(&src, &ply);
        let via = tmp.path().join(format!("f{n}.via.las"));
        convert(&ply, &via);
        let (i0, a0) = read_all(&src).unwrap();
        let (i2, a2) = read_all(&via).unwrap();
        assert_eq!(
            i2.las_header.as_ref().unwrap().point_format().to_u8().unwrap(),
            n,
            "format chosen for the PLY's fields"
        );
        let (Attributes::Columns(c0), Attributes::Columns(c2)) = (&a0.attributes, &a2.attributes) else {
            panic!()
        };
        for (k, d) in i0.schema.dims.iter().enumerate() {
            let j = i2
                .schema
                .find(&d.name)
                .unwrap_or_else(|| panic!("format {n}: {} lost", d.name));
            assert!(c0[k] == c2[j], "format {n}: {} differs", d.name);
        }
    }
}

/// The process's umask, from /proc (Linux).
#[cfg(target_os = "linux")]
fn umask() -> u32 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status
        .lines()
        .find(|l| l.starts_with("Umask:"))
        .expect("Umask in /proc/self/status");
    u32::from_str_radix(line.split_whitespace().nth(1).unwrap(), 8).unwrap()
}

#[cfg(target_os = "linux")]
#[test]
fn outputs_get_the_permissions_of_any_new_file() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let xyz = dir.path().join("in.xyz");
    std::fs::write(&xyz, "0 0 0\n1 0 0\n0 1 0\n").unwrap();
    for name in ["out.las", "out.laz", "out.ply", "out.xyz"] {
        let out = dir.path().join(name);
        let mut source = pointclean_io::open(&xyz).unwrap();
        let mut sink = pointclean_io::create(&out, source.info(), &Default::default()).unwrap();
        let mut chunk = pointclean_io::PointChunk::default();
        while source.read_chunk(10, &mut chunk).unwrap() > 0 {
            sink.write_chunk(&chunk).unwrap();
        }
        sink.finish().unwrap();
        let mode = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o666 & !umask(), "{name}: {mode:o}");
    }
}

#[test]
fn return_numbers_6_and_7_of_a_las_1_2_file_are_written_back_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("returns67.las");
    synthetic::write_high_returns(&input);
    let (header, records) = las_records(&input, 512);
    let rl = header.point_format().len() as usize;
    let returns = |bytes: &[u8], r: u8| bytes.chunks_exact(rl).filter(|x| x[14] & 7 == r).count();
    assert_eq!(
        (returns(&records, 6), returns(&records, 7)),
        (200, 200),
        "the fixture holds them"
    );
    let las = dir.path().join("out.las");
    let laz = dir.path().join("out.laz");
    let back = dir.path().join("back.las");
    for (from, to) in [(&input, &las), (&input, &laz), (&laz, &back)] {
        assert_eq!(convert(from, to), 2_000, "{}", to.display());
        let (h, r) = las_records(to, 700);
        assert!(r == records, "{}: records differ", to.display());
        assert_headers_equal(&header, &h, &to.display().to_string());
        // The five slots of a 1.2 header count returns 1–5 only.
        assert_eq!(h.number_of_points_by_return(1), Some(1_600), "{}", to.display());
        assert_eq!(h.number_of_points_by_return(6), None);
    }
    assert_eq!(
        std::fs::read(&las).unwrap(),
        std::fs::read(&back).unwrap(),
        "LAS → LAZ → LAS is the LAS"
    );
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 4, "no temporaries left: {names:?}");
}

#[test]
fn a_laz_chunk_table_declaring_more_chunks_than_the_file_holds_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let laz = dir.path().join("scan.laz");
    synthetic::write_scan(&laz, 3000, 1);
    let mut bytes = std::fs::read(&laz).unwrap();
    let start = u32::from_le_bytes(bytes[96..100].try_into().unwrap()) as usize;
    let table = i64::from_le_bytes(bytes[start..start + 8].try_into().unwrap()) as usize;
    // Without the check the laz reader would allocate ~64 GiB for the entries before reading one.
    bytes[table + 4..table + 8].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
    let lying = dir.path().join("lying.laz");
    std::fs::write(&lying, &bytes).unwrap();
    let e = open_err(&lying);
    assert!(e.to_string().contains("chunk table declares 4294967280 chunks"), "{e}");
    // The table's offset pointing outside the points.
    let beyond = bytes.len() as i64 + 100;
    bytes[start..start + 8].copy_from_slice(&beyond.to_le_bytes());
    std::fs::write(&lying, &bytes).unwrap();
    assert!(open_err(&lying).to_string().contains("chunk table is said to lie"));
    assert!(open(&laz).is_ok());
}
