//! The first read of a run: bounds, count, a sample (for the radius and the cloud-wide checks), the classes and
//! returns that make a file an airborne tile, and full-density windows where its surfaces' noise is read. A
//! catalogue's files are read one after another as one cloud: a point's index is its file's offset plus its index
//! in the file, so the scan is the one their concatenation would get.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::bounded;
use pointclean_io::memory::{MemoryCloud, MemorySource};
use pointclean_io::{edit, PointChunk, PointSource, SourceInfo};
use pointclean_spatial::Bounds;

use super::{AirborneMode, CleanOptions, Event, Report, NOISE_CLASSES};
use crate::airborne::OPEN_CLASSES;
use crate::error::{Error, Result};
use crate::Cancel;

/// The sample holds between this many and twice as many points (every point of a smaller file).
const SAMPLE: usize = 200_000;

/// What the scan found in one file of the run.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct InputFile {
    /// The file.
    pub path: PathBuf,
    /// The run's index of its first point (the points of the files before it).
    pub offset: u64,
    /// Points read.
    pub points: u64,
    /// Points cleaned (not skipped).
    pub cleaned: u64,
    /// XY(Z) bounds of the points cleaned, `[min, max]`; `None` when there are none.
    pub bounds: Option<[[f64; 3]; 2]>,
    /// The points, where they are in memory (`path` then only names them).
    #[serde(skip)]
    pub memory: Option<Arc<MemoryCloud>>,
}

impl InputFile {
    /// The file at `path`, not yet scanned.
    pub fn file(path: PathBuf) -> InputFile {
        InputFile {
            path,
            offset: 0,
            points: 0,
            cleaned: 0,
            bounds: None,
            memory: None,
        }
    }

    /// Points in memory, named `name` in messages, not yet scanned.
    pub fn memory(name: &str, cloud: Arc<MemoryCloud>) -> InputFile {
        InputFile {
            memory: Some(cloud),
            ..InputFile::file(PathBuf::from(name))
        }
    }

    /// A reader over the points.
    pub fn open(&self) -> Result<Box<dyn PointSource>> {
        Ok(match &self.memory {
            Some(cloud) => Box::new(MemorySource::new(cloud.clone(), &self.path.to_string_lossy())?),
            None => pointclean_io::open(&self.path)?,
        })
    }

    /// The bounds of the points cleaned.
    pub fn bounds(&self) -> Option<Bounds> {
        self.bounds.map(|[min, max]| Bounds { min, max })
    }
}

/// What the scan found.
pub(super) struct Scan {
    /// Each input's description (the first one's CRS is the run's).
    pub infos: Vec<SourceInfo>,
    /// Each input file.
    pub files: Vec<InputFile>,
    /// Bounds of the points cleaned; `None` when there are none.
    pub bounds: Option<Bounds>,
    /// Points cleaned (not skipped).
    pub count: u64,
    /// Every `stride`-th point cleaned.
    pub sample: Vec<[f64; 3]>,
    /// The class and returns of each sample point (LAS, when the airborne roles may be wanted).
    pub sample_records: Vec<Record>,
    /// Classes and returns seen.
    pub facts: RecordFacts,
    /// The points of the full-density windows ([`Windows`]) with their records.
    pub window_points: Vec<([f64; 3], Record)>,
}

/// Reads `inputs` once, one after another (see the module doc), counting what it read into `report`.
pub(super) fn scan(
    inputs: Vec<InputFile>,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
    report: &mut Report,
) -> Result<Scan> {
    let t = Instant::now();
    let wanted = options.airborne != AirborneMode::Off;
    let mut bounds: Option<Bounds> = None;
    let (mut count, mut skipped_count, mut stride) = (0u64, 0u64, 1u64);
    let mut sample: Vec<[f64; 3]> = Vec::new();
    let mut sample_records: Vec<Record> = Vec::new();
    let mut facts = RecordFacts::default();
    let mut window_points = Vec::new();
    progress(Event::Stage {
        name: "scan",
        total: None,
    });
    let infos = inputs
        .iter()
        .map(|f| Ok(f.open()?.info().clone()))
        .collect::<Result<Vec<SourceInfo>>>()?;
    let windows = Windows::over(&infos, wanted);
    let mut files = Vec::with_capacity(inputs.len());
    for mut file in inputs {
        file.offset = report.points_in;
        let mut file_bounds: Option<Bounds> = None;
        let input = file.clone();
        stream(&input, options.chunk_points, &options.cancel, |info, chunk| {
            let skip = skipped(info, chunk, options.skip_classified);
            let records = facts.read(info, chunk, wanted);
            for (i, p) in chunk.xyz.iter().enumerate() {
                if skip[i] {
                    skipped_count += 1;
                    continue;
                }
                match &mut file_bounds {
                    Some(b) => b.extend(*p),
                    None => file_bounds = Bounds::of([*p]),
                }
                file.cleaned += 1;
                if let (Some(w), Some(r)) = (&windows, &records) {
                    if w.holds(p) && window_points.len() < WINDOW_POINTS {
                        window_points.push((*p, r[i]));
                    }
                }
                if count.is_multiple_of(stride) {
                    sample.push(*p);
                    if let Some(r) = &records {
                        sample_records.push(r[i]);
                    }
                    if sample.len() >= 2 * SAMPLE {
                        stride *= 2;
                        halve(&mut sample);
                        halve(&mut sample_records);
                    }
                }
                count += 1;
            }
            file.points += chunk.len() as u64;
            report.points_in += chunk.len() as u64;
            progress(Event::Advance(chunk.len() as u64));
            Ok(())
        })?;
        if let Some(b) = file_bounds {
            file.bounds = Some([b.min, b.max]);
            match &mut bounds {
                Some(all) => {
                    all.extend(b.min);
                    all.extend(b.max);
                }
                None => bounds = Some(b),
            }
        }
        files.push(file);
    }
    report.skipped_classified = skipped_count;
    report.seconds.scan = t.elapsed().as_secs_f64();
    if infos.is_empty() {
        return Err(Error::Options("no input".into()));
    }
    Ok(Scan {
        infos,
        files,
        bounds,
        count,
        sample,
        sample_records,
        facts,
        window_points,
    })
}

/// Keeps every other element, the first included.
fn halve<T>(v: &mut Vec<T>) {
    let mut k = 0;
    v.retain(|_| {
        k += 1;
        (k - 1) % 2 == 0
    });
}

/// Reads `input` on a reader thread, handing each chunk to `f` on this thread (two chunks in flight at most).
pub(super) fn stream(
    input: &InputFile,
    chunk_points: usize,
    cancel: &Cancel,
    mut f: impl FnMut(&SourceInfo, &mut PointChunk) -> Result<()>,
) -> Result<SourceInfo> {
    let (info_tx, info_rx) = bounded::<Result<SourceInfo>>(1);
    let (tx, rx) = bounded::<Result<PointChunk>>(2);
    let (back_tx, back_rx) = bounded::<PointChunk>(3);
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let stop = &stop;
        scope.spawn(move || {
            let mut source = match input.open() {
                Ok(s) => s,
                Err(e) => {
                    let _ = info_tx.send(Err(e));
                    return;
                }
            };
            if info_tx.send(Ok(source.info().clone())).is_err() {
                return;
            }
            while !stop.load(Ordering::Relaxed) {
                let mut chunk = back_rx.try_recv().unwrap_or_default();
                match source.read_chunk(chunk_points, &mut chunk) {
                    Ok(0) => break,
                    Ok(_) => {
                        if tx.send(Ok(chunk)).is_err() {
                            break;
                        }
                    }
                    Err(e) => {
                        let _ = tx.send(Err(e.into()));
                        break;
                    }
                }
            }
        });
        let info = info_rx.recv().map_err(|_| Error::Internal("reader ended".into()))??;
        let result = (|| {
            for chunk in rx.iter() {
                cancel.check()?;
                let mut chunk = chunk?;
                f(&info, &mut chunk)?;
                let _ = back_tx.try_send(chunk);
            }
            Ok(())
        })();
        stop.store(true, Ordering::Relaxed);
        drop(rx);
        result.map(|_| info)
    })
}

/// A point's class and `[return number, number of returns]`.
pub(super) type Record = (u8, [u8; 2]);

/// The most points the full-density windows hold ([`Windows`]).
const WINDOW_POINTS: usize = 200_000;

/// Full-density windows of a LAS file: cells of a 32 × 32 grid over its header's bounds, drawn (by a fixed hash)
/// so that they hold about [`WINDOW_POINTS`] of its points; every cell where it has fewer points.
pub(super) struct Windows {
    min: [f64; 2],
    cell: [f64; 2],
    share: f64,
}

impl Windows {
    const GRID: usize = 32;

    /// The windows over LAS files' headers (their bounds and counts together, as one cloud's); `None` unless
    /// `wanted` and every file is LAS.
    pub(super) fn over(infos: &[SourceInfo], wanted: bool) -> Option<Windows> {
        let (mut min, mut max, mut n) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2], 0u64);
        for info in infos {
            let header = info.las_header.as_ref().filter(|_| wanted)?;
            let b = header.bounds();
            min = [min[0].min(b.min.x), min[1].min(b.min.y)];
            max = [max[0].max(b.max.x), max[1].max(b.max.y)];
            n += header.number_of_points();
        }
        let span = [max[0] - min[0], max[1] - min[1]];
        if !(span[0] >= 0.0 && span[1] >= 0.0 && span.iter().all(|s| s.is_finite())) {
            return None;
        }
        let n = n.max(1) as f64;
        Some(Windows {
            min,
            cell: span.map(|s| (s / Self::GRID as f64).max(f64::MIN_POSITIVE)),
            share: (WINDOW_POINTS as f64 / n).min(1.0),
        })
    }

    pub(super) fn holds(&self, p: &[f64; 3]) -> bool {
        if self.share >= 1.0 {
            return true;
        }
        let c = |k: usize| (((p[k] - self.min[k]) / self.cell[k]).floor().max(0.0) as u64).min(Self::GRID as u64 - 1);
        let h = pointclean_spatial::SplitMix64::new(c(0) * Self::GRID as u64 + c(1)).next_u64();
        (h >> 11) as f64 / (1u64 << 53) as f64 <= self.share
    }
}

/// The class and returns of each point of `chunk`; `None` for a source that is not LAS.
pub(super) fn records(info: &SourceInfo, chunk: &PointChunk) -> Option<Vec<Record>> {
    let returns = edit::returns(chunk)?;
    let classes = edit::classification(info, chunk)?;
    Some(classes.into_iter().zip(returns).collect())
}

/// What the records of a file say about it, gathered while scanning: the classes seen, whether any pulse has
/// several returns, whether it is LAS.
pub(super) struct RecordFacts {
    classes: [bool; 256],
    multi_return: bool,
    las: bool,
}

impl Default for RecordFacts {
    fn default() -> RecordFacts {
        RecordFacts {
            classes: [false; 256],
            multi_return: false,
            las: false,
        }
    }
}

impl RecordFacts {
    /// Notes `chunk`'s classes and returns (when `wanted`) and returns them per point; `None` for non-LAS.
    pub(super) fn read(&mut self, info: &SourceInfo, chunk: &PointChunk, wanted: bool) -> Option<Vec<Record>> {
        if !wanted {
            return None;
        }
        let records = records(info, chunk)?;
        self.las = true;
        for &(c, r) in &records {
            self.classes[c as usize] = true;
            self.multi_return |= r[1] > 1;
        }
        Some(records)
    }

    /// Some point has a class that says what it hit.
    pub(super) fn classified(&self) -> bool {
        (0..256).any(|c| self.classes[c] && !OPEN_CLASSES.contains(&(c as u8)))
    }

    /// Is the file an airborne tile under `options`?
    pub(super) fn airborne(&self, options: &CleanOptions) -> bool {
        match options.airborne {
            AirborneMode::Off => false,
            AirborneMode::On => self.las,
            AirborneMode::Auto => self.las && (self.classified() || self.multi_return),
        }
    }
}

/// Which points of a chunk are skipped (already noise), when asked.
pub(super) fn skipped(info: &SourceInfo, chunk: &PointChunk, skip: bool) -> Vec<bool> {
    // Decoding the classes costs a pass over the records: only when asked.
    match skip.then(|| edit::classification(info, chunk)).flatten() {
        Some(c) => c.iter().map(|c| NOISE_CLASSES.contains(c)).collect(),
        None => vec![false; chunk.len()],
    }
}
