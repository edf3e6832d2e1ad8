//! `pointclean._native`: the library crates behind the Python package (`python/pointclean`). Arrays in, arrays
//! out, `f64` coordinates throughout; the work runs with the GIL released on a worker thread while this one
//! polls for Ctrl-C, which cancels the run.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pointclean_model::Stage;
use pointclean_pipeline::{
    clean_file as pipeline_clean_file, clean_points, models, AirborneMode, Cancel, CleanOptions, MemoryCloud, Network,
    Networks, OutlierMode, Settings,
};
use pointclean_spatial::RadiusPolicy;
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

// The binary's allocator: the pipeline's neighbour lists allocate per query, and the system allocator costs the
// in-process runs about a tenth more time than the binary on the object path (`docs/PYTHON.md`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The options both entry points take (the Python wrapper documents them).
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
struct Options {
    /// `classify`, `remove`, `keep`, `off`; `None`: by the output's format (files), classify (arrays).
    outliers: Option<String>,
    denoise: bool,
    radius: String,
    threads: Option<usize>,
    seed: u64,
    model: Option<String>,
    iterations: String,
    airborne: String,
    noise_class: u8,
    skip_noise: bool,
    memory_limit: Option<u64>,
    scores: bool,
    metres_per_unit: Option<f64>,
}

/// The networks the options ask for.
struct Loaded {
    outliers: Option<Network>,
    denoise: Option<Network>,
}

impl Loaded {
    fn networks(&self) -> Networks<'_> {
        Networks {
            outliers: self.outliers.as_ref(),
            denoise: self.denoise.as_ref(),
        }
    }
}

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `OSError` where the operating system refused a file, `KeyboardInterrupt` for a cancelled run, else
/// `ValueError`; the message is the CLI's.
fn to_py(e: pointclean_pipeline::Error) -> PyErr {
    use pointclean_pipeline::Error as E;
    let text = pointclean_pipeline::one_line(&e);
    match e {
        E::Cancelled => PyKeyboardInterrupt::new_err(text),
        E::Io(pointclean_io::Error::Io { .. }) | E::File { .. } | E::Scratch { .. } => PyOSError::new_err(text),
        _ => PyValueError::new_err(text),
    }
}

fn load(o: &Options) -> PyResult<(Loaded, CleanOptions)> {
    let mut settings = Settings::new(0.0);
    settings
        .set_passes(&o.iterations, 1.0)
        .map_err(|e| value_error(format!("iterations {e}")))?;
    settings.seed = o.seed;
    let model = o.model.as_deref().unwrap_or("default");
    let net = |stage| models::network(model, stage).map_err(to_py);
    let (outliers, mode) = match o.outliers.as_deref() {
        Some("off") => (None, None),
        None => (Some(net(Stage::Outliers)?), None),
        Some("classify") => (Some(net(Stage::Outliers)?), Some(OutlierMode::Classify)),
        Some("remove") => (Some(net(Stage::Outliers)?), Some(OutlierMode::Remove)),
        Some("keep") => (Some(net(Stage::Outliers)?), Some(OutlierMode::Keep)),
        Some(other) => {
            return Err(value_error(format!(
                "outliers={other:?}: expected classify, remove, keep or off"
            )))
        }
    };
    let denoise = if o.denoise && settings.iterations > 0 {
        Some(net(Stage::Denoise)?)
    } else {
        None
    };
    let airborne = match o.airborne.as_str() {
        "auto" => AirborneMode::Auto,
        "on" => AirborneMode::On,
        "off" => AirborneMode::Off,
        other => return Err(value_error(format!("airborne={other:?}: expected auto, on or off"))),
    };
    let mut options = CleanOptions {
        outliers: mode,
        noise_class: o.noise_class,
        scores: o.scores,
        settings,
        radius: RadiusPolicy::parse(&o.radius).map_err(|e| value_error(format!("radius {e}")))?,
        airborne,
        skip_classified: o.skip_noise,
        metres_per_unit: o.metres_per_unit,
        ..CleanOptions::default()
    };
    if let Some(t) = o.threads {
        options.threads = t.max(1);
    }
    if let Some(m) = o.memory_limit {
        options.memory_limit = m;
    }
    Ok((Loaded { outliers, denoise }, options))
}

/// Runs `work` on a worker thread with the GIL released; Ctrl-C (a pending `KeyboardInterrupt`) cancels it and
/// is raised once the worker has stopped and cleaned up.
fn run_released<T: Send>(
    py: Python<'_>,
    cancel: Cancel,
    flag: Arc<std::sync::atomic::AtomicBool>,
    work: impl FnOnce(Cancel) -> pointclean_pipeline::Result<T> + Send,
) -> PyResult<T> {
    let (result, interrupt) = py.detach(|| {
        std::thread::scope(|scope| {
            let worker = scope.spawn(move || work(cancel));
            let mut interrupt: Option<PyErr> = None;
            while !worker.is_finished() {
                std::thread::sleep(Duration::from_millis(50));
                if interrupt.is_none() {
                    if let Err(e) = Python::attach(|py| py.check_signals()) {
                        flag.store(true, std::sync::atomic::Ordering::Relaxed);
                        interrupt = Some(e);
                    }
                }
            }
            (worker.join(), interrupt)
        })
    });
    if let Some(e) = interrupt {
        return Err(e);
    }
    match result {
        Ok(r) => r.map_err(to_py),
        Err(_) => Err(PyValueError::new_err("pointclean: internal error (a worker panicked)")),
    }
}

/// Cleans points in memory; see `pointclean.clean`.
#[pyfunction]
#[pyo3(signature = (xyz, classification, return_number, number_of_returns, options))]
fn clean<'py>(
    py: Python<'py>,
    xyz: PyReadonlyArray2<'py, f64>,
    classification: Option<PyReadonlyArray1<'py, u8>>,
    return_number: Option<PyReadonlyArray1<'py, u8>>,
    number_of_returns: Option<PyReadonlyArray1<'py, u8>>,
    options: Options,
) -> PyResult<Bound<'py, PyDict>> {
    let shape = xyz.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(value_error(format!(
            "xyz: expected an array of shape (N, 3), got {shape:?}"
        )));
    }
    let flat = xyz
        .as_slice()
        .map_err(|_| value_error("xyz: expected a C-contiguous float64 array"))?;
    let points: Vec<[f64; 3]> = flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let returns = match (return_number, number_of_returns) {
        (Some(r), Some(n)) => Some(
            r.as_array()
                .iter()
                .zip(n.as_array().iter())
                .map(|(&a, &b)| [a, b])
                .collect(),
        ),
        (None, None) => None,
        _ => return Err(value_error("return_number and number_of_returns go together")),
    };
    let cloud = Arc::new(MemoryCloud {
        xyz: points,
        classification: classification.map(|c| c.as_array().to_vec()),
        returns,
    });
    let (loaded, opts) = load(&options)?;
    let (cancel, flag) = Cancel::new();
    let (points, report) = run_released(py, cancel, flag, |cancel| {
        let opts = CleanOptions { cancel, ..opts };
        clean_points("<array>", cloud, &loaded.networks(), &opts, &|_| {})
    })?;
    let out = PyDict::new(py);
    let n = points.xyz.len();
    let flat: Vec<f64> = points.xyz.iter().flatten().copied().collect();
    out.set_item("xyz", PyArray1::from_vec(py, flat).reshape([n, 3])?)?;
    out.set_item("outlier", PyArray1::from_vec(py, points.outlier))?;
    out.set_item("score", PyArray1::from_vec(py, points.score))?;
    out.set_item("passes", PyArray1::from_vec(py, points.passes))?;
    match points.classification {
        Some(c) => out.set_item("classification", PyArray1::from_vec(py, c))?,
        None => out.set_item("classification", py.None())?,
    }
    out.set_item("report", serde_json::to_string(&report).map_err(value_error)?)?;
    Ok(out)
}

/// Cleans a file into another (streamed, any size); the report as JSON. See `pointclean.clean_file`.
#[pyfunction]
#[pyo3(signature = (input, output, options))]
fn clean_file(py: Python<'_>, input: PathBuf, output: PathBuf, options: Options) -> PyResult<String> {
    let (loaded, opts) = load(&options)?;
    let (cancel, flag) = Cancel::new();
    let report = run_released(py, cancel, flag, |cancel| {
        let opts = CleanOptions { cancel, ..opts };
        pipeline_clean_file(&input, &output, &loaded.networks(), &opts, &|_| {})
    })?;
    serde_json::to_string(&report).map_err(value_error)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(clean, m)?)?;
    m.add_function(wrap_pyfunction!(clean_file, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
