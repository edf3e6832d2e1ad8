//! The last read of a run: every point written in input order with its result from the k-way merge of the results
//! store (its new position, its class or its removal, its score), every other attribute kept; the counts checked
//! before the output is moved into place, so that a failed check leaves no output.

use std::path::Path;
use std::time::Instant;

use pointclean_io::{edit, Dimension, PointChunk, ScalarType, SourceInfo};

use super::scan::{skipped, stream, InputFile};
use super::{CleanOptions, Event, OutlierMode, Report, SCORE_ATTRIBUTE};
use crate::error::{Error, Result};
use crate::results::Merge;

/// What the output holds beyond the input's attributes.
pub(super) struct Target {
    mode: Option<OutlierMode>,
    /// The input with a classification attribute where classify mode needs one (column formats without it).
    classify_info: SourceInfo,
    needs_class_dim: bool,
    /// The output's description: `classify_info` with the score attribute where asked.
    info: SourceInfo,
}

impl Target {
    /// The target of a run on `info` in outlier `mode`, with `scores` where asked.
    pub(super) fn of(info: &SourceInfo, mode: Option<OutlierMode>, scores: bool) -> Result<Target> {
        let needs_class_dim = mode == Some(OutlierMode::Classify)
            && info.las_header.is_none()
            && info.schema.find(edit::CLASSIFICATION).is_none();
        let classify_info = if needs_class_dim {
            edit::with_dimension(info, Dimension::new(edit::CLASSIFICATION, ScalarType::U8))?
        } else {
            info.clone()
        };
        let mut target = if scores {
            edit::with_dimension(&classify_info, edit::float_dimension(SCORE_ATTRIBUTE))?
        } else {
            classify_info.clone()
        };
        if mode == Some(OutlierMode::Remove) {
            // The count is known only at the end (the PLY writer then fills it in; LAS headers always are).
            target.point_count = None;
        }
        Ok(Target {
            mode,
            classify_info,
            needs_class_dim,
            info: target,
        })
    }
}

/// The points of a run on a cloud in memory, in input order ([`super::clean_points`]): one entry per input point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CleanedPoints {
    /// New coordinates (an outlier keeps its own).
    pub xyz: Vec<[f64; 3]>,
    /// Outlier decisions.
    pub outlier: Vec<bool>,
    /// Outlier scores (`NaN` where no outlier stage ran; 1 for points passed through as noise already).
    pub score: Vec<f32>,
    /// Denoising passes each point was given.
    pub passes: Vec<f32>,
    /// Classes (the input's, outliers given the noise class in classify mode); `None` where the input had none
    /// and the mode does not classify.
    pub classification: Option<Vec<u8>>,
}

/// Where the merge writes.
pub(super) enum Dest<'a> {
    /// A file (its sink from the target).
    File(&'a Path),
    /// Arrays in memory.
    Memory(&'a mut CleanedPoints),
}

impl Dest<'_> {
    /// The file written; empty for arrays in memory.
    pub(super) fn path(&self) -> std::path::PathBuf {
        match self {
            Dest::File(p) => p.to_path_buf(),
            Dest::Memory(_) => std::path::PathBuf::new(),
        }
    }
}

/// One chunk's results, as the merge decided them.
struct Decided {
    xyz: Vec<[f64; 3]>,
    scores: Vec<f32>,
    passes: Vec<f32>,
    keep: Vec<bool>,
    noise: Vec<usize>,
    outlier: Vec<bool>,
}

/// Writes `dest`: `input` read again, each point with its result from `merge` (keyed by the run's index, the
/// file's offset + the index in the file). `results`: how many results the merge holds (every point cleaned);
/// `None` where the cloud passed through and every point is written as it was read.
#[allow(clippy::too_many_arguments)]
pub(super) fn write(
    input: &InputFile,
    dest: Dest,
    options: &CleanOptions,
    target: &Target,
    mut merge: Merge,
    results: Option<u64>,
    progress: &(dyn Fn(Event) + Sync),
    report: &mut Report,
) -> Result<()> {
    let t = Instant::now();
    progress(Event::Stage {
        name: "write",
        total: Some(report.points_in),
    });
    let mode = target.mode;
    let (mut sink, mut memory) = match dest {
        Dest::File(output) => (Some(pointclean_io::create(output, &target.info, &options.sink)?), None),
        Dest::Memory(m) => (None, Some(m)),
    };
    let (mut read_again, mut consumed, mut kept) = (0u64, 0u64, 0u64);
    stream(input, options.chunk_points, &options.cancel, |info, chunk| {
        let n = chunk.len();
        read_again += n as u64;
        let d = decide(
            input.offset,
            info,
            chunk,
            options,
            mode,
            results.is_some(),
            &mut merge,
            &mut consumed,
        )?;
        report.outliers += d.outlier.iter().filter(|&&o| o).count() as u64;
        if let Some(m) = memory.as_deref_mut() {
            collect(m, info, chunk, &d, options, mode);
            kept += n as u64;
            report.moved += (0..n).filter(|&i| d.xyz[i] != chunk.xyz[i]).count() as u64;
            progress(Event::Advance(n as u64));
            return Ok(());
        }
        let before: Vec<[f64; 3]> = chunk.xyz.clone();
        edit::set_xyz(info, chunk, &d.xyz)?;
        report.moved += (0..n).filter(|&i| d.keep[i] && chunk.xyz[i] != before[i]).count() as u64;
        if target.needs_class_dim {
            edit::push_attribute(&target.classify_info, chunk, &vec![0.0; n])?;
        }
        if !d.noise.is_empty() {
            edit::classify(
                &target.classify_info,
                chunk,
                &d.noise,
                options.noise_class,
                options.withheld,
            )?;
        }
        if options.scores {
            let scores: Vec<f64> = d.scores.iter().map(|&s| s as f64).collect();
            edit::push_attribute(&target.info, chunk, &scores)?;
        }
        if d.keep.iter().any(|k| !k) {
            report.removed += d.keep.iter().filter(|k| !**k).count() as u64;
            edit::retain(chunk, &d.keep)?;
        }
        kept += chunk.len() as u64;
        if let Some(sink) = sink.as_mut() {
            sink.write_chunk(chunk)?;
        }
        progress(Event::Advance(n as u64));
        Ok(())
    })?;
    if merge.peek().is_some() || consumed != results.unwrap_or(0) {
        return Err(Error::Internal(format!(
            "{consumed} of {} results were written; the input changed while it was being cleaned?",
            results.unwrap_or(0)
        )));
    }
    if read_again != report.points_in {
        return Err(Error::Internal(format!(
            "the input held {} points on the first read and {read_again} on the last",
            report.points_in
        )));
    }
    if kept + report.removed != report.points_in {
        return Err(Error::Internal(format!(
            "{} points in, {kept} written + {} removed",
            report.points_in, report.removed
        )));
    }
    report.points_out = match sink {
        Some(sink) => sink.finish()?,
        None => kept,
    };
    report.seconds.write = t.elapsed().as_secs_f64();
    Ok(())
}

/// Each point of `chunk` with its result from `merge`: its position, score, passes, whether it is kept and
/// whether it is classified as noise.
#[allow(clippy::too_many_arguments)]
fn decide(
    offset: u64,
    info: &SourceInfo,
    chunk: &PointChunk,
    options: &CleanOptions,
    mode: Option<OutlierMode>,
    every_point: bool,
    merge: &mut Merge,
    consumed: &mut u64,
) -> Result<Decided> {
    let n = chunk.len();
    let skip = skipped(info, chunk, options.skip_classified);
    let mut d = Decided {
        xyz: Vec::with_capacity(n),
        scores: Vec::with_capacity(n),
        passes: Vec::with_capacity(n),
        keep: Vec::with_capacity(n),
        noise: Vec::new(),
        outlier: Vec::with_capacity(n),
    };
    for i in 0..n {
        let index = offset + chunk.index[i];
        let mut p = chunk.xyz[i];
        let mut score = if skip[i] { 1.0 } else { 0.0 };
        let (mut out, mut passes) = (false, 0.0);
        if merge.peek() == Some(index) {
            let r = merge
                .next_result()?
                .ok_or_else(|| Error::Internal("a peeked result vanished".into()))?;
            *consumed += 1;
            out = r.outlier;
            score = r.score;
            passes = r.passes;
            if !out {
                p = r.xyz;
            }
        } else if !skip[i] && every_point {
            return Err(Error::Internal(format!("no result for point {index}")));
        }
        d.xyz.push(p);
        d.scores.push(score);
        d.passes.push(passes);
        d.keep.push(!(out && mode == Some(OutlierMode::Remove)));
        d.outlier.push(out);
        if out && mode == Some(OutlierMode::Classify) {
            d.noise.push(i);
        }
    }
    Ok(d)
}

/// Appends a chunk's results to the arrays of a run in memory.
fn collect(
    m: &mut CleanedPoints,
    info: &SourceInfo,
    chunk: &PointChunk,
    d: &Decided,
    options: &CleanOptions,
    mode: Option<OutlierMode>,
) {
    m.xyz.extend_from_slice(&d.xyz);
    m.outlier.extend_from_slice(&d.outlier);
    m.score.extend_from_slice(&d.scores);
    m.passes.extend_from_slice(&d.passes);
    let classes = edit::classification(info, chunk);
    if classes.is_some() || mode == Some(OutlierMode::Classify) {
        let mut c = classes.unwrap_or_else(|| vec![0; chunk.len()]);
        for &i in &d.noise {
            c[i] = options.noise_class;
        }
        m.classification.get_or_insert_with(Vec::new).extend(c);
    }
}
