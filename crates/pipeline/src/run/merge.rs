//! The last read of a run: every point written in input order with its result from the k-way merge of the results
//! store (its new position, its class or its removal, its score), every other attribute kept; the counts checked
//! before the output is moved into place, so that a failed check leaves no output.

use std::path::Path;
use std::time::Instant;

use pointclean_io::{edit, Dimension, ScalarType, SourceInfo};

use super::scan::{skipped, stream};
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

/// Writes `output`: `input` read again, each point with its result from `merge` (keyed by the run's index,
/// `offset` + the index in the file). `results`: how many results the merge holds (every point cleaned); `None`
/// where the cloud passed through and every point is written as it was read.
#[allow(clippy::too_many_arguments)]
pub(super) fn write(
    input: &Path,
    offset: u64,
    output: &Path,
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
    let mut sink = pointclean_io::create(output, &target.info, &options.sink)?;
    let (mut read_again, mut consumed, mut kept) = (0u64, 0u64, 0u64);
    let (mut xyz, mut scores, mut keep, mut noise) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    stream(input, options.chunk_points, &options.cancel, |info, chunk| {
        let n = chunk.len();
        read_again += n as u64;
        xyz.clear();
        scores.clear();
        keep.clear();
        noise.clear();
        let skip = skipped(info, chunk, options.skip_classified);
        for i in 0..n {
            let index = offset + chunk.index[i];
            let mut p = chunk.xyz[i];
            let mut score = if skip[i] { 1.0 } else { 0.0 };
            let mut out = false;
            if merge.peek() == Some(index) {
                let r = merge
                    .next_result()?
                    .ok_or_else(|| Error::Internal("a peeked result vanished".into()))?;
                consumed += 1;
                out = r.outlier;
                score = r.score;
                if !out {
                    p = r.xyz;
                }
            } else if !skip[i] && results.is_some() {
                return Err(Error::Internal(format!("no result for point {index}")));
            }
            xyz.push(p);
            scores.push(score as f64);
            keep.push(!(out && mode == Some(OutlierMode::Remove)));
            if out {
                report.outliers += 1;
                if mode == Some(OutlierMode::Classify) {
                    noise.push(i);
                }
            }
        }
        let before: Vec<[f64; 3]> = chunk.xyz.clone();
        edit::set_xyz(info, chunk, &xyz)?;
        report.moved += (0..n).filter(|&i| keep[i] && chunk.xyz[i] != before[i]).count() as u64;
        if target.needs_class_dim {
            edit::push_attribute(&target.classify_info, chunk, &vec![0.0; n])?;
        }
        if !noise.is_empty() {
            edit::classify(
                &target.classify_info,
                chunk,
                &noise,
                options.noise_class,
                options.withheld,
            )?;
        }
        if options.scores {
            edit::push_attribute(&target.info, chunk, &scores)?;
        }
        if keep.iter().any(|k| !k) {
            report.removed += keep.iter().filter(|k| !**k).count() as u64;
            edit::retain(chunk, &keep)?;
        }
        kept += chunk.len() as u64;
        sink.write_chunk(chunk)?;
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
    report.points_out = sink.finish()?;
    report.seconds.write = t.elapsed().as_secs_f64();
    Ok(())
}
