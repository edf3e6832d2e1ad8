//! Training: patches cut on the fly from examples (noisy cloud + clean cloud or outlier labels), the paper's losses,
//! AdamW (or SGD with momentum, the reference's choice), validation each epoch, checkpoints, resume, early stop.
//!
//! Where examples come from is the caller's business ([`ExampleSource`]): the CLI corrupts clean shapes with
//! `pointclean-eval`'s generators, or reads the user's own noisy/clean pairs.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::{Optimizer, VarMap};
use pointclean_spatial::{Cloud, PatchBatch, PatchOptions, PatchShape, SplitMix64, PADDING};
use serde::{Deserialize, Serialize};

use crate::loss;
use crate::pcpnet::{fresh, Config, Head, PcpNet, Stage};
use crate::weights::{ModelFile, TrainingInfo};

/// One training example, in any units (patches are normalised by `radius`).
#[derive(Debug, Clone)]
pub struct Example {
    /// The corrupted cloud the network sees.
    pub noisy: Vec<[f64; 3]>,
    /// The clean surface (denoising targets).
    pub clean: Option<Vec<[f64; 3]>>,
    /// Per-point outlier labels (outlier targets), aligned with `noisy`.
    pub labels: Option<Vec<bool>>,
    /// Patch radius in the cloud's units.
    pub radius: f64,
}

/// A (possibly generated) set of examples; example `i` of epoch `e` must be the same every time it is asked for.
pub trait ExampleSource: Sync {
    /// Number of examples per epoch.
    fn len(&self) -> usize;
    /// True when empty.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Example `i` of epoch `epoch`.
    fn example(&self, epoch: usize, i: usize) -> Example;
}

/// Optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum OptimizerKind {
    /// AdamW (the default).
    Adamw {
        /// Learning rate.
        lr: f64,
        /// Decoupled weight decay.
        weight_decay: f64,
    },
    /// SGD with momentum (the reference: lr 1e-4, momentum 0.9 for outliers).
    Sgd {
        /// Learning rate.
        lr: f64,
        /// Momentum.
        momentum: f64,
    },
}

/// The denoising loss.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DenoiseLoss {
    /// L_a, α·nearest² + (1−α)·farthest² over the clean points in the patch (α 0.99).
    NearestFarthest,
    /// L_b, squared distance to the clean point nearest the noisy point.
    NearestClean,
    /// Dense head only: the Chamfer distance between a patch's predictions and their L_b targets as sets
    /// ([`crate::loss::chamfer`]), plus `chamfer_anchor` × L_b.
    Chamfer,
}

/// The outlier loss.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutlierLoss {
    /// L_o = |õ − o|, the paper's.
    #[default]
    L1,
    /// Binary cross-entropy: the same optimum, but its gradient does not vanish where the sigmoid saturates.
    Bce,
}

/// Training settings (a JSON file for `pointclean train`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Passes over the examples.
    pub epochs: usize,
    /// Patches per step.
    pub batch: usize,
    /// Patch centres drawn per example per epoch.
    pub patches_per_example: usize,
    /// Optimiser.
    pub optimizer: OptimizerKind,
    /// Denoising loss.
    pub denoise_loss: DenoiseLoss,
    /// Outlier loss.
    #[serde(default)]
    pub outlier_loss: OutlierLoss,
    /// α of L_a.
    pub alpha: f64,
    /// The weight of L_b beside the Chamfer loss ([`DenoiseLoss::Chamfer`]), which ties each prediction to its own
    /// point.
    #[serde(default = "chamfer_anchor")]
    pub chamfer_anchor: f64,
    /// Seed of the weights, the patch centres and the subsampling.
    pub seed: u64,
    /// Stop when the validation loss has not improved for this many epochs.
    pub early_stop: Option<usize>,
    /// Threads for patch extraction.
    pub threads: usize,
    /// Train through the fused CPU ops ([`crate::ops`]); `false`: candle's own composition (slower, for comparison).
    #[serde(default = "yes")]
    pub fused_ops: bool,
    /// Shuffle each epoch's patches across its examples before batching (`false`: every batch holds the patches of
    /// one example, one noise level and outlier fraction — what the models shipped before this option trained on).
    #[serde(default = "yes")]
    pub mix_examples: bool,
}

fn yes() -> bool {
    true
}

fn chamfer_anchor() -> f64 {
    0.1
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            epochs: 10,
            batch: 64,
            patches_per_example: 512,
            optimizer: OptimizerKind::Adamw {
                lr: 1e-3,
                weight_decay: 1e-4,
            },
            denoise_loss: DenoiseLoss::NearestFarthest,
            outlier_loss: OutlierLoss::L1,
            alpha: 0.99,
            chamfer_anchor: chamfer_anchor(),
            seed: 1,
            early_stop: None,
            threads: 2,
            fused_ops: true,
            mix_examples: true,
        }
    }
}

/// Progress of a run, for a progress bar.
#[derive(Debug, Clone)]
pub enum Event {
    /// A step finished.
    Step {
        /// Epoch (0-based).
        epoch: usize,
        /// Step within the epoch.
        step: usize,
        /// Steps in the epoch.
        steps: usize,
        /// Training loss of the step.
        loss: f32,
    },
    /// An epoch finished.
    Epoch {
        /// Epoch (0-based).
        epoch: usize,
        /// Mean training loss.
        train_loss: f64,
        /// Validation loss.
        validation_loss: f64,
        /// Seconds the epoch took.
        seconds: f64,
        /// Whether this is the best validation loss so far (and was saved).
        best: bool,
    },
}

/// Resumable state, saved next to the checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct State {
    epoch: usize,
    best_validation: f64,
    since_best: usize,
    history: Vec<(f64, f64)>,
}

/// Momentum SGD over the variables of a [`VarMap`] (candle's SGD has no momentum).
struct MomentumSgd {
    vars: Vec<candle_core::Var>,
    velocity: Vec<Tensor>,
    lr: f64,
    momentum: f64,
}

impl MomentumSgd {
    fn new(vars: Vec<candle_core::Var>, lr: f64, momentum: f64) -> candle_core::Result<MomentumSgd> {
        let velocity = vars
            .iter()
            .map(|v| v.zeros_like())
            .collect::<candle_core::Result<_>>()?;
        Ok(MomentumSgd {
            vars,
            velocity,
            lr,
            momentum,
        })
    }

    fn backward_step(&mut self, loss: &Tensor) -> candle_core::Result<()> {
        let grads = loss.backward()?;
        for (v, vel) in self.vars.iter().zip(self.velocity.iter_mut()) {
            if let Some(g) = grads.get(v) {
                *vel = ((&*vel * self.momentum)? + g)?;
                v.set(&(v.as_tensor() - (&*vel * self.lr)?)?)?;
            }
        }
        Ok(())
    }
}

enum Opt {
    Adam(candle_nn::AdamW),
    Sgd(MomentumSgd),
}

impl Opt {
    fn step(&mut self, loss: &Tensor) -> candle_core::Result<()> {
        match self {
            Opt::Adam(o) => o.backward_step(loss),
            Opt::Sgd(o) => o.backward_step(loss),
        }
    }
}

/// The patches of one example and their targets, ready for tensors.
struct Batch {
    patches: Tensor,
    /// Denoise: `[B, M, 3]` targets + `[B, M]` mask (L_a), or `[B, 3]` / `[B, N, 3]` (L_b); outliers: labels.
    targets: Tensor,
    target_mask: Option<Tensor>,
    point_mask: Option<Tensor>,
}

/// A batch whose targets are `width` values per prediction: `[B, width]` (centre head) or `[B, N, width]` (dense).
fn per_prediction(
    head: Head,
    patches: Tensor,
    point_mask: Tensor,
    values: Vec<f32>,
    width: usize,
    device: &Device,
) -> candle_core::Result<Batch> {
    let (b, n) = point_mask.dims2()?;
    let shape: Vec<usize> = if head == Head::Center {
        vec![b, width]
    } else {
        vec![b, n, width]
    };
    Ok(Batch {
        patches,
        targets: Tensor::from_vec(values, shape, device)?,
        target_mask: None,
        point_mask: Some(point_mask),
    })
}

/// One patch with its targets, before batching (so that a batch can mix patches of different examples).
struct Record {
    /// `N × 3` normalised coordinates.
    xyz: Vec<f32>,
    /// `N` flags: 1 for a real point, 0 for padding.
    mask: Vec<f32>,
    /// Per-prediction targets (`width` values, × N for the dense head), or for L_a the clean points around the
    /// centre (`M × 3`, M ≤ 4N).
    values: Vec<f32>,
}

/// The patches of one example, with their targets.
fn patch_records(config: &Config, options: &TrainOptions, ex: &Example, seed: u64) -> Vec<Record> {
    let n = config.points;
    let ids: Vec<u64> = (0..ex.noisy.len() as u64).collect();
    let cloud = Cloud::new(ex.noisy.clone(), ids);
    let mut rng = SplitMix64::new(seed);
    let count = options.patches_per_example.min(ex.noisy.len().max(1));
    let centres: Vec<u32> = (0..count)
        .map(|_| rng.below(ex.noisy.len().max(1) as u64) as u32)
        .collect();
    let po = PatchOptions {
        points: n,
        shape: PatchShape::Ball { radius: ex.radius },
        seed,
    };
    let mut pb = PatchBatch::default();
    cloud.patches(&centres, &po, options.threads, &mut pb);
    let clean_cloud = ex
        .clean
        .as_ref()
        .map(|c| Cloud::new(c.clone(), (0..c.len() as u64).collect()));
    let (mut s, mut near) = (Vec::new(), Vec::new());
    let inv = 1.0 / ex.radius;
    (0..pb.len())
        .map(|p| {
            let members = &pb.members[p * n..(p + 1) * n];
            let centre = ex.noisy[pb.centres[p] as usize];
            let values = match config.stage {
                Stage::Outliers => {
                    let labels = ex.labels.as_ref().expect("outlier examples carry labels");
                    let label = |m: u32| {
                        if m == PADDING {
                            0.0
                        } else {
                            labels[m as usize] as u8 as f32
                        }
                    };
                    match config.head {
                        Head::Center => vec![label(pb.centres[p])],
                        Head::Dense => members.iter().map(|&m| label(m)).collect(),
                    }
                }
                Stage::Denoise => {
                    let clean = clean_cloud.as_ref().expect("denoising examples carry a clean cloud");
                    let frame = |q: [f64; 3]| [0, 1, 2].map(|k| ((q[k] - centre[k]) * inv) as f32);
                    match options.denoise_loss {
                        // Clean points within r of the noisy centre, in the centre's patch frame; capped at 4N.
                        DenoiseLoss::NearestFarthest => {
                            clean.ball(&centre, ex.radius, &mut s, &mut near);
                            near.iter()
                                .take(4 * n)
                                .flat_map(|m| frame(clean.xyz()[m.index as usize]))
                                .collect()
                        }
                        // Target of each predicted point: its nearest clean point, in the patch frame.
                        DenoiseLoss::NearestClean | DenoiseLoss::Chamfer => {
                            let rows: Vec<u32> = match config.head {
                                Head::Center => vec![pb.centres[p]],
                                Head::Dense => members.to_vec(),
                            };
                            rows.iter()
                                .flat_map(|&m| {
                                    if m == PADDING {
                                        return [0f32; 3];
                                    }
                                    clean.knn(&ex.noisy[m as usize], 1, None, &mut s, &mut near);
                                    let q = near
                                        .first()
                                        .map_or(ex.noisy[m as usize], |k| clean.xyz()[k.index as usize]);
                                    frame(q)
                                })
                                .collect()
                        }
                    }
                }
            };
            Record {
                xyz: pb.xyz[p * n * 3..(p + 1) * n * 3].to_vec(),
                mask: members.iter().map(|&m| (m != PADDING) as u8 as f32).collect(),
                values,
            }
        })
        .collect()
}

/// A batch of `records`.
fn assemble(
    config: &Config,
    options: &TrainOptions,
    records: &[&Record],
    device: &Device,
) -> candle_core::Result<Batch> {
    let (b, n) = (records.len(), config.points);
    let cat = |f: &dyn Fn(&Record) -> &[f32]| records.iter().flat_map(|r| f(r).iter().copied()).collect::<Vec<f32>>();
    let patches = Tensor::from_vec(cat(&|r| &r.xyz), (b, n, 3), device)?;
    let point_mask = Tensor::from_vec(cat(&|r| &r.mask), (b, n), device)?;
    if config.stage == Stage::Denoise && options.denoise_loss == DenoiseLoss::NearestFarthest {
        let m = records.iter().map(|r| r.values.len() / 3).max().unwrap_or(0).max(1);
        let mut t = vec![0f32; b * m * 3];
        let mut mask = vec![0f32; b * m];
        for (i, r) in records.iter().enumerate() {
            t[i * m * 3..i * m * 3 + r.values.len()].copy_from_slice(&r.values);
            mask[i * m..i * m + r.values.len() / 3].fill(1.0);
        }
        return Ok(Batch {
            patches,
            targets: Tensor::from_vec(t, (b, m, 3), device)?,
            target_mask: Some(Tensor::from_vec(mask, (b, m), device)?),
            point_mask: Some(point_mask),
        });
    }
    per_prediction(
        config.head,
        patches,
        point_mask,
        cat(&|r| &r.values),
        config.outputs(),
        device,
    )
}

/// The batches of one step's worth of examples: their patches in one list, shuffled across the examples when
/// `options.mix_examples` (so that BatchNorm's batch statistics do not reveal an example's noise level or outlier
/// fraction, which eval mode cannot see), then cut into batches.
fn make_batches(
    config: &Config,
    options: &TrainOptions,
    records: &[Record],
    seed: u64,
    device: &Device,
) -> candle_core::Result<Vec<Batch>> {
    let mut order: Vec<&Record> = records.iter().collect();
    if options.mix_examples {
        let mut rng = SplitMix64::new(seed);
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
    }
    order
        .chunks(options.batch.max(1))
        .map(|c| assemble(config, options, c, device))
        .collect()
}

fn batch_loss(net: &PcpNet, batch: &Batch, options: &TrainOptions, train: bool) -> candle_core::Result<Tensor> {
    let config = net.config();
    let pred = net.forward_t(&batch.patches, train)?.prediction;
    match config.stage {
        Stage::Outliers => {
            let err = match options.outlier_loss {
                OutlierLoss::L1 => (&pred - &batch.targets)?.abs()?,
                OutlierLoss::Bce => {
                    let p = pred.clamp(1e-6f32, 1.0 - 1e-6)?;
                    let t = &batch.targets;
                    ((t * p.log()?)? + ((t.ones_like()? - t)? * (p.ones_like()? - &p)?.log()?)?)?.neg()?
                }
            };
            match config.head {
                Head::Center => err.mean_all(),
                Head::Dense => {
                    let mask = batch.point_mask.as_ref().expect("point mask").unsqueeze(2)?;
                    let total = mask.sum_all()?.to_scalar::<f32>()?.max(1.0);
                    err.mul(&mask)?.sum_all()? / total as f64
                }
            }
        }
        Stage::Denoise => {
            // Predicted positions in the patch frame: the centre is at the origin; dense points at their input.
            let pos = match config.head {
                Head::Center => pred,
                Head::Dense => (pred + &batch.patches)?,
            };
            let pm = if config.head == Head::Dense {
                batch.point_mask.as_ref()
            } else {
                None
            };
            match (&batch.target_mask, pm) {
                (Some(tm), _) => loss::nearest_farthest(&pos, &batch.targets, tm, pm, options.alpha),
                (None, Some(m)) if options.denoise_loss == DenoiseLoss::Chamfer => {
                    let set = loss::chamfer(&pos, &batch.targets, m)?;
                    set + (loss::squared_distance(&pos, &batch.targets, pm)? * options.chamfer_anchor)?
                }
                (None, _) => loss::squared_distance(&pos, &batch.targets, pm),
            }
        }
    }
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// Epochs run (including resumed ones).
    pub epochs: usize,
    /// Best validation loss.
    pub best_validation: f64,
    /// (train, validation) loss per epoch.
    pub history: Vec<(f64, f64)>,
    /// The best weights (`model.safetensors` + `model.json` in the output directory).
    pub model: PathBuf,
    /// Seconds.
    pub seconds: f64,
}

/// Trains `config` on `train`, validating on `validation`, writing checkpoints and the best model to `out`.
/// With `resume`, continues from `out/checkpoint.safetensors` and `out/state.json` (the optimiser's moments
/// restart from zero).
#[allow(clippy::too_many_arguments)]
pub fn train(
    config: &Config,
    training: &dyn ExampleSource,
    validation: &dyn ExampleSource,
    options: &TrainOptions,
    info: TrainingInfo,
    out: &Path,
    resume: bool,
    progress: &mut dyn FnMut(Event),
) -> crate::Result<TrainSummary> {
    // The first GPU when built with the `cuda` feature and one is present (candle's own ops there), else the CPU.
    let device = Device::cuda_if_available(0)?;
    std::fs::create_dir_all(out).map_err(|e| crate::Error::Io {
        path: out.to_path_buf(),
        source: e,
    })?;
    let (mut net, vars): (PcpNet, VarMap) = fresh(config, options.seed, &device)?;
    net.set_fused_training(options.fused_ops);
    let checkpoint = out.join("checkpoint.safetensors");
    let state_path = out.join("state.json");
    let mut state = State {
        epoch: 0,
        best_validation: f64::INFINITY,
        since_best: 0,
        history: Vec::new(),
    };
    if resume {
        let mut vars = vars.clone();
        vars.load(&checkpoint)?;
        let text = std::fs::read_to_string(&state_path).map_err(|e| crate::Error::Io {
            path: state_path.clone(),
            source: e,
        })?;
        state = serde_json::from_str(&text).map_err(|e| crate::Error::Format {
            path: state_path.clone(),
            message: e.to_string(),
        })?;
    }
    let mut opt = match options.optimizer {
        OptimizerKind::Adamw { lr, weight_decay } => Opt::Adam(candle_nn::AdamW::new(
            vars.all_vars(),
            candle_nn::ParamsAdamW {
                lr,
                weight_decay,
                ..Default::default()
            },
        )?),
        OptimizerKind::Sgd { lr, momentum } => Opt::Sgd(MomentumSgd::new(vars.all_vars(), lr, momentum)?),
    };
    let start = Instant::now();
    let model_path = out.join("model.safetensors");
    for epoch in state.epoch..options.epochs {
        let t = Instant::now();
        let mut losses = Vec::new();
        let mut records = Vec::new();
        let mut batches = Vec::new();
        for i in 0..training.len() {
            let ex = training.example(epoch, i);
            let seed = options.seed ^ ((epoch as u64) << 32) ^ (i as u64).wrapping_mul(0x9E37_79B9);
            let mut r = patch_records(config, options, &ex, seed);
            if options.mix_examples {
                records.append(&mut r);
            } else {
                batches.extend(make_batches(config, options, &r, 0, &device)?);
            }
        }
        batches.extend(make_batches(
            config,
            options,
            &records,
            options.seed ^ 0xB47C ^ epoch as u64,
            &device,
        )?);
        drop(records);
        let steps = batches.len();
        for (step, batch) in batches.iter().enumerate() {
            let l = batch_loss(&net, batch, options, true)?;
            opt.step(&l)?;
            let v = l.to_scalar::<f32>()?;
            losses.push(v as f64);
            progress(Event::Step {
                epoch,
                step,
                steps,
                loss: v,
            });
        }
        let train_loss = losses.iter().sum::<f64>() / losses.len().max(1) as f64;
        let mut vl = Vec::new();
        for i in 0..validation.len() {
            let ex = validation.example(0, i);
            let records = patch_records(config, options, &ex, options.seed ^ 0x5A5A ^ i as u64);
            for batch in make_batches(config, options, &records, 0, &device)? {
                vl.push(batch_loss(&net, &batch, options, false)?.to_scalar::<f32>()? as f64);
            }
        }
        let validation_loss = if vl.is_empty() {
            train_loss
        } else {
            vl.iter().sum::<f64>() / vl.len() as f64
        };
        let best = validation_loss < state.best_validation;
        if best {
            state.best_validation = validation_loss;
            state.since_best = 0;
            ModelFile::save(&vars, config, &info, &model_path)?;
        } else {
            state.since_best += 1;
        }
        state.history.push((train_loss, validation_loss));
        state.epoch = epoch + 1;
        vars.save(&checkpoint)?;
        let text = serde_json::to_string_pretty(&state).expect("state serialises");
        std::fs::write(&state_path, text).map_err(|e| crate::Error::Io {
            path: state_path.clone(),
            source: e,
        })?;
        progress(Event::Epoch {
            epoch,
            train_loss,
            validation_loss,
            seconds: t.elapsed().as_secs_f64(),
            best,
        });
        if options.early_stop.is_some_and(|p| state.since_best >= p) {
            break;
        }
    }
    Ok(TrainSummary {
        epochs: state.epoch,
        best_validation: state.best_validation,
        history: state.history,
        model: model_path,
        seconds: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Records of two examples, told apart by their first coordinate (0 or 1).
    fn records(per_example: usize) -> Vec<Record> {
        (0..2 * per_example)
            .map(|i| Record {
                xyz: vec![(i / per_example) as f32; 3 * 4],
                mask: vec![1.0; 4],
                values: vec![0.0; 4],
            })
            .collect()
    }

    fn sources(batches: &[Batch]) -> Vec<Vec<f32>> {
        batches
            .iter()
            .map(|b| {
                let v = b.patches.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                v.chunks(12).map(|p| p[0]).collect()
            })
            .collect()
    }

    #[test]
    fn batches_mix_examples_unless_told_not_to() {
        let config = Config {
            points: 4,
            ..Config::tiny(Stage::Outliers, Head::Dense)
        };
        let mut options = TrainOptions {
            batch: 8,
            ..TrainOptions::default()
        };
        let recs = records(32);
        let mixed = sources(&make_batches(&config, &options, &recs, 7, &Device::Cpu).unwrap());
        assert_eq!(mixed.len(), 8);
        assert!(mixed.iter().all(|b| b.len() == 8));
        // Every patch once, and most batches hold both examples (a shuffled batch of 8 from 32 + 32 is one-sided
        // with probability ~0.5 %; the seed is fixed).
        assert_eq!(mixed.iter().flatten().filter(|&&s| s == 1.0).count(), 32);
        assert!(
            mixed.iter().filter(|b| b.contains(&0.0) && b.contains(&1.0)).count() >= 6,
            "{mixed:?}"
        );
        // The same seed, the same batches.
        assert_eq!(
            mixed,
            sources(&make_batches(&config, &options, &recs, 7, &Device::Cpu).unwrap())
        );
        options.mix_examples = false;
        let plain = sources(&make_batches(&config, &options, &recs, 7, &Device::Cpu).unwrap());
        assert!(plain.iter().all(|b| b.iter().all(|&s| s == b[0])), "{plain:?}");
    }
}
