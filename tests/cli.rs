//! End-to-end tests of the `pointclean` binary on generated files and the shipped sample.

#[path = "../tools/synthetic.rs"]
mod synthetic;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pointclean"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run pointclean")
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `clean INPUT -o OUTPUT FLAGS…` with its JSON report written into `dir`, which must succeed: its stderr and
/// the report.
fn clean_with_report(input: &Path, output: &Path, dir: &Path, flags: &[&str]) -> (String, serde_json::Value) {
    let report = dir.join("report.json");
    let mut args = vec!["clean", input.to_str().unwrap(), "-o", output.to_str().unwrap()];
    args.extend(["--report", report.to_str().unwrap()]);
    args.extend_from_slice(flags);
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    (stderr(&o), report)
}

/// The JSON report of `clean INPUT --no-denoise EXTRA…` (outliers only), written into `dir`.
fn outlier_report(input: &Path, dir: &Path, extra: &[&str]) -> serde_json::Value {
    // The networks' outlier stage: the generated LAS tiles are classified, which would take the airborne path.
    let mut flags = vec!["--no-denoise", "--airborne", "off"];
    flags.extend_from_slice(extra);
    clean_with_report(input, &dir.join("cleaned.las"), dir, &flags).1
}

/// A failed run: non-zero exit, exactly one line on stderr naming `needle`.
fn assert_one_line_error(o: &Output, needle: &str) {
    assert!(!o.status.success(), "expected failure, got success");
    let err = stderr(o);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err:?}");
    assert!(
        err.starts_with("pointclean: ") && err.contains(needle),
        "{err:?} lacks {needle:?}"
    );
}

#[test]
fn the_shipped_sample_is_reproduced_by_its_generator() {
    let tmp = tempfile::tempdir().unwrap();
    let fresh = tmp.path().join("sample.laz");
    let status = Command::new(env!("CARGO"))
        .args(["run", "-q", "-p", "pointclean-io", "--example", "make_sample", "--"])
        .arg(&fresh)
        .current_dir(repo())
        .status()
        .unwrap();
    assert!(status.success());
    let committed = std::fs::read(repo().join("tests/data/sample_scan.laz")).unwrap();
    assert!(
        committed == std::fs::read(&fresh).unwrap(),
        "tests/data/sample_scan.laz is stale: rerun make_sample"
    );
}

#[test]
fn info_describes_the_sample_in_text_and_json() {
    let sample = repo().join("tests/data/sample_scan.laz");
    let o = run(&["info", sample.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    for needle in [
        "LAZ 1.2, point format 3",
        "points:      3619",
        "scale:       0.01 0.01 0.01",
        "gps_time (double)",
        "classes:     1:8 2:2370 5:1031 6:210",
    ] {
        assert!(text.contains(needle), "{needle:?} not in\n{text}");
    }
    let o = run(&["info", "--json", sample.to_str().unwrap()]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = &v[0];
    assert_eq!(r["points"], 3619);
    assert_eq!(r["point_format"], 3);
    assert_eq!(r["version"], "1.2");
    let classes = r["classification"].as_object().unwrap();
    let total: u64 = classes.values().map(|c| c.as_u64().unwrap()).sum();
    assert_eq!(total, 3619);
    assert!(r["bbox"][0][0].as_f64().unwrap() >= 500_000.0);
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn info_reports_crs_of_real_files() {
    let f = repo().join("../shared/data/las/test1_4.las");
    let o = run(&["info", "--json", f.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v[0]["crs"]["wkt"].as_str().unwrap().contains("New Mexico"));
    assert_eq!(v[0]["classification"]["2"], 1000);
    // GeoTIFF keys: a projected EPSG code, and "user-defined" (32767) that is not one.
    let dir = f.parent().unwrap();
    let o = run(&[
        "info",
        "--json",
        dir.join("hexbin-crop.las").to_str().unwrap(),
        dir.join("autzen_trim.las").to_str().unwrap(),
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["crs"]["epsg_horizontal"], 32642);
    assert!(v[1]["crs"]["epsg_horizontal"].is_null() && v[1]["crs"]["wkt"].as_str().unwrap().contains("Lambert"));
}

#[test]
fn convert_round_trips_and_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("scan.las");
    synthetic::write_scan(&src, 3000, 5);
    let laz = tmp.path().join("scan.laz");
    let back = tmp.path().join("back.las");
    let o = run(&["convert", src.to_str().unwrap(), laz.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("converted 3000 points"));
    assert!(run(&[
        "convert",
        laz.to_str().unwrap(),
        back.to_str().unwrap(),
        "--chunk-points",
        "100"
    ])
    .status
    .success());
    let records = |p: &Path| {
        let (_, all) = pointclean_read(p);
        all
    };
    assert!(records(&src) == records(&back), "LAS→LAZ→LAS changed a record");
    assert!(std::fs::metadata(&laz).unwrap().len() < std::fs::metadata(&src).unwrap().len());
}

fn pointclean_read(p: &Path) -> (u64, Vec<u8>) {
    // Raw records after the header: compare LAS bodies byte for byte.
    let bytes = std::fs::read(p).unwrap();
    let offset = u32::from_le_bytes(bytes[96..100].try_into().unwrap()) as usize;
    let count = u32::from_le_bytes(bytes[107..111].try_into().unwrap()) as u64;
    (count, bytes[offset..].to_vec())
}

#[test]
fn convert_refuses_to_overwrite_its_input() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("a.las");
    synthetic::write_scan(&src, 100, 1);
    let before = std::fs::read(&src).unwrap();
    let o = run(&["convert", src.to_str().unwrap(), src.to_str().unwrap()]);
    assert_one_line_error(&o, "refusing to overwrite the input");
    // The same file spelt differently.
    let other = format!("{}/./a.las", tmp.path().display());
    let o = run(&["convert", src.to_str().unwrap(), &other]);
    assert_one_line_error(&o, "refusing to overwrite the input");
    assert_eq!(before, std::fs::read(&src).unwrap());
}

#[test]
fn bad_input_is_one_line_nonzero_and_leaves_no_output() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.las");
    let o = run(&["convert", "/nonexistent/x.las", out.to_str().unwrap()]);
    assert_one_line_error(&o, "/nonexistent/x.las");
    // A PLY whose body is cut short: the error names the file and the byte; nothing is left behind.
    let bad = tmp.path().join("bad.ply");
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    b.extend(std::iter::repeat_n(0u8, 12 * 999));
    std::fs::write(&bad, &b).unwrap();
    let o = run(&["convert", bad.to_str().unwrap(), out.to_str().unwrap()]);
    assert_one_line_error(&o, "bad.ply: truncated at byte");
    assert_eq!(std::fs::read(&bad).unwrap(), b, "input modified");
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        left,
        vec![std::ffi::OsString::from("bad.ply")],
        "output or temporary left behind"
    );
    // Unknown output extension, and info on a non-point file.
    let o = run(&[
        "convert",
        bad.to_str().unwrap(),
        tmp.path().join("x.doc").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let o = run(&["info", bad.to_str().unwrap()]);
    assert_one_line_error(&o, "bad.ply");
}

#[test]
fn stdin_and_stdout_streams() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("from_stdin.ply");
    let mut child = bin()
        .args(["convert", "-", out.to_str().unwrap()])
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(b"# x y z intensity\n1 2 3 4\n5 6 7 8\n")
        .unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(&["convert", out.to_str().unwrap(), "-", "--format", "xyz"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        String::from_utf8(o.stdout).unwrap(),
        "# x y z intensity\n1 2 3 4\n5 6 7 8\n"
    );
    let o = run(&["convert", out.to_str().unwrap(), "-", "--format", "las"]);
    assert_one_line_error(&o, "stdout");
}

fn write_sphere(path: &Path, n: usize) {
    let mut r = synthetic::Rng::new(3);
    let mut s = String::new();
    for _ in 0..n {
        let (z, t) = (r.uniform() * 2.0 - 1.0, r.uniform() * std::f64::consts::TAU);
        let q = (1.0 - z * z).sqrt();
        s += &format!("{} {} {}\n", q * t.cos(), q * t.sin(), z);
    }
    std::fs::write(path, s).unwrap();
}

/// A thin wall: two faces of `n` points each over the unit square at z = ±0.018 (4σ apart), Gaussian noise of σ
/// 0.009 along z; the first `n` points are the upper face.
fn write_thin_wall(path: &Path, n: usize) {
    let mut r = synthetic::Rng::new(5);
    let mut gauss = move || {
        let (u, v) = (r.uniform().max(1e-300), r.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let mut square = synthetic::Rng::new(6);
    let mut s = String::new();
    for face in [1.0, -1.0] {
        for _ in 0..n {
            let (x, y) = (square.uniform(), square.uniform());
            s += &format!("{x} {y} {}\n", face * 0.018 + 0.009 * gauss());
        }
    }
    std::fs::write(path, s).unwrap();
}

/// The mean z of a written cloud's first half less that of its second: a thin wall's thickness.
fn wall_thickness(path: &Path) -> f64 {
    let z: Vec<f64> = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().nth(2).unwrap().parse().unwrap())
        .collect();
    let half = z.len() / 2;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    mean(&z[..half]) - mean(&z[half..])
}

#[test]
fn the_faces_of_a_thin_wall_stay_apart_and_without_the_caps_they_merge() {
    let tmp = tempfile::tempdir().unwrap();
    let wall = tmp.path().join("wall.xyz");
    write_thin_wall(&wall, 3000);
    let input = wall_thickness(&wall);
    let thickness = |flags: &[&str]| {
        let out = tmp.path().join("out.xyz");
        let mut args = vec![
            "clean",
            wall.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--threads",
            "1",
        ];
        args.extend(flags);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        wall_thickness(&out)
    };
    let (capped, merged) = (thickness(&[]), thickness(&["--no-thin-walls"]));
    assert!(capped > 0.35 * input, "with the caps: {capped} of {input}");
    assert!(merged < 0.2 * input, "without: {merged} of {input}");
}

/// `pointclean eval --reference R --input I [--labels L --predicted P] [--json]`.
fn eval(reference: &Path, input: &Path, outliers: Option<(&Path, &Path)>, json: bool) -> Output {
    let mut args = vec![
        "eval",
        "--reference",
        reference.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
    ];
    if let Some((labels, predicted)) = outliers {
        args.extend([
            "--labels",
            labels.to_str().unwrap(),
            "--predicted",
            predicted.to_str().unwrap(),
        ]);
    }
    if json {
        args.push("--json");
    }
    run(&args)
}

#[test]
fn corrupt_then_eval_reports_the_papers_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = tmp.path().join("sphere.xyz");
    write_sphere(&clean, 5000);
    let noisy = tmp.path().join("noisy.ply");
    let labels = tmp.path().join("labels.txt");
    let args = |out: &Path| {
        vec![
            "corrupt".to_string(),
            clean.display().to_string(),
            "-o".into(),
            out.display().to_string(),
            "--noise".into(),
            "0.01".into(),
            "--outliers".into(),
            "0.3".into(),
            "--labels".into(),
            labels.display().to_string(),
            "--seed".into(),
            "4".into(),
        ]
    };
    let o = bin().args(args(&noisy)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("1500 outliers"), "{}", stderr(&o));
    // Reproducible.
    let again = tmp.path().join("again.ply");
    assert!(bin().args(args(&again)).output().unwrap().status.success());
    assert_eq!(std::fs::read(&noisy).unwrap(), std::fs::read(&again).unwrap());
    let text = std::fs::read_to_string(&labels).unwrap();
    assert_eq!(text.lines().filter(|l| *l == "1").count(), 1500);
    // Perfect predictions score 1; the noisy cloud is farther from the sphere than the sphere itself.
    let o = eval(&clean, &noisy, Some((&labels, &noisy)), true);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["outliers"]["f1"], 1.0);
    assert!(v["chamfer"].as_f64().unwrap() > 1e-4);
    // Each key once (a JSON reader keeps one of two equal keys and drops the other without a word).
    let json = String::from_utf8_lossy(&o.stdout);
    assert_eq!(json.matches("\"reference_points\"").count(), 1, "{json}");
    assert_eq!(json.matches("\"reference_sampled\"").count(), 1, "{json}");
    assert_eq!(
        (v["reference_points"].as_u64(), v["reference_sampled"].as_u64()),
        (Some(5000), Some(5000))
    );
    let o = eval(&clean, &clean, None, true);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["chamfer"], 0.0);
    // A cleaned copy carries the input's `outlier` column (the truth) through; its prediction is the class it got.
    let cleaned = tmp.path().join("cleaned.ply");
    let o = run(&[
        "clean",
        noisy.to_str().unwrap(),
        "-o",
        cleaned.to_str().unwrap(),
        "--no-denoise",
        "--outliers",
        "classify",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (info, all) = pointclean_io::read_all(&cleaned).unwrap();
    let cols = pointclean_io::columns(&info, &all).unwrap();
    let predicted: Vec<bool> = cols[info.schema.find("classification").unwrap()]
        .iter()
        .map(|&c| c == 7.0)
        .collect();
    let truth: Vec<bool> = text.lines().map(|l| l == "1").collect();
    let hits = truth.iter().zip(&predicted).filter(|(t, p)| **t && **p).count() as f64;
    let o = eval(&clean, &cleaned, Some((&labels, &cleaned)), true);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["outliers"]["recall"].as_f64().unwrap(), hits / 1500.0, "{v}");
    // Mismatched label counts are an error.
    std::fs::write(tmp.path().join("short.txt"), "0\n1\n").unwrap();
    let o = eval(&clean, &noisy, Some((&labels, &tmp.path().join("short.txt"))), false);
    assert_one_line_error(&o, "short.txt");
}

#[test]
fn corrupt_samples_meshes_uniformly() {
    let tmp = tempfile::tempdir().unwrap();
    let obj = tmp.path().join("quad.obj");
    std::fs::write(&obj, "v 0 0 0\nv 2 0 0\nv 2 1 0\nv 0 1 0\nf 1 2 3 4\n").unwrap();
    let out = tmp.path().join("quad.xyz");
    let o = run(&[
        "corrupt",
        obj.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--sample",
        "4000",
        "--seed",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&out).unwrap();
    let pts: Vec<Vec<f64>> = text
        .lines()
        .map(|l| l.split(' ').map(|w| w.parse().unwrap()).collect())
        .collect();
    assert_eq!(pts.len(), 4000);
    let left = pts.iter().filter(|p| p[0] < 1.0).count() as f64 / 4000.0;
    assert!((left - 0.5).abs() < 0.03, "{left}");
    assert!(pts
        .iter()
        .all(|p| p[2] == 0.0 && (0.0..=2.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1])));
}

#[test]
fn corrupt_writes_outliers_in_the_class_it_is_given() {
    let tmp = tempfile::tempdir().unwrap();
    let shape = tmp.path().join("ball.xyz");
    write_sphere(&shape, 2000);
    let classes = |class: Option<&str>| {
        let (out, labels) = (tmp.path().join("ball.las"), tmp.path().join("labels.txt"));
        let (o, l) = (out.to_str().unwrap(), labels.to_str().unwrap());
        let mut args = vec![
            "corrupt",
            shape.to_str().unwrap(),
            "-o",
            o,
            "--outliers",
            "0.2",
            "--labels",
            l,
        ];
        if let Some(c) = class {
            args.extend(["--outlier-class", c]);
        }
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let (info, all) = pointclean_io::read_all(&out).unwrap();
        let cols = pointclean_io::columns(&info, &all).unwrap();
        let class = cols[info.schema.find("classification").unwrap()].clone();
        let truth: Vec<bool> = std::fs::read_to_string(&labels)
            .unwrap()
            .lines()
            .map(|l| l == "1")
            .collect();
        assert_eq!(truth.iter().filter(|&&t| t).count(), 400);
        (class, truth)
    };
    let (class, truth) = classes(None);
    assert!(
        class.iter().zip(&truth).all(|(&c, &t)| c == if t { 7.0 } else { 1.0 }),
        "class 7 by default"
    );
    let (class, _) = classes(Some("1"));
    assert!(
        class.iter().all(|&c| c == 1.0),
        "--outlier-class 1: the labels only in the file"
    );
    assert!(!run(&["corrupt", "x.xyz", "-o", "y.las", "--outlier-class", "300"])
        .status
        .success());
}

#[test]
fn train_writes_a_loadable_model_and_refuses_test_shapes() {
    let tmp = tempfile::tempdir().unwrap();
    let shape = tmp.path().join("ball.xyz");
    write_sphere(&shape, 3000);
    let mesh = tmp.path().join("quad.obj");
    std::fs::write(&mesh, "v 0 0 0\nv 2 0 0\nv 2 1 0\nv 0 1 0\nf 1 2 3 4\n").unwrap();
    let out = tmp.path().join("run");
    let config = serde_json::json!({
        "preset": "tiny", "stage": "denoise", "head": "center",
        "shapes": [shape, mesh], "validation": [shape], "mesh_points": 3000,
        "noise_levels": [0.01], "validation_draws": 3,
        "options": { "epochs": 2, "batch": 16, "patches_per_example": 32, "optimizer": {"kind": "sgd", "lr": 0.01, "momentum": 0.9},
                     "denoise_loss": "nearest_clean", "alpha": 0.99, "seed": 3, "early_stop": null, "threads": 1 },
        "out": out,
    });
    let cfg = tmp.path().join("train.json");
    std::fs::write(&cfg, serde_json::to_string(&config).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("2 epochs"), "{}", stderr(&o));
    assert!(stderr(&o).contains("1 validation shapes × 3 draws"), "{}", stderr(&o));
    let model: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("model.json")).unwrap()).unwrap();
    assert_eq!(model["config"]["preset"], "tiny");
    assert_eq!(model["training"]["radius"], "relative:0.05");
    assert!(out.join("model.safetensors").exists());
    // A test shape in the list is refused before anything is trained.
    let test_shape = tmp.path().join("dragon100k.xyz");
    std::fs::copy(&shape, &test_shape).unwrap();
    let mut bad = config.clone();
    bad["shapes"] = serde_json::json!([test_shape]);
    std::fs::write(&cfg, serde_json::to_string(&bad).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert_one_line_error(&o, "dragon100k.xyz: one of the paper's test shapes");
    // The Chamfer loss scores a dense head's predictions as a set: refused for the centre head, trained for the dense.
    let mut chamfer = config.clone();
    chamfer["options"]["denoise_loss"] = serde_json::json!("chamfer");
    chamfer["options"]["epochs"] = serde_json::json!(1);
    chamfer["out"] = serde_json::json!(tmp.path().join("run-chamfer"));
    std::fs::write(&cfg, serde_json::to_string(&chamfer).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert_one_line_error(&o, "it needs a dense denoiser");
    chamfer["head"] = serde_json::json!("dense");
    // Relief on the clean shapes (here beside the Chamfer loss): waves steep enough to fold space are refused.
    chamfer["relief"] =
        serde_json::json!({"share": 0.5, "wavelengths": [0.02, 0.05], "amplitude": [0.1, 0.2], "waves": 1});
    std::fs::write(&cfg, serde_json::to_string(&chamfer).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert_one_line_error(&o, "stay below 1");
    chamfer["relief"]["amplitude"] = serde_json::json!([0.01, 0.05]);
    std::fs::write(&cfg, serde_json::to_string(&chamfer).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let model: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("run-chamfer/model.json")).unwrap()).unwrap();
    assert_eq!(model["training"]["options"]["denoise_loss"], "chamfer", "{model}");
    let data = model["training"]["data"].as_array().unwrap();
    assert!(
        data.iter()
            .any(|d| d.as_str().unwrap().starts_with("relief: share 0.5")),
        "{data:?}"
    );
    // An input transform reading part of each patch: outside 2..=N refused, else recorded in the model.
    let mut part = config.clone();
    part["options"]["epochs"] = serde_json::json!(1);
    part["out"] = serde_json::json!(tmp.path().join("run-stn"));
    part["stn_points"] = serde_json::json!(1);
    std::fs::write(&cfg, serde_json::to_string(&part).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert_one_line_error(&o, "stn_points 1 (the preset's STN reads 2 to 16 rows");
    part["stn_points"] = serde_json::json!(8);
    std::fs::write(&cfg, serde_json::to_string(&part).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let model: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("run-stn/model.json")).unwrap()).unwrap();
    assert_eq!(model["config"]["stn_points"], 8, "{model}");
    // Real scans train the outlier stage beside the shapes, at their own density's radius; not the denoiser.
    let sample = repo().join("tests/data/sample_scan.laz");
    let mut scans = config.clone();
    scans["stage"] = serde_json::json!("outliers");
    scans["head"] = serde_json::json!("dense");
    scans["scans"] = serde_json::json!([sample]);
    scans["options"]["epochs"] = serde_json::json!(1);
    scans["options"]["outlier_loss"] = serde_json::json!("bce");
    scans["out"] = serde_json::json!(tmp.path().join("run-scans"));
    std::fs::write(&cfg, serde_json::to_string(&scans).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("1 scans (radius"), "{}", stderr(&o));
    let model: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("run-scans/model.json")).unwrap()).unwrap();
    let data = model["training"]["data"].as_array().unwrap();
    assert!(
        data.iter().any(|d| d.as_str().unwrap().starts_with("scan:")),
        "{data:?}"
    );
    assert_eq!(model["training"]["patch_scale"], 1.0);
    // Airborne tiles with airborne noise planted per epoch: the outlier stage only.
    let mut als = scans.clone();
    als["scans"] = serde_json::json!([]);
    als["als_scans"] = serde_json::json!([sample]);
    als["out"] = serde_json::json!(tmp.path().join("run-als"));
    std::fs::write(&cfg, serde_json::to_string(&als).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("1 airborne tiles with planted airborne noise"),
        "{}",
        stderr(&o)
    );
    let model: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("run-als/model.json")).unwrap()).unwrap();
    let data = model["training"]["data"].as_array().unwrap();
    assert!(data.iter().any(|d| d.as_str().unwrap().starts_with("als:")), "{data:?}");
    als["stage"] = serde_json::json!("denoise");
    std::fs::write(&cfg, serde_json::to_string(&als).unwrap()).unwrap();
    assert_one_line_error(
        &run(&["train", cfg.to_str().unwrap()]),
        "als_scans train the outlier stage",
    );
    // Smaller outlier patches: recorded in the model, which `clean` then cuts its outlier patches with.
    scans["patch_scale"] = serde_json::json!(0.4);
    scans["out"] = serde_json::json!(tmp.path().join("run-small"));
    std::fs::write(&cfg, serde_json::to_string(&scans).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let small = tmp.path().join("run-small/model.json");
    let model: serde_json::Value = serde_json::from_slice(&std::fs::read(&small).unwrap()).unwrap();
    assert_eq!(model["training"]["patch_scale"], 0.4);
    let clean = |extra: &[&str]| {
        let mut args = vec!["--outlier-model", small.to_str().unwrap()];
        args.extend_from_slice(extra);
        let r = outlier_report(&sample, tmp.path(), &args);
        r["outlier_radius"].as_f64().unwrap() / r["radius"].as_f64().unwrap()
    };
    assert!((clean(&[]) - 0.4).abs() < 1e-9, "the model's fraction by default");
    assert!(
        (clean(&["--outlier-radius", "0.7"]) - 0.7).abs() < 1e-9,
        "or the flag's"
    );
    scans["patch_scale"] = serde_json::json!(1.5);
    std::fs::write(&cfg, serde_json::to_string(&scans).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert_one_line_error(&o, "patch_scale 1.5");
    scans["patch_scale"] = serde_json::json!(1.0);
    scans["stage"] = serde_json::json!("denoise");
    std::fs::write(&cfg, serde_json::to_string(&scans).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert_one_line_error(&o, "scans train the outlier stage only");
    scans.as_object_mut().unwrap().remove("scans");
    scans["patch_scale"] = serde_json::json!(0.5);
    std::fs::write(&cfg, serde_json::to_string(&scans).unwrap()).unwrap();
    let o = run(&["train", cfg.to_str().unwrap()]);
    assert_one_line_error(&o, "for the outlier stage only");
}

#[test]
fn bench_passes_measures_each_count_and_refuses_test_shapes() {
    let tmp = tempfile::tempdir().unwrap();
    let shape = tmp.path().join("ball.xyz");
    write_sphere(&shape, 3000);
    let csv = tmp.path().join("passes.csv");
    // Two levels (0 and 1 %) of the sphere, radius 0.2, one thread, and the flags of each run.
    let bench_passes = |extra: &[&str], out: &Path| {
        let (shape, out) = (shape.to_str().unwrap(), out.to_str().unwrap());
        let mut args = vec!["bench", "passes", "--shapes", shape, "--levels", "0", "0.01"];
        args.extend(["--radius", "0.2", "--threads", "1", "--out", out]);
        args.extend(extra);
        run(&args)
    };
    let o = bench_passes(
        &["--passes", "0", "1", "--steps", "1", "2", "--scales", "1", "0.5"],
        &csv,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).collect();
    // Per level: 0 passes once, 1 × 1 and 1 × 2 at each patch scale, and the schedule.
    assert_eq!(rows.len(), 2 * 6, "{text}");
    let chamfer = |r: &str| r.rsplit(',').next().unwrap().parse::<f64>().unwrap();
    assert_eq!(chamfer(rows[0]), 0.0, "a clean cloud left alone: {}", rows[0]);
    assert!(
        rows[6].contains(",0,1,1,") && chamfer(rows[6]) > 0.0,
        "noise is measured: {}",
        rows[6]
    );
    assert!(rows[10].contains(",1,2,0.5,"), "the smaller patches: {}", rows[10]);
    assert_ne!(chamfer(rows[10]), chamfer(rows[8]), "they move points otherwise");
    // A candidate schedule given as knots runs in the `auto` column: one knot without the thin-wall caps (kept
    // with `--knots`; this sparse sphere reads partly as two sheets) is a constant schedule.
    let knots = tmp.path().join("knots.csv");
    let o = bench_passes(&["--passes", "0", "--no-thin-walls", "--knots", "0:1:2:0.5"], &knots);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&knots).unwrap();
    let auto = text.lines().last().unwrap();
    assert!(auto.contains(",auto,"), "{text}");
    assert_eq!(chamfer(auto), chamfer(rows[10]), "one knot = the fixed 1 × 2 at 0.5 r");
    // A fifth number is the jet's weight: 0 is the network alone, a half of the jet moves points otherwise.
    for (jet, same) in [("0", true), ("0.5", false)] {
        let knot = format!("0:1:2:0.5:{jet}");
        let o = bench_passes(&["--passes", "0", "--no-thin-walls", "--knots", &knot], &knots);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&knots).unwrap();
        let auto = chamfer(text.lines().last().unwrap());
        assert_eq!(
            auto == chamfer(rows[10]),
            same,
            "jet {jet}: {auto} against {}",
            chamfer(rows[10])
        );
    }
    for bad in [
        "0.1:1:1",
        "0:1:2:1.5",
        "0:1:0:1",
        "a:1:1:1",
        "0:1:2:0.5:1.5",
        "0:1:2:0.5:0:1",
        "0:1:2:0.5:0:32:1",
    ] {
        assert_one_line_error(&bench_passes(&["--passes", "0", "--knots", bad], &knots), bad);
    }
    // `--max-points`: every third point of the sphere, named with its count; its noise estimate is its own.
    let sparse = tmp.path().join("sparse.csv");
    let o = bench_passes(&["--passes", "0", "--max-points", "1000"], &sparse);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&sparse).unwrap();
    let noise = |r: &str| r.split(',').nth(2).unwrap().parse::<f64>().unwrap();
    let last = text.lines().last().unwrap();
    assert!(last.starts_with("ball (1000 points),0.01,"), "{text}");
    assert_ne!(noise(last), noise(rows[6]), "{last} against {}", rows[6]);
    // `--density`: a table that maps every wide estimate to 0 gives every point the first knot (no passes), so
    // the `auto` column is the noisy input; `--no-density` reads the 16-point estimate alone, and the noisy
    // sphere moves. The CSV keeps both estimates.
    let density = tmp.path().join("density.csv");
    for (flags, moves) in [(&["--density", "0:0", "1:0"][..], false), (&["--no-density"][..], true)] {
        let mut args = vec!["--passes", "0"];
        args.extend(flags);
        let o = bench_passes(&args, &density);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&density).unwrap();
        assert!(
            text.starts_with("shape,level,noise_median,noise_p99,narrow_median,wide_median,"),
            "{text}"
        );
        let lines: Vec<&str> = text.lines().collect();
        let (input, auto) = (lines[lines.len() - 2], lines[lines.len() - 1]);
        assert!(input.contains(",0.01,") && auto.contains(",auto,"), "{text}");
        assert_eq!(chamfer(auto) != chamfer(input), moves, "{flags:?}: {text}");
    }
    for bad in [
        &["0.1", "1:1"][..],
        &["a:1", "1:1"],
        &["0:0", "1:-1"],
        &["0:0", "0:1"],
        &["0:0"],
    ] {
        let mut args = vec!["--passes", "0", "--density"];
        args.extend(bad);
        assert_one_line_error(&bench_passes(&args, &density), "--density");
    }
    // `--no-sparse-jet`: the sphere thinned to 1,000 points reads its 16-point estimate above its
    // density-corrected key, so the extra jet moves its `auto` column; without it the column is another.
    let jets = tmp.path().join("jets.csv");
    let auto_of = |flags: &[&str]| {
        let mut args = vec!["--passes", "0", "--max-points", "1000"];
        args.extend(flags);
        let o = bench_passes(&args, &jets);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&jets).unwrap();
        chamfer(text.lines().last().unwrap())
    };
    let (calibrated, without) = (auto_of(&[]), auto_of(&["--no-sparse-jet"]));
    assert_ne!(calibrated, without, "the extra jet on the sparse sphere");
    // `--sparse-jet`: the calibrated values written out are the default; weight 0 is none at all.
    let j = pointclean_pipeline::SPARSE_JET;
    let flag = |weight: f64| {
        let [a, b, c, d] = j.keys;
        format!("{}:{}:{a}:{b}:{c}:{d}:{weight}:{}", j.ratio.0, j.ratio.1, j.points)
    };
    assert_eq!(auto_of(&["--sparse-jet", &flag(j.weight)]), calibrated);
    assert_eq!(auto_of(&["--sparse-jet", &flag(0.0)]), without);
    for bad in [
        "1.15:1:0.02:0.028:0.07:0.08:0.6:64",
        "1:1.15:0.028:0.02:0.07:0.08:0.6:64",
        "1:1.15:0.02:0.028:0.07:0.08:1.5:64",
        "1:1.15:0.02:0.028:0.07:0.08:0.6:500",
        "1:1.15:0.02:0.028:0.07:0.08:0.6",
        "1:1.15:a:0.028:0.07:0.08:0.6:64",
    ] {
        assert_one_line_error(
            &bench_passes(&["--passes", "0", "--sparse-jet", bad], &jets),
            "--sparse-jet",
        );
    }
    // `--thin-walls`: the calibrated caps written out are the default; caps at the knots' largest values
    // change nothing, so they are `--no-thin-walls`.
    let t = pointclean_pipeline::THIN_WALLS;
    let walls = |scale: f64, step: f64, passes: f64, points: f64| {
        let (k, d) = (t.kurtosis, t.drift);
        format!("{}:{}:{}:{}:{scale}:{step}:{passes}:{points}", k.0, k.1, d.0, d.1)
    };
    let (scale, step, passes, points) = (t.scale, t.step, t.passes, t.jet_points);
    assert_eq!(
        auto_of(&["--thin-walls", &walls(scale, step, passes, points)]),
        calibrated
    );
    assert_eq!(
        auto_of(&["--thin-walls", &walls(1.0, 2.5, 4.0, 128.0)]),
        auto_of(&["--no-thin-walls"])
    );
    for bad in [
        "-0.75:-0.45:0.045:-4.3:0.4:1:2:32",
        "-0.45:-0.75:-0.045:-4.3:0.4:1:2:32",
        "-0.45:-0.75:0.045:-4.3:1.5:1:2:32",
        "-0.45:-0.75:0.045:-4.3:0.4:1:2:500",
        "-0.45:-0.75:0.045:-4.3:0.4:1:2",
    ] {
        assert_one_line_error(
            &bench_passes(&["--passes", "0", "--thin-walls", bad], &jets),
            "--thin-walls",
        );
    }
    let dragon = tmp.path().join("dragon100k.xyz");
    std::fs::copy(&shape, &dragon).unwrap();
    let o = run(&["bench", "passes", "--shapes", dragon.to_str().unwrap()]);
    assert_one_line_error(&o, "one of the paper's test shapes");
}

#[test]
fn a_closed_stdout_ends_the_run_quietly() {
    // `pointclean convert scan.las - | head -1`: the reader leaves early; no panic, no error line, status 0.
    use std::io::{BufRead, BufReader};
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("scan.las");
    synthetic::write_scan(&src, 50_000, 9);
    let mut child = bin()
        .args(["convert", src.to_str().unwrap(), "-", "--format", "xyz"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(first.starts_with("# x y z"));
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{:?} {}", o.status, stderr(&o));
    assert!(stderr(&o).is_empty(), "{}", stderr(&o));
}

#[test]
fn clean_runs_on_the_sample_with_the_default_model_and_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let sample = repo().join("tests/data/sample_scan.laz");
    let out = tmp.path().join("cleaned.laz");
    let report = tmp.path().join("report.json");
    let o = run(&[
        "clean",
        sample.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    // The sample is a small airborne tile: its planted noise is classified, its noisy ground and roof are
    // denoised, its trees left alone, and the summary says so.
    assert!(
        err.contains("points/s")
            && err.contains("3619 points")
            && err.contains("8 outliers (airborne: 4 low, 4 high; classified 7)")
            && err.contains("not denoised: 1039 by class"),
        "summary: {err}"
    );
    assert!(
        !err.contains("never trained"),
        "the default model is a trained one: {err}"
    );
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["points_in"], 3619);
    assert_eq!(r["points_out"], 3619, "classify mode writes every point");
    assert_eq!(r["outlier_mode"], "classify");
    assert!(r["radius"].as_f64().unwrap() > 0.0);
    let outlier_radius = r["outlier_radius"].as_f64().unwrap();
    assert!(outlier_radius > 0.0 && outlier_radius <= r["radius"].as_f64().unwrap());
    let a = &r["airborne"];
    assert_eq!((a["low_noise"].as_u64(), a["high_noise"].as_u64()), (Some(4), Some(4)));
    assert_eq!(
        a["left_by_class"], 1039,
        "the trees (class 5) and the eight noise points (class 1)"
    );
    assert!(
        a["ground_noise"].as_f64().unwrap() > 0.1,
        "the noisy ground passes the gate: {a}"
    );
    assert!(r["moved"].as_u64().unwrap() > 2000, "ground and roof denoised");
    let o = run(&["info", out.to_str().unwrap()]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("3619") && text.contains(" 7:8"),
        "the eight noise points are class 7: {text}"
    );
}

#[test]
fn clean_refuses_bad_input_and_its_own_input_in_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    // Truncated LAS: the header promises more records than the file holds.
    let las = tmp.path().join("scan.las");
    synthetic::write_scan(&las, 500, 1);
    let mut bytes = std::fs::read(&las).unwrap();
    bytes.truncate(bytes.len() - 200);
    let bad = tmp.path().join("bad.las");
    std::fs::write(&bad, &bytes).unwrap();
    let out = tmp.path().join("out.las");
    let o = run(&["clean", bad.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert_one_line_error(&o, "bad.las");
    assert!(!out.exists(), "no output on failure");
    assert_eq!(std::fs::read(&bad).unwrap(), bytes, "input untouched");
    // Its own input, spelt differently.
    let before = std::fs::read(&las).unwrap();
    let same = format!("{}/./scan.las", tmp.path().display());
    let o = run(&["clean", las.to_str().unwrap(), "-o", &same]);
    assert_one_line_error(&o, "refusing to overwrite");
    assert_eq!(std::fs::read(&las).unwrap(), before);
    // Flags that make no run.
    let o = run(&[
        "clean",
        las.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--radius=-3",
    ]);
    assert_one_line_error(&o, "--radius");
    let o = run(&[
        "clean",
        las.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--memory-limit",
        "2 parsecs",
    ]);
    assert_one_line_error(&o, "--memory-limit");
    for name in ["--outlier-radius", "--denoise-radius"] {
        for bad in ["0", "1.5", "half"] {
            let flag = format!("{name}={bad}");
            let o = run(&["clean", las.to_str().unwrap(), "-o", out.to_str().unwrap(), &flag]);
            assert_one_line_error(&o, name);
        }
    }
    for bad in ["-1", "inf", "NaN"] {
        let flag = format!("--centre-weight={bad}");
        let o = run(&["clean", las.to_str().unwrap(), "-o", out.to_str().unwrap(), &flag]);
        assert_one_line_error(&o, "--centre-weight");
    }
    for name in ["--isolation", "--off-surface"] {
        for bad in ["1", "0.5", "never", "inf"] {
            let flag = format!("{name}={bad}");
            let o = run(&["clean", las.to_str().unwrap(), "-o", out.to_str().unwrap(), &flag]);
            assert_one_line_error(&o, name);
        }
    }
    for bad in ["many", "-2"] {
        let flag = format!("--iterations={bad}");
        let o = run(&["clean", las.to_str().unwrap(), "-o", out.to_str().unwrap(), &flag]);
        assert_one_line_error(&o, "--iterations");
    }
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 2, "only the two inputs remain: {left:?}");
}

#[test]
fn clean_removes_outliers_from_ply_by_default_and_writes_scores() {
    let tmp = tempfile::tempdir().unwrap();
    let las = tmp.path().join("scan.las");
    synthetic::write_points(&las, synthetic::noisy_scan_points(3000, 2, 0.05));
    let ply = tmp.path().join("clean.ply");
    let o = run(&[
        "clean",
        las.to_str().unwrap(),
        "-o",
        ply.to_str().unwrap(),
        "--scores",
        "--no-denoise",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (info, all) = pointclean_io::read_all(&ply).unwrap();
    let s = info.schema.find("outlier_score").expect("score attribute");
    let pointclean_io::Attributes::Columns(cols) = &all.attributes else {
        unreachable!()
    };
    assert!(all.len() < 3000, "remove mode drops the outliers it found");
    assert!(
        cols[s].iter().all(|&v| (0.0..=0.5).contains(&v)),
        "only inliers are left"
    );
}

#[cfg(unix)]
#[test]
fn ctrl_c_stops_clean_and_leaves_neither_output_nor_scratch() {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("in.las");
    synthetic::write_points(&input, synthetic::noisy_scan_points(300_000, 4, 0.02));
    let work = tmp.path().join("work");
    std::fs::create_dir(&work).unwrap();
    let out = work.join("out.las");
    let child = bin()
        .args(["clean", input.to_str().unwrap(), "-o", out.to_str().unwrap()])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the run has its scratch directories (it is binning or cleaning), then interrupt it.
    let start = std::time::Instant::now();
    while std::fs::read_dir(&work).unwrap().count() == 0 {
        assert!(start.elapsed().as_secs() < 60, "the run never started");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let o = child.wait_with_output().unwrap();
    assert!(!o.status.success(), "an interrupted run fails");
    assert_one_line_error(&o, "interrupted");
    let left: Vec<_> = std::fs::read_dir(&work).unwrap().collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn the_isolation_test_adds_flags_to_the_networks_and_off_leaves_them_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let las = tmp.path().join("scan.las");
    synthetic::write_points(&las, synthetic::noisy_scan_points(6000, 4, 0.05));
    let flagged = |extra: &[&str]| outlier_report(&las, tmp.path(), extra)["outliers"].as_u64().unwrap();
    let (off, default, eager) = (
        flagged(&["--isolation", "off", "--off-surface", "off"]),
        flagged(&["--off-surface", "off"]),
        flagged(&["--isolation", "1.2", "--off-surface", "off"]),
    );
    assert!(
        off <= default && default < eager,
        "network alone {off}, factor 3 {default}, factor 1.2 {eager}"
    );
}

/// An 80 × 80 m ground grid (1 m spacing) with Gaussian noise `sigma` (m), and 20 returns 2 m above it.
fn ground_with_strays(sigma: f64) -> Vec<las::Point> {
    let mut r = synthetic::Rng::new(11);
    let mut gauss = move || {
        let (u, v) = (1.0 - r.uniform(), r.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let at = |x: f64, y: f64, z: f64| las::Point {
        x: 500_000.0 + x,
        y: 4_100_000.0 + y,
        z: ((100.0 + z) * 100.0).round() / 100.0,
        classification: las::point::Classification::Ground,
        gps_time: Some(0.0),
        color: Some(las::Color::default()),
        ..Default::default()
    };
    let mut pts: Vec<las::Point> = (0..80 * 80)
        .map(|i| at((i % 80) as f64, (i / 80) as f64, sigma * gauss()))
        .collect();
    for k in 0..20 {
        pts.push(at(10.5 + 15.0 * (k % 5) as f64, 10.5 + 15.0 * (k / 5) as f64, 2.0));
    }
    pts
}

#[test]
fn the_off_surface_test_finds_returns_just_above_the_ground_and_follows_its_noise() {
    let tmp = tempfile::tempdir().unwrap();
    let flagged = |name: &str, sigma: f64, extra: &[&str]| {
        let las = tmp.path().join(name);
        synthetic::write_points(&las, ground_with_strays(sigma));
        outlier_report(&las, tmp.path(), extra)["outliers"].as_u64().unwrap()
    };
    // On clean ground the returns 2 m up (two spacings: too close for the isolation test) are found.
    let (off, default) = (
        flagged("clean.las", 0.0, &["--off-surface", "off"]),
        flagged("clean.las", 0.0, &[]),
    );
    assert!(default >= off + 15, "without it {off}, with it {default}");
    // The report says which test flagged what, in one tile or many.
    for tiles in [&[][..], &["--tile-size", "20"][..]] {
        let r = outlier_report(&tmp.path().join("clean.las"), tmp.path(), tiles);
        let by = &r["outliers_by"];
        let part = |k: &str| by[k].as_u64().unwrap();
        assert_eq!(
            part("network") + part("isolation") + part("off_surface"),
            default,
            "{r}"
        );
        assert_eq!(part("off_surface"), default - off, "{r}");
        assert!(
            r["tiles"].as_u64().unwrap() >= if tiles.is_empty() { 1 } else { 9 },
            "{r}"
        );
    }
    // On ground with 0.3 m of noise they are within its spread × 24; a factor of 1.5 finds them again.
    let (off, default, eager) = (
        flagged("noisy.las", 0.3, &["--off-surface", "off"]),
        flagged("noisy.las", 0.3, &[]),
        flagged("noisy.las", 0.3, &["--off-surface", "1.5"]),
    );
    assert!(
        default <= off + 5 && eager >= default + 20,
        "noisy: without it {off}, factor 24 {default}, factor 1.5 {eager}"
    );
}

#[test]
fn bench_throughput_cleans_given_clouds_and_reads_the_networks_against_gemm() {
    let tmp = tempfile::tempdir().unwrap();
    let wall = tmp.path().join("wall.xyz");
    write_thin_wall(&wall, 1500);
    let json = tmp.path().join("t.json");
    let args = ["bench", "throughput", "--presets", "fast", "--threads", "1", "--inputs"];
    let o = run(&[&args[..], &[wall.to_str().unwrap(), "--json", json.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("gemm on the engine's layer shapes, threads 1:"),
        "{table}"
    );
    let rows: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let row = &rows[0];
    assert_eq!(row["points"], 3000);
    let patches = row["report"]["denoise_patches"].as_u64().unwrap();
    let rows = row["report"]["denoise_rows"].as_u64().unwrap();
    assert!(patches > 0 && rows > 0 && rows <= patches * 128, "{row}");
    assert!(table.contains("% filled)"), "{table}");
    let (net, gemm) = (
        row["network_gflops"][1].as_f64().unwrap(),
        row["gemm_gflops"].as_f64().unwrap(),
    );
    assert!(net > 0.0 && gemm > 0.0, "{net} / {gemm}");
    assert!(
        std::fs::read_dir(tmp.path()).unwrap().count() == 2,
        "the input untouched, nothing else left"
    );
    let o = run(&[
        "bench",
        "throughput",
        "--presets",
        "paper",
        "--inputs",
        wall.to_str().unwrap(),
    ]);
    assert_one_line_error(&o, "--inputs");
}

#[test]
fn bench_quality_runs_the_levels_it_is_given() {
    let tmp = tempfile::tempdir().unwrap();
    let shape = tmp.path().join("ball.xyz");
    write_sphere(&shape, 2000);
    let out = tmp.path().join("q");
    let o = run(&[
        "bench",
        "quality",
        "--shapes",
        shape.to_str().unwrap(),
        "--skip-ours",
        "--levels",
        "0.005",
        "--outlier-levels",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("quality.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert!(!rows.is_empty());
    assert!(
        rows.iter().all(|r| r.starts_with("denoise,ball,0.005,")),
        "only the one denoising level, no outlier sets: {rows:?}"
    );
    let md = std::fs::read_to_string(out.join("quality.md")).unwrap();
    assert!(!md.contains("Outliers ("), "no empty outlier tables: {md}");
}

#[test]
fn a_cloud_that_reads_noise_free_is_not_denoised_unless_asked() {
    // A 100 × 100 grid (spacing 1) on z = 0 with ripples of a 2.5-spacing wavelength over x ≥ 50: detail that
    // reads as noise to the local estimate, on a cloud whose other half reads noise-free.
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("rippled.xyz");
    let k = std::f64::consts::TAU / 2.5;
    let mut text = String::new();
    for i in 0..10_000 {
        let (x, y) = ((i % 100) as f64, (i / 100) as f64);
        let z = if x >= 50.0 {
            0.5 * (k * x).sin() * (k * y).sin()
        } else {
            0.0
        };
        text += &format!("{x} {y} {z}\n");
    }
    std::fs::write(&input, &text).unwrap();
    let output = tmp.path().join("out.xyz");
    let clean = |extra: &[&str]| -> (String, String, serde_json::Value) {
        let mut flags = vec!["--no-outliers", "--radius", "14"];
        flags.extend_from_slice(extra);
        let (err, report) = clean_with_report(&input, &output, tmp.path(), &flags);
        (err, std::fs::read_to_string(&output).unwrap(), report)
    };
    let (err, out, report) = clean(&[]);
    assert!(
        err.contains("0 moved (not denoised: ") && err.contains("--noise-free off"),
        "{err}"
    );
    let share = report["noise_free_share"].as_f64().unwrap();
    assert!(share > 0.3 && share < 0.7, "{share}");
    assert_eq!(report["iterations"], 0);
    let values = |s: &str| -> Vec<f64> { s.split_whitespace().filter_map(|t| t.parse().ok()).collect() };
    assert_eq!(values(&out), values(&text), "every point where it was");
    // One verdict for the whole cloud, whatever the tiles and threads.
    let (err, tiled, report) = clean(&["--tile-size", "20", "--threads", "1"]);
    assert!(
        report["tiles"].as_u64().unwrap() > 1 && err.contains("not denoised"),
        "{err}"
    );
    assert_eq!((tiled, report["noise_free_share"].as_f64()), (out, Some(share)));
    // Off, or a share above what the cloud reads: the ripples are denoised.
    for extra in [&["--noise-free", "off"][..], &["--noise-free", "0.9"]] {
        let (err, out, report) = clean(extra);
        assert!(
            err.contains("passes per point") && report["moved"].as_u64().unwrap() > 1000,
            "{err}"
        );
        assert_ne!(values(&out), values(&text));
        assert_eq!(report["noise_free_share"].is_null(), extra[1] == "off");
    }
    // A fixed pass count denoises every cloud; the flag then makes no sense.
    let out = tmp.path().join("fixed.xyz");
    for (flags, needle) in [
        (&["--iterations", "2", "--noise-free", "0.2"][..], "--iterations auto"),
        (&["--noise-free", "1.5"], "(0, 1]"),
    ] {
        let mut args = vec!["clean", input.to_str().unwrap(), "-o", out.to_str().unwrap()];
        args.extend(flags);
        assert_one_line_error(&run(&args), needle);
        assert!(!out.exists());
    }
}

#[test]
fn a_cloud_crowded_with_outliers_gets_the_spacing_test_and_a_clean_one_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let sphere = tmp.path().join("sphere.xyz");
    write_sphere(&sphere, 10_000);
    // A copy with `share` of its points replaced by uniform outliers, and its labels.
    let corrupt = |share: &str| {
        let (cloud, labels) = (
            tmp.path().join(format!("{share}.ply")),
            tmp.path().join(format!("{share}.txt")),
        );
        let o = run(&[
            "corrupt",
            sphere.to_str().unwrap(),
            "-o",
            cloud.to_str().unwrap(),
            "--noise",
            "0.005",
            "--outliers",
            share,
            "--outlier-kind",
            "uniform",
            "--labels",
            labels.to_str().unwrap(),
            "--seed",
            "2",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        (cloud, labels)
    };
    // `clean --no-denoise --outliers classify FLAGS…` into `name`: its summary, report and recall / F1.
    let clean = |input: &Path, labels: &Path, name: &str, flags: &[&str]| {
        let out = tmp.path().join(name);
        let mut all = vec!["--no-denoise", "--outliers", "classify"];
        all.extend_from_slice(flags);
        let (err, report) = clean_with_report(input, &out, tmp.path(), &all);
        let o = eval(&sphere, &out, Some((labels, &out)), true);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let scores = (
            v["outliers"]["recall"].as_f64().unwrap(),
            v["outliers"]["f1"].as_f64().unwrap(),
        );
        (err, report, scores, std::fs::read(&out).unwrap())
    };

    let (crowded, labels) = corrupt("0.3");
    let (err, report, (recall, f1), bytes) = clean(&crowded, &labels, "crowded.ply", &[]);
    let share = report["contaminated_share"].as_f64().unwrap();
    assert!(share > 0.1, "the network flags {share} of the crowded sphere");
    assert!(report["typical_spacing"].as_f64().unwrap() > 0.0, "{report}");
    let added = report["outliers_by"]["spacing"].as_u64().unwrap();
    assert!(added > 0, "{report}");
    assert!(err.contains(&format!("spacing {added} (the network flags")), "{err}");
    let (_, off, (recall_off, f1_off), _) = clean(&crowded, &labels, "off.ply", &["--spacing", "off"]);
    assert!(
        off["typical_spacing"].is_null() && off["outliers_by"]["spacing"] == 0,
        "{off}"
    );
    assert!(
        recall > recall_off && f1 > f1_off,
        "recall {recall_off} → {recall}, F1 {f1_off} → {f1}"
    );
    // One verdict for the whole cloud, whatever the tiles and threads.
    let (_, tiled, _, tiled_bytes) = clean(
        &crowded,
        &labels,
        "tiled.ply",
        &["--tile-size", "1.0", "--threads", "1"],
    );
    assert!(tiled["tiles"].as_u64().unwrap() > 1, "{tiled}");
    assert_eq!(tiled["contaminated_share"], report["contaminated_share"]);
    assert_eq!(tiled_bytes, bytes, "the same flags in one tile and in many");

    // 1 % outliers: the check stops at its probes, the test does not run, and the flags are those without it.
    let (light, labels) = corrupt("0.01");
    let (err, report, _, bytes) = clean(&light, &labels, "light.ply", &[]);
    assert!(report["contaminated_share"].as_f64().unwrap() < 0.05, "{report}");
    assert!(report["typical_spacing"].is_null() && !err.contains("spacing"), "{err}");
    let (_, _, _, off_bytes) = clean(&light, &labels, "light-off.ply", &["--spacing", "off"]);
    assert_eq!(bytes, off_bytes);
    let (_, forced, _, _) = clean(&light, &labels, "forced.ply", &["--contaminated", "0"]);
    assert!(
        forced["typical_spacing"].as_f64().unwrap() > 0.0,
        "--contaminated 0 runs the test: {forced}"
    );

    let out = tmp.path().join("refused.ply");
    for (flags, needle) in [
        (&["--spacing", "1"][..], "--spacing 1"),
        (&["--contaminated", "1.5"][..], "--contaminated 1.5"),
        (
            &["--spacing", "off", "--contaminated", "0.2"][..],
            "spacing test is off",
        ),
    ] {
        let mut args = vec!["clean", light.to_str().unwrap(), "-o", out.to_str().unwrap()];
        args.extend_from_slice(flags);
        assert_one_line_error(&run(&args), needle);
        assert!(!out.exists());
    }
}

#[test]
fn corrupt_als_plants_labelled_noise_and_keeps_every_real_record() {
    let tmp = tempfile::tempdir().unwrap();
    let sample = repo().join("tests/data/sample_scan.laz");
    let out = tmp.path().join("planted.laz");
    let labels = tmp.path().join("labels.txt");
    let args = [
        "corrupt",
        sample.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--als",
        "0.002",
    ];
    let o = run(&[&args[..], &["--labels", labels.to_str().unwrap(), "--seed", "4"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&labels).unwrap();
    let flags: Vec<&str> = text.lines().collect();
    assert_eq!(flags.len(), 3619 + 7, "one label per point: 0.2 % of 3619 planted");
    assert!(flags[..3619].iter().all(|&l| l == "0") && flags[3619..].iter().all(|&l| l == "1"));
    let v = |path: &Path| -> serde_json::Value {
        let o = run(&["info", "--json", path.to_str().unwrap()]);
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()[0].clone()
    };
    let (before, after) = (v(&sample), v(&out));
    assert_eq!(after["points"], 3619 + 7);
    assert_eq!(
        after["classification"]["1"].as_u64(),
        Some(8 + 7),
        "planted as unclassified"
    );
    assert_eq!(after["classification"]["5"], before["classification"]["5"]);
    // The defaults find what was planted.
    let cleaned = tmp.path().join("cleaned.laz");
    let o = run(&["clean", out.to_str().unwrap(), "-o", cleaned.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (info, all) = pointclean_io::read_all(&cleaned).unwrap();
    let cols = pointclean_io::columns(&info, &all).unwrap();
    let class = &cols[info.schema.find("classification").unwrap()];
    let found = (3619..class.len()).filter(|&i| class[i] == 7.0).count();
    let others = (0..3619).filter(|&i| class[i] == 7.0).count();
    assert!(
        found == 7 && others == 8,
        "{found} of 7 planted found, {others} others (the sample's own 8)"
    );
    // Refusals: not LAS, or the input itself.
    let xyz = tmp.path().join("a.xyz");
    std::fs::write(&xyz, "0 0 0\n1 0 0\n0 1 0\n").unwrap();
    let o = run(&[
        "corrupt",
        xyz.to_str().unwrap(),
        "-o",
        tmp.path().join("b.las").to_str().unwrap(),
        "--als",
        "0.1",
    ]);
    assert_one_line_error(&o, "LAS/LAZ tiles only");
}

#[test]
fn bench_als_writes_its_table_and_pictures() {
    let tmp = tempfile::tempdir().unwrap();
    let sample = repo().join("tests/data/sample_scan.laz");
    let out = tmp.path().join("bench");
    let o = run(&[
        "bench",
        "als",
        sample.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--rate",
        "0.002",
        "--skip-baselines",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("als.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(row[0], "sample_scan.laz");
    assert_eq!(row[1], "3619");
    let recall: f64 = row[10].parse().unwrap();
    assert!(recall >= 0.95, "{csv}");
    assert!(std::fs::read_to_string(out.join("als.md"))
        .unwrap()
        .contains("| sample_scan.laz | 3619 |"));
    let png = std::fs::read(out.join("als/sample_scan.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn return_numbers_6_and_7_convert_and_clean_without_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("returns67.las");
    synthetic::write_high_returns(&input);
    let laz = dir.path().join("returns67.laz");
    let o = run(&["convert", input.to_str().unwrap(), laz.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        las_records(&laz) == las_records(&input),
        "every record back byte for byte"
    );
    for out in ["cleaned.las", "cleaned.laz"] {
        let out = dir.path().join(out);
        let (_, report) = clean_with_report(&laz, &out, dir.path(), &[]);
        assert_eq!(report["points_out"], 2000, "{report}");
        assert_eq!(las_records(&out).len(), 2000 * 28);
    }
}

/// Every LAS/LAZ record of `path`, raw, in order, through our reader.
fn las_records(path: &Path) -> Vec<u8> {
    let mut source = pointclean_io::open(path).unwrap();
    let mut chunk = pointclean_io::PointChunk::default();
    let mut out = Vec::new();
    while source.read_chunk(1 << 16, &mut chunk).unwrap() > 0 {
        let pointclean_io::Attributes::Las(data) = &chunk.attributes else {
            panic!("LAS records")
        };
        out.extend_from_slice(data.raw_bytes());
    }
    out
}

#[test]
fn a_cloud_with_nothing_to_clean_passes_through_unchanged_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let one = dir.path().join("one.xyz");
    std::fs::write(&one, "1.5 2.5 3.5\n").unwrap();
    let same = dir.path().join("same.xyz");
    std::fs::write(&same, "5 6 7\n".repeat(3000)).unwrap();
    let few = dir.path().join("few.xyz");
    let text: String = (0..300).map(|i| format!("{} {} 0\n", i % 20, i / 20)).collect();
    std::fs::write(&few, text).unwrap();
    for (input, why) in [(&one, "one place"), (&same, "one place"), (&few, "too few points")] {
        let out = dir.path().join("out.xyz");
        let (err, report) = clean_with_report(input, &out, dir.path(), &[]);
        assert!(err.contains("nothing to clean") && err.contains(why), "{err}");
        assert!(report["passed_through"].as_str().unwrap().contains(why), "{report}");
        assert_eq!(std::fs::read(input).unwrap(), std::fs::read(&out).unwrap());
    }
    // Given a radius, the small cloud is cleaned.
    let out = dir.path().join("out.xyz");
    let (err, report) = clean_with_report(&few, &out, dir.path(), &["--radius", "3"]);
    assert!(
        !err.contains("nothing to clean") && report["passed_through"].is_null(),
        "{err}"
    );
}

#[test]
fn a_rerun_removes_what_a_killed_run_left_and_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("in.las");
    synthetic::write_points(&input, synthetic::noisy_scan_points(200_000, 5, 0.02));
    let work = tmp.path().join("work");
    std::fs::create_dir(&work).unwrap();
    let out = work.join("out.las");
    let args = [
        "clean",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--airborne",
        "off",
    ];
    let mut child = bin().args(args).stderr(Stdio::null()).spawn().unwrap();
    let start = std::time::Instant::now();
    while std::fs::read_dir(&work).unwrap().count() < 2 {
        assert!(start.elapsed().as_secs() < 120, "the run never started");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(Command::new("kill")
        .args(["-KILL", &child.id().to_string()])
        .status()
        .unwrap()
        .success());
    child.wait().unwrap();
    let left = std::fs::read_dir(&work).unwrap().count();
    assert!(left >= 2, "kill -9 leaves the scratch behind");
    // A live run's scratch (this process's) is never touched.
    let live = work.join(format!("pointclean-results-{}-live", std::process::id()));
    std::fs::create_dir(&live).unwrap();
    let (err, report) = clean_with_report(&input, &out, tmp.path(), &["--no-denoise"]);
    assert!(
        err.contains(&format!("removed {left} leftover(s) of an interrupted run")),
        "{err}"
    );
    assert_eq!(report["stale_removed"].as_array().unwrap().len(), left);
    let mut now: Vec<_> = std::fs::read_dir(&work).unwrap().map(|e| e.unwrap().path()).collect();
    now.sort();
    let mut expected = vec![live, out];
    expected.sort();
    assert_eq!(now, expected);
}
