//! Catalogues end to end: many files cleaned as one cloud (`clean a b … -o DIR/`), and the same catalogue planned
//! as jobs (`plan`, `clean --plan --job`, `--job-from-env`, `plan --status`) run the way an engine would.

#[path = "../tools/synthetic.rs"]
mod synthetic;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pointclean"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: Output) -> String {
    assert!(o.status.success(), "{}", stderr(&o));
    stderr(&o)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn points(path: &Path) -> Vec<las::Point> {
    let mut r = las::Reader::from_path(path).unwrap();
    r.read_all().unwrap().points().map(|p| p.unwrap()).collect()
}

/// A generated classified scan (2 % outliers) with 15 cm of noise on its surfaces, so that both the noise tests
/// and the fit have work, and 400 points moved exactly onto the lines `x = mid[0]` and `y = mid[1]`.
fn scan_with_edges(n: usize) -> (Vec<las::Point>, [f64; 2]) {
    let mut pts = synthetic::noisy_scan_points(n, 5, 0.02);
    let mut rng = synthetic::Rng::new(77);
    let side = (n as f64).sqrt() * 0.5;
    let mid = [
        500_000.0 + (side * 0.45 * 100.0).round() / 100.0,
        4_100_000.0 + (side * 0.55 * 100.0).round() / 100.0,
    ];
    for (i, p) in pts.iter_mut().enumerate() {
        if u8::from(p.classification) != 1 {
            p.z = ((p.z + (rng.uniform() - 0.5) * 0.5) * 100.0).round() / 100.0;
        }
        match i % 120 {
            0 => p.x = mid[0],
            1 => p.y = mid[1],
            _ => {}
        }
    }
    (pts, mid)
}

/// Writes the scan whole and as four tiles cut at `mid` (a point on a line goes to the tile above it), the
/// tiles in an order that is not the path order; the merged file holds the tiles' points one tile after another
/// in path order, as the catalogue reads them.
fn write_tiles(dir: &Path, pts: &[las::Point], mid: [f64; 2]) -> (PathBuf, Vec<PathBuf>) {
    let names = ["t_a.las", "t_b.las", "t_c.las", "t_d.las"];
    let tile = |p: &las::Point| usize::from(p.x >= mid[0]) + 2 * usize::from(p.y >= mid[1]);
    let mut merged = Vec::new();
    let mut paths = Vec::new();
    for (t, name) in names.iter().enumerate() {
        let mine: Vec<las::Point> = pts.iter().filter(|p| tile(p) == t).cloned().collect();
        assert!(mine.len() > 1000);
        let path = dir.join(name);
        synthetic::write_points(&path, mine.iter().cloned());
        merged.extend(mine);
        paths.push(path);
    }
    assert!(merged.iter().filter(|p| p.x == mid[0] || p.y == mid[1]).count() > 150);
    let whole = dir.join("merged.las");
    synthetic::write_points(&whole, merged);
    paths.reverse();
    (whole, paths)
}

/// Each tile's output equals its stretch of the merged cloud's output, point for point and attribute for
/// attribute.
fn assert_split_equals_merged(merged_out: &Path, outputs: &[PathBuf]) {
    let merged = points(merged_out);
    let mut sorted = outputs.to_vec();
    sorted.sort();
    let mut at = 0;
    for out in &sorted {
        let mine = points(out);
        assert_eq!(
            mine[..],
            merged[at..at + mine.len()],
            "{} differs from the merged run",
            out.display()
        );
        at += mine.len();
    }
    assert_eq!(at, merged.len());
}

fn clean_catalogue(inputs: &[PathBuf], dir: &Path, flags: &[&str]) -> serde_json::Value {
    let report = dir.with_extension("json");
    let mut cmd = bin();
    cmd.arg("clean")
        .args(inputs)
        .args(["-o", &format!("{}/", s(dir)), "--report", s(&report)]);
    ok(cmd.args(flags).output().unwrap());
    serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap()
}

#[test]
fn a_catalogue_is_its_merged_cloud_cleaned_and_split_on_both_paths() {
    let tmp = tempfile::tempdir().unwrap();
    let (pts, mid) = scan_with_edges(24_000);
    let (whole, tiles) = write_tiles(tmp.path(), &pts, mid);
    for (name, flags) in [("airborne", vec![]), ("object", vec!["--airborne", "off"])] {
        let mut flags = flags;
        flags.extend(["--threads", "2"]);
        let merged_out = tmp.path().join(format!("merged-{name}.las"));
        let mut cmd = bin();
        ok(cmd
            .args(["clean", s(&whole), "-o", s(&merged_out)])
            .args(&flags)
            .output()
            .unwrap());
        let dir = tmp.path().join(name);
        let report = clean_catalogue(&tiles, &dir, &flags);
        let outputs: Vec<PathBuf> = tiles.iter().map(|t| dir.join(t.file_name().unwrap())).collect();
        assert_split_equals_merged(&merged_out, &outputs);
        let files = report["files"].as_array().unwrap();
        assert_eq!(files.len(), 4);
        assert!(
            report["moved"].as_u64().unwrap() > 1000,
            "{name}: the run should denoise: {report}"
        );
        assert!(report["outliers"].as_u64().unwrap() > 100, "{name}: {report}");
        // Every tile reads a halo from its neighbours: more points loaded than cleaned, each file's own count.
        for f in files {
            assert!(f["halo_overhead"].as_f64().unwrap() > 1.0, "{f}");
        }
        assert_eq!(report["points_in"].as_u64().unwrap(), pts.len() as u64);
    }
}

#[test]
fn a_catalogue_is_the_same_whatever_the_order_tile_size_or_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let (pts, mid) = scan_with_edges(12_000);
    let (_, tiles) = write_tiles(tmp.path(), &pts, mid);
    let a = tmp.path().join("a");
    clean_catalogue(&tiles, &a, &["--threads", "1"]);
    // A directory input (the merged file moved away), another tile size, two threads.
    let only = tmp.path().join("only");
    std::fs::create_dir(&only).unwrap();
    for t in &tiles {
        std::fs::copy(t, only.join(t.file_name().unwrap())).unwrap();
    }
    let b = tmp.path().join("b");
    clean_catalogue(&[only], &b, &["--threads", "2", "--tile-size", "17"]);
    for t in &tiles {
        let name = t.file_name().unwrap();
        assert_eq!(
            std::fs::read(a.join(name)).unwrap(),
            std::fs::read(b.join(name)).unwrap()
        );
    }
}

fn plan(inputs: &[PathBuf], plan: &Path, outputs: &Path) {
    let mut cmd = bin();
    cmd.arg("plan")
        .args(inputs)
        .args(["-o", s(plan), "--outputs", s(outputs), "--threads", "1"]);
    ok(cmd.output().unwrap());
}

fn status(plan: &Path) -> (bool, String) {
    let o = bin().args(["plan", "--status", s(plan)]).output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned() + &stderr(&o),
    )
}

#[test]
fn planned_jobs_run_in_parallel_from_the_environment_once_and_match_the_catalogue() {
    let tmp = tempfile::tempdir().unwrap();
    let (pts, mid) = scan_with_edges(12_000);
    let (_, tiles) = write_tiles(tmp.path(), &pts, mid);
    let whole = tmp.path().join("whole");
    clean_catalogue(&tiles, &whole, &["--threads", "2"]);
    let p = tmp.path().join("plan.json");
    let out = tmp.path().join("jobs");
    plan(&tiles, &p, &out);
    let (done, text) = status(&p);
    assert!(!done && text.contains("0 done, 4 missing"), "{text}");
    // GNU parallel / xargs -P on one machine.
    let o = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "seq 0 3 | xargs -P 2 -I{{}} '{}' clean --plan '{}' --job {{}} --threads 1",
            env!("CARGO_BIN_EXE_pointclean"),
            s(&p)
        ))
        .output()
        .unwrap();
    ok(o);
    let (done, text) = status(&p);
    assert!(
        done && text.contains("4 done, 0 missing, 0 stale") && text.contains("12000 of 12000"),
        "{text}"
    );
    for t in &tiles {
        let name = t.file_name().unwrap();
        assert_eq!(
            std::fs::read(whole.join(name)).unwrap(),
            std::fs::read(out.join(name)).unwrap()
        );
    }
    // A retried job (Slurm array, Kubernetes Indexed Job) is a no-op.
    let first = out.join("t_a.las");
    let before = std::fs::metadata(&first).unwrap().modified().unwrap();
    for (var, n) in [("SLURM_ARRAY_TASK_ID", "0"), ("JOB_COMPLETION_INDEX", "0")] {
        let e = ok(bin()
            .args(["clean", "--plan", s(&p), "--job-from-env"])
            .env(var, n)
            .output()
            .unwrap());
        assert!(e.contains("job 0 is done already"), "{e}");
    }
    assert_eq!(std::fs::metadata(&first).unwrap().modified().unwrap(), before);
    // A damaged output is stale; running its job again mends it.
    let good = std::fs::read(&first).unwrap();
    let mut bad = good.clone();
    let last = bad.len() - 1;
    bad[last] ^= 1;
    std::fs::write(&first, &bad).unwrap();
    let (done, text) = status(&p);
    assert!(!done && text.contains("stale (the output changed"), "{text}");
    ok(bin().args(["clean", "--plan", s(&p), "--job", "0"]).output().unwrap());
    assert_eq!(std::fs::read(&first).unwrap(), good);
    assert!(status(&p).0);
    // Planning the same catalogue again keeps the jobs done.
    plan(&tiles, &p, &out);
    assert!(status(&p).0);
    // A job whose input changed since the plan refuses, in one line.
    let mut input = std::fs::read(&tiles[3]).unwrap();
    let l = input.len() - 1;
    input[l] ^= 1;
    std::fs::write(&tiles[3], input).unwrap();
    std::fs::remove_file(&first).unwrap();
    let o = bin().args(["clean", "--plan", s(&p), "--job", "0"]).output().unwrap();
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.trim_end().lines().count() == 1 && e.contains("changed since it was planned"),
        "{e}"
    );
    let o = bin().args(["clean", "--plan", s(&p), "--job", "9"]).output().unwrap();
    assert!(
        !o.status.success() && stderr(&o).contains("numbered 0 to 3"),
        "{}",
        stderr(&o)
    );
    let o = bin()
        .args(["clean", "--plan", s(&p), "--job-from-env"])
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .output()
        .unwrap();
    assert!(
        !o.status.success() && stderr(&o).contains("SLURM_ARRAY_TASK_ID"),
        "{}",
        stderr(&o)
    );
}

fn plan_parts(inputs: &[PathBuf], plan: &Path, outputs: &Path, job_points: usize, flags: &[&str]) -> String {
    let mut cmd = bin();
    cmd.arg("plan").args(inputs).args([
        "-o",
        s(plan),
        "--outputs",
        s(outputs),
        "--job-points",
        &job_points.to_string(),
    ]);
    ok(cmd.args(flags).output().unwrap())
}

/// Jobs for parts of files: each file split into cells of about 1,000 points, the jobs run two at a time in
/// reverse order; the last part of each file writes it, and the outputs are the catalogue's, byte for byte, on
/// both paths.
#[test]
fn files_split_into_part_jobs_are_written_as_the_catalogue_writes_them() {
    let tmp = tempfile::tempdir().unwrap();
    let (pts, mid) = scan_with_edges(10_000);
    let (_, tiles) = write_tiles(tmp.path(), &pts, mid);
    for (name, flags) in [("airborne", vec![]), ("object", vec!["--airborne", "off"])] {
        let whole = tmp.path().join(format!("whole-{name}"));
        let mut with_threads = flags.clone();
        with_threads.extend(["--threads", "2"]);
        clean_catalogue(&tiles, &whole, &with_threads);
        let p = tmp.path().join(format!("plan-{name}.json"));
        let out = tmp.path().join(format!("jobs-{name}"));
        let said = plan_parts(&tiles, &p, &out, 1000, &flags);
        let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        let jobs = manifest["jobs"].as_array().unwrap().len();
        assert!(jobs >= 8, "{name}: {jobs} jobs: {said}");
        let o = Command::new("sh")
            .arg("-c")
            .arg(format!(
                "seq {} -1 0 | xargs -P 2 -I{{}} '{}' clean --plan '{}' --job {{}} --threads 1",
                jobs - 1,
                env!("CARGO_BIN_EXE_pointclean"),
                s(&p)
            ))
            .output()
            .unwrap();
        let said = ok(o);
        assert!(said.contains("part(s) of it to go"), "{said}");
        let (done, text) = status(&p);
        assert!(
            done && text.contains(&format!("{jobs} done, 0 missing, 0 stale"))
                && text.contains("4 of 4 output(s) written")
                && text.contains("10000 of 10000"),
            "{name}: {text}"
        );
        for t in &tiles {
            let n = t.file_name().unwrap();
            assert_eq!(
                std::fs::read(whole.join(n)).unwrap(),
                std::fs::read(out.join(n)).unwrap(),
                "{name}: {}",
                n.to_string_lossy()
            );
        }
        // The parts' results are gone; a part's job run again is a no-op.
        let left: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".part-"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
        let e = ok(bin().args(["clean", "--plan", s(&p), "--job", "1"]).output().unwrap());
        assert!(e.contains("done already"), "{e}");
    }
}

/// The four adjacent bcts tiles (a real catalogue): the catalogue's outputs are the merged tiles' output split.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn the_bcts_catalogue_is_its_merge_cleaned_and_split() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/las/bcts");
    let tmp = tempfile::tempdir().unwrap();
    let mut tiles: Vec<PathBuf> = (1..=4).map(|i| dir.join(format!("bcts_{i}.laz"))).collect();
    // The tiles share one scale and offset: their merge holds the same coordinates.
    let header = las::Reader::from_path(&tiles[0]).unwrap().header().clone();
    let mut builder = las::Builder::from(header);
    builder.point_format.is_compressed = false;
    let whole = tmp.path().join("merged.las");
    let mut w = las::Writer::from_path(&whole, builder.into_header().unwrap()).unwrap();
    for t in &tiles {
        assert_eq!(
            las::Reader::from_path(t).unwrap().header().transforms(),
            w.header().transforms()
        );
        for p in points(t) {
            w.write_point(p).unwrap();
        }
    }
    w.close().unwrap();
    let merged_out = tmp.path().join("merged-out.las");
    ok(bin()
        .args(["clean", s(&whole), "-o", s(&merged_out), "--threads", "2"])
        .output()
        .unwrap());
    let out = tmp.path().join("cat");
    tiles.reverse();
    let report = clean_catalogue(&tiles, &out, &["--threads", "2"]);
    let outputs: Vec<PathBuf> = tiles.iter().map(|t| out.join(t.file_name().unwrap())).collect();
    assert_split_equals_merged(&merged_out, &outputs);
    let halo = report["halo_overhead"].as_f64().unwrap();
    assert!(halo > 1.0 && halo <= 1.3, "{halo}");
}
