//! PCPNet-style networks on local patches (PointCleanNet §4, after Guerrero et al.'s PCPNet): one architecture for
//! both stages, an outlier classifier `g` (one probability per patch centre, or per patch point) and a denoiser
//! `f` (one displacement).
//!
//! Input: patches `[B, N, 3]` centred on their point and divided by the radius (`pointclean-spatial` cuts them).
//! A quaternion STN rotates each patch to a canonical frame (the network sees `x·R`), per-point residual MLPs and a
//! feature STN follow, max (or sum) pooling makes a patch feature, and a head predicts. Displacements are rotated
//! back by `Rᵀ`; the caller multiplies them by the radius.
//!
//! Deviations from the reference code, on purpose:
//! - the last layer of every head (and of both STNs) is linear: the reference ends every block in a ReLU, so its
//!   displacements could not be negative; the outlier output is a sigmoid;
//! - a `dense` head (the paper's future-work item ii) predicts for every point of the patch from its per-point
//!   feature concatenated with the pooled feature, so far fewer patches than points are needed;
//! - weights are initialised from a seed (candle's CPU generator cannot be seeded), so training is reproducible.

use candle_core::{DType, Device, Module, ModuleT, Result, Tensor, Var};
use candle_nn::{BatchNorm, BatchNormConfig, Linear, VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use crate::ops;

/// Which network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Outlier probability (1 output, sigmoid).
    Outliers,
    /// Displacement (3 outputs, in patch units, rotated back).
    Denoise,
}

/// What the head predicts for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Head {
    /// The patch's centre point only (the paper).
    Center,
    /// Every point of the patch.
    Dense,
}

/// Symmetric function over the patch's points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pooling {
    /// Max (the reference).
    Max,
    /// Sum.
    Sum,
}

/// Architecture hyper-parameters (stored next to the weights).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Preset name (`paper`, `fast`, ...).
    pub preset: String,
    /// Which network.
    pub stage: Stage,
    /// What the head predicts for.
    pub head: Head,
    /// Points per patch N.
    pub points: usize,
    /// Quaternion STN: (per-point widths, FC widths), or `None` for no STN.
    pub qstn: Option<(Vec<usize>, Vec<usize>)>,
    /// Rows of each patch the quaternion STN reads, spread over the patch ([`stn_rows`]); `None`: every row.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stn_points: Option<usize>,
    /// Feature STN on the first features: (per-point widths, FC widths).
    pub fstn: Option<(Vec<usize>, Vec<usize>)>,
    /// Per-point widths before the feature STN (the last is the per-point "local" feature).
    pub local: Vec<usize>,
    /// Per-point widths after it (the last is the pooled width).
    pub global: Vec<usize>,
    /// Head widths before the final linear layer.
    pub head_widths: Vec<usize>,
    /// Pooling.
    pub pooling: Pooling,
    /// BatchNorm momentum of the running statistics (the reference's 0.01).
    pub bn_momentum: f64,
}

impl Config {
    /// The reference architecture, exactly: 500 points, QSTN 3→64→128→1024 / 1024→512→256→4, ResBlocks 3→64→64,
    /// feature STN 64→64→128→1024 / 1024→512→256→64², ResBlocks 64→64→128→1024, max pooling, head
    /// 1024→512→256→out (~28M parameters per stage with the centre head).
    pub fn paper(stage: Stage, head: Head) -> Config {
        Config {
            preset: "paper".into(),
            stage,
            head,
            points: 500,
            qstn: Some((vec![64, 128, 1024], vec![512, 256])),
            stn_points: None,
            fstn: Some((vec![64, 128, 1024], vec![512, 256])),
            local: vec![64, 64],
            global: vec![64, 128, 1024],
            head_widths: vec![512, 256],
            pooling: Pooling::Max,
            bn_momentum: 0.01,
        }
    }

    /// A CPU-sized network: 128 points, a narrow QSTN, no feature STN, widths 32-64-128.
    pub fn fast(stage: Stage, head: Head) -> Config {
        Config {
            preset: "fast".into(),
            stage,
            head,
            points: 128,
            qstn: Some((vec![32, 64, 128], vec![64])),
            stn_points: None,
            fstn: None,
            local: vec![32, 32],
            global: vec![64, 128],
            head_widths: vec![64, 32],
            pooling: Pooling::Max,
            bn_momentum: 0.01,
        }
    }

    /// A network small enough for unit tests.
    pub fn tiny(stage: Stage, head: Head) -> Config {
        Config {
            preset: "tiny".into(),
            stage,
            head,
            points: 16,
            qstn: Some((vec![8, 16], vec![8])),
            stn_points: None,
            fstn: Some((vec![8], vec![8])),
            local: vec![8],
            global: vec![16],
            head_widths: vec![8],
            pooling: Pooling::Max,
            bn_momentum: 0.01,
        }
    }

    /// Rows of a patch the quaternion STN reads: [`Self::stn_points`] within 2..=N, or N.
    pub fn stn_reads(&self) -> usize {
        self.stn_points.map_or(self.points, |m| m.clamp(2, self.points.max(2)))
    }

    /// Outputs per prediction.
    pub fn outputs(&self) -> usize {
        match self.stage {
            Stage::Outliers => 1,
            Stage::Denoise => 3,
        }
    }
}

/// A BatchNorm with handles on its running statistics, so that the fused training path ([`crate::ops`]) can
/// update them as candle's own training forward does.
#[derive(Debug, Clone)]
struct Norm {
    bn: BatchNorm,
    /// The running mean and variance as variables (`None` when loaded read-only: no fused training).
    running: Option<(Var, Var)>,
    momentum: f64,
}

fn bn(c: usize, momentum: f64, vb: VarBuilder) -> Result<Norm> {
    let bn = candle_nn::batch_norm(
        c,
        BatchNormConfig {
            eps: 1e-5,
            remove_mean: true,
            affine: true,
            momentum,
        },
        vb,
    )?;
    let (m, v) = (bn.running_mean(), bn.running_var());
    // `Var::from_tensor` of a variable shares its storage (so updates reach the VarMap); of a constant it would copy.
    let running = (m.is_variable() && v.is_variable())
        .then(|| Ok::<_, candle_core::Error>((Var::from_tensor(m)?, Var::from_tensor(v)?)))
        .transpose()?;
    Ok(Norm { bn, running, momentum })
}

impl Norm {
    /// Training-mode BatchNorm of `z + bias` (`z`: `[R, C]`, the linear layer's output without its bias) through
    /// [`ops::BatchNorm`], optionally with ReLU. The bias cancels in the normalisation, so only the running mean
    /// sees it (its gradient is exactly zero, as it is in candle's composition up to rounding).
    fn train_fused(&self, z: &Tensor, bias: Option<&Tensor>, relu: bool) -> Result<Tensor> {
        let (mean, var) = ops::batch_stats(z)?;
        let (rows, c) = z.dims2()?;
        if let Some((rm, rv)) = &self.running {
            let b: Vec<f32> = match bias {
                Some(b) => b.to_vec1()?,
                None => vec![0.0; c],
            };
            let m = self.momentum;
            let unbias = rows as f64 / (rows as f64 - 1.0);
            let old_m: Vec<f32> = rm.as_tensor().to_vec1()?;
            let old_v: Vec<f32> = rv.as_tensor().to_vec1()?;
            let new_m: Vec<f32> = (0..c)
                .map(|k| (old_m[k] as f64 * (1.0 - m) + (mean[k] + b[k] as f64) * m) as f32)
                .collect();
            let new_v: Vec<f32> = (0..c)
                .map(|k| (old_v[k] as f64 * (1.0 - m) + var[k] * unbias * m) as f32)
                .collect();
            rm.set(&Tensor::from_vec(new_m, c, z.device())?)?;
            rv.set(&Tensor::from_vec(new_v, c, z.device())?)?;
        }
        let eps = self.bn.eps();
        let op = ops::BatchNorm {
            mean: mean.iter().map(|&v| v as f32).collect(),
            inv_std: var.iter().map(|&v| (1.0 / (v + eps).sqrt()) as f32).collect(),
            relu,
        };
        let (gamma, beta) = match self.bn.weight_and_bias() {
            Some((g, b)) => (g.clone(), b.clone()),
            None => (
                Tensor::ones(c, DType::F32, z.device())?,
                Tensor::zeros(c, DType::F32, z.device())?,
            ),
        };
        z.contiguous()?.apply_op3(&gamma, &beta, op)
    }
}

/// How a forward pass runs: training (batch statistics) or not, and whether training uses [`crate::ops`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mode {
    train: bool,
    fused: bool,
}

/// A ResBlock's input: rows, or the dense head's `[local | pooled spread over the patch]` left unassembled.
enum Input<'a> {
    Rows(&'a Tensor),
    Split {
        local: &'a Tensor,
        pooled: &'a Tensor,
        points: usize,
    },
}

impl Input<'_> {
    fn assembled(&self) -> Result<Tensor> {
        match self {
            Input::Rows(x) => Ok((*x).clone()),
            Input::Split { local, pooled, points } => {
                let (b, c) = pooled.dims2()?;
                let spread = pooled
                    .unsqueeze(1)?
                    .broadcast_as((b, *points, c))?
                    .reshape((b * points, c))?;
                Tensor::cat(&[*local, &spread], 1)
            }
        }
    }

    /// `x·Wᵀ` without the bias; the split form multiplies the pooled half once per patch.
    fn times(&self, l: &Linear) -> Result<Tensor> {
        let w = l.weight();
        match self {
            Input::Rows(x) => x.matmul(&w.t()?),
            Input::Split { local, pooled, points } => {
                let cl = local.dim(1)?;
                let wl = w.narrow(1, 0, cl)?.contiguous()?;
                let wp = w.narrow(1, cl, w.dim(1)? - cl)?.contiguous()?;
                let p = pooled.matmul(&wp.t()?)?.apply_op1(ops::Spread { points: *points })?;
                local.matmul(&wl.t()?)? + p
            }
        }
    }
}

/// l1 → BN → ReLU → l2 → BN, plus a shortcut (identity, or linear + BN when widths differ), then ReLU; over rows.
/// After [`PcpNet::folded`] the BatchNorms are folded into the linear layers (`None`).
#[derive(Debug, Clone)]
struct ResBlock {
    l1: Linear,
    bn1: Option<Norm>,
    l2: Linear,
    bn2: Option<Norm>,
    shortcut: Option<(Linear, Option<Norm>)>,
}

fn norm(bn: &Option<Norm>, x: Tensor, train: bool) -> Result<Tensor> {
    match bn {
        Some(b) => b.bn.forward_t(&x, train),
        None => Ok(x),
    }
}

/// `bn(linear(x))` as one linear layer, with the BatchNorm's running statistics (inference only).
fn fold(l: &Linear, bn: &Option<Norm>) -> Result<Linear> {
    let Some(bn) = bn else { return Ok(l.clone()) };
    let bn = &bn.bn;
    let (gamma, beta) = match bn.weight_and_bias() {
        Some((g, b)) => (g.clone(), b.clone()),
        None => (bn.running_mean().ones_like()?, bn.running_mean().zeros_like()?),
    };
    let scale = (gamma / (bn.running_var() + bn.eps())?.sqrt()?)?;
    let w = l.weight().broadcast_mul(&scale.unsqueeze(1)?)?;
    let b = match l.bias() {
        Some(b) => b.clone(),
        None => scale.zeros_like()?,
    };
    let b = ((b - bn.running_mean())? * &scale)?.add(&beta)?;
    Ok(Linear::new(w, Some(b)))
}

/// `linear → BN (→ ReLU)` on the fused path, or on candle's ops where the layer has no BatchNorm.
fn linear_norm(l: &Linear, bn: &Option<Norm>, x: &Input, relu: bool) -> Result<Tensor> {
    match bn {
        Some(n) => n.train_fused(&x.times(l)?, l.bias(), relu),
        None => {
            let mut y = x.times(l)?;
            if let Some(b) = l.bias() {
                y = y.broadcast_add(b)?;
            }
            if relu {
                y.relu()
            } else {
                Ok(y)
            }
        }
    }
}

impl ResBlock {
    fn new(cin: usize, cout: usize, momentum: f64, vb: VarBuilder) -> Result<ResBlock> {
        let shortcut = if cin == cout {
            None
        } else {
            Some((
                candle_nn::linear(cin, cout, vb.pp("ls"))?,
                Some(bn(cout, momentum, vb.pp("bns"))?),
            ))
        };
        Ok(ResBlock {
            l1: candle_nn::linear(cin, cout, vb.pp("l1"))?,
            bn1: Some(bn(cout, momentum, vb.pp("bn1"))?),
            l2: candle_nn::linear(cout, cout, vb.pp("l2"))?,
            bn2: Some(bn(cout, momentum, vb.pp("bn2"))?),
            shortcut,
        })
    }

    fn forward_t(&self, x: &Input, mode: Mode) -> Result<Tensor> {
        if mode.train && mode.fused {
            return self.forward_fused(x);
        }
        let x = x.assembled()?;
        let h = norm(&self.bn1, self.l1.forward(&x)?, mode.train)?.relu()?;
        let h = norm(&self.bn2, self.l2.forward(&h)?, mode.train)?;
        let s = match &self.shortcut {
            Some((l, b)) => norm(b, l.forward(&x)?, mode.train)?,
            None => x.clone(),
        };
        (h + s)?.relu()
    }

    /// Training forward through [`crate::ops`].
    fn forward_fused(&self, x: &Input) -> Result<Tensor> {
        let h = linear_norm(&self.l1, &self.bn1, x, true)?;
        let h = linear_norm(&self.l2, &self.bn2, &Input::Rows(&h), false)?;
        let s = match &self.shortcut {
            Some((l, b)) => linear_norm(l, b, x, false)?,
            None => x.assembled()?.contiguous()?,
        };
        h.contiguous()?.apply_op2(&s, ops::AddRelu)
    }

    fn folded(&self) -> Result<ResBlock> {
        Ok(ResBlock {
            l1: fold(&self.l1, &self.bn1)?,
            bn1: None,
            l2: fold(&self.l2, &self.bn2)?,
            bn2: None,
            shortcut: self
                .shortcut
                .as_ref()
                .map(|(l, b)| fold(l, b).map(|l| (l, None)))
                .transpose()?,
        })
    }
}

/// A chain of ResBlocks from `cin` through `widths`.
#[derive(Debug, Clone)]
struct Mlp(Vec<ResBlock>);

impl Mlp {
    fn new(cin: usize, widths: &[usize], momentum: f64, vb: VarBuilder) -> Result<Mlp> {
        let mut c = cin;
        let mut blocks = Vec::new();
        for (i, &w) in widths.iter().enumerate() {
            blocks.push(ResBlock::new(c, w, momentum, vb.pp(i.to_string()))?);
            c = w;
        }
        Ok(Mlp(blocks))
    }

    fn forward_t(&self, x: &Input, mode: Mode) -> Result<Tensor> {
        let mut blocks = self.0.iter();
        let mut h = match blocks.next() {
            Some(b) => b.forward_t(x, mode)?,
            None => x.assembled()?,
        };
        for b in blocks {
            h = b.forward_t(&Input::Rows(&h), mode)?;
        }
        Ok(h)
    }

    fn folded(&self) -> Result<Mlp> {
        Ok(Mlp(self.0.iter().map(ResBlock::folded).collect::<Result<_>>()?))
    }
}

/// `[B, N, C]` → `[B, C]`.
fn pool(x: &Tensor, pooling: Pooling, mode: Mode) -> Result<Tensor> {
    match pooling {
        Pooling::Max if mode.train && mode.fused => x.contiguous()?.apply_op1(ops::MaxPool),
        Pooling::Max => x.max(1),
        Pooling::Sum => x.sum(1),
    }
}

/// A spatial transformer: per-point MLP, pooling, FC MLP, a linear layer to `out` values plus `bias`.
#[derive(Debug, Clone)]
struct Stn {
    point: Mlp,
    fc: Mlp,
    out: Linear,
    pooling: Pooling,
}

impl Stn {
    fn new(cin: usize, widths: &(Vec<usize>, Vec<usize>), out: usize, cfg: &Config, vb: VarBuilder) -> Result<Stn> {
        let pw = *widths.0.last().unwrap_or(&cin);
        let fw = *widths.1.last().unwrap_or(&pw);
        Ok(Stn {
            point: Mlp::new(cin, &widths.0, cfg.bn_momentum, vb.pp("point"))?,
            fc: Mlp::new(pw, &widths.1, cfg.bn_momentum, vb.pp("fc"))?,
            out: candle_nn::linear(fw, out, vb.pp("out"))?,
            pooling: cfg.pooling,
        })
    }

    fn folded(&self) -> Result<Stn> {
        Ok(Stn {
            point: self.point.folded()?,
            fc: self.fc.folded()?,
            out: self.out.clone(),
            pooling: self.pooling,
        })
    }

    /// `x`: `[B·N, C]` rows of B patches; returns `[B, out]`.
    fn forward_t(&self, x: &Tensor, b: usize, mode: Mode) -> Result<Tensor> {
        let h = self.point.forward_t(&Input::Rows(x), mode)?;
        let c = h.dim(1)?;
        let g = pool(&h.reshape((b, (), c))?, self.pooling, mode)?;
        self.out.forward(&self.fc.forward_t(&Input::Rows(&g), mode)?)
    }
}

/// The rows the quaternion STN reads of each of `patches` patches of `n` xyz rows (`xyz`, `[patches, n, 3]`), `m`
/// per patch (2 ≤ m < n), as row indices into the `patches × n` rows: spread evenly over the patch's real rows
/// (those up to its last non-zero one: padding is zero rows at the end), the last of them a padding row where
/// the patch has one, so that the pooling sees what it sees over the whole patch. A patch of at most `m` real rows
/// is read from its first `m` rows (all of its real rows, and padding).
pub fn stn_rows(xyz: &[f32], patches: usize, n: usize, m: usize, picks: &mut Vec<usize>) {
    picks.clear();
    for p in 0..patches {
        let rows = &xyz[p * n * 3..(p + 1) * n * 3];
        let real = rows
            .chunks_exact(3)
            .rposition(|r| r.iter().any(|&v| v != 0.0))
            .map_or(0, |i| i + 1);
        if real <= m {
            picks.extend((0..m).map(|i| p * n + i.min(n - 1)));
            continue;
        }
        let spread = if real < n { m - 1 } else { m };
        picks.extend((0..spread).map(|i| p * n + i * real / spread));
        if spread < m {
            picks.push(p * n + n - 1);
        }
    }
}

/// Rotation matrices `[B, 3, 3]` of quaternions `[B, 4]` (w, x, y, z), with s = 2/|q|² (no normalisation needed).
pub fn quaternion_to_rotation(q: &Tensor) -> Result<Tensor> {
    let c = |i: usize| q.narrow(1, i, 1);
    let (w, x, y, z) = (c(0)?, c(1)?, c(2)?, c(3)?);
    let s = (q.sqr()?.sum_keepdim(1)?.recip()? * 2.0)?;
    let one = Tensor::ones_like(&w)?;
    let m = |a: &Tensor, b: &Tensor| a.mul(b);
    let r00 = (&one - (m(&y, &y)? + m(&z, &z)?)?.mul(&s)?)?;
    let r01 = (m(&x, &y)? - m(&z, &w)?)?.mul(&s)?;
    let r02 = (m(&x, &z)? + m(&y, &w)?)?.mul(&s)?;
    let r10 = (m(&x, &y)? + m(&z, &w)?)?.mul(&s)?;
    let r11 = (&one - (m(&x, &x)? + m(&z, &z)?)?.mul(&s)?)?;
    let r12 = (m(&y, &z)? - m(&x, &w)?)?.mul(&s)?;
    let r20 = (m(&x, &z)? - m(&y, &w)?)?.mul(&s)?;
    let r21 = (m(&y, &z)? + m(&x, &w)?)?.mul(&s)?;
    let r22 = (&one - (m(&x, &x)? + m(&y, &y)?)?.mul(&s)?)?;
    Tensor::cat(&[r00, r01, r02, r10, r11, r12, r20, r21, r22], 1)?.reshape(((), 3, 3))
}

/// What a forward pass returns.
#[derive(Debug, Clone)]
pub struct Output {
    /// `[B, out]` (centre head) or `[B, N, out]` (dense head): probabilities or displacements in patch units.
    pub prediction: Tensor,
    /// `[B, 3, 3]` canonical-frame rotations (identity without a QSTN).
    pub rotation: Tensor,
    /// `[B, C]` pooled patch features.
    pub pooled: Tensor,
}

/// One PointCleanNet network (outlier classifier or denoiser).
#[derive(Debug, Clone)]
pub struct PcpNet {
    config: Config,
    qstn: Option<Stn>,
    local: Mlp,
    fstn: Option<Stn>,
    global: Mlp,
    head: Mlp,
    out: Linear,
    /// Train on the CPU through [`crate::ops`].
    fused: bool,
}

/// A folded ResBlock's layers (for [`crate::infer`]).
pub(crate) struct ResBlockWeights {
    pub l1: Linear,
    pub l2: Linear,
    pub shortcut: Option<Linear>,
}

/// A folded STN's layers.
pub(crate) struct StnWeights {
    pub point: Vec<ResBlockWeights>,
    pub fc: Vec<ResBlockWeights>,
    pub out: Linear,
}

/// A folded network's layers.
pub(crate) struct PcpWeights {
    pub qstn: Option<StnWeights>,
    pub local: Vec<ResBlockWeights>,
    pub fstn: Option<StnWeights>,
    pub global: Vec<ResBlockWeights>,
    pub head: Vec<ResBlockWeights>,
    pub out: Linear,
}

fn mlp_weights(m: &Mlp) -> Vec<ResBlockWeights> {
    m.0.iter()
        .map(|b| {
            debug_assert!(b.bn1.is_none() && b.bn2.is_none(), "folded");
            ResBlockWeights {
                l1: b.l1.clone(),
                l2: b.l2.clone(),
                shortcut: b.shortcut.as_ref().map(|(l, _)| l.clone()),
            }
        })
        .collect()
}

fn stn_weights(s: &Stn) -> StnWeights {
    StnWeights {
        point: mlp_weights(&s.point),
        fc: mlp_weights(&s.fc),
        out: s.out.clone(),
    }
}

impl PcpNet {
    /// The layers of a folded network.
    pub(crate) fn weights(&self) -> PcpWeights {
        PcpWeights {
            qstn: self.qstn.as_ref().map(stn_weights),
            local: mlp_weights(&self.local),
            fstn: self.fstn.as_ref().map(stn_weights),
            global: mlp_weights(&self.global),
            head: mlp_weights(&self.head),
            out: self.out.clone(),
        }
    }

    /// Builds the network; weights come from `vb` (a [`VarMap`] for training, safetensors for inference).
    pub fn new(config: &Config, vb: VarBuilder) -> Result<PcpNet> {
        let m = config.bn_momentum;
        let local_w = *config.local.last().unwrap_or(&3);
        let global_w = *config.global.last().unwrap_or(&local_w);
        let head_in = match config.head {
            Head::Center => global_w,
            Head::Dense => global_w + local_w,
        };
        let head_w = *config.head_widths.last().unwrap_or(&head_in);
        Ok(PcpNet {
            qstn: config
                .qstn
                .as_ref()
                .map(|w| Stn::new(3, w, 4, config, vb.pp("qstn")))
                .transpose()?,
            local: Mlp::new(3, &config.local, m, vb.pp("local"))?,
            fstn: config
                .fstn
                .as_ref()
                .map(|w| Stn::new(local_w, w, local_w * local_w, config, vb.pp("fstn")))
                .transpose()?,
            global: Mlp::new(local_w, &config.global, m, vb.pp("global"))?,
            head: Mlp::new(head_in, &config.head_widths, m, vb.pp("head"))?,
            out: candle_nn::linear(head_w, config.outputs(), vb.pp("out"))?,
            config: config.clone(),
            fused: true,
        })
    }

    /// The same network for inference with every BatchNorm folded into the linear layer before it (running
    /// statistics), so that a forward pass is matmuls, additions and ReLUs only. Do not train it.
    pub fn folded(&self) -> Result<PcpNet> {
        Ok(PcpNet {
            config: self.config.clone(),
            qstn: self.qstn.as_ref().map(Stn::folded).transpose()?,
            local: self.local.folded()?,
            fstn: self.fstn.as_ref().map(Stn::folded).transpose()?,
            global: self.global.folded()?,
            head: self.head.folded()?,
            out: self.out.clone(),
            fused: self.fused,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Whether training on the CPU runs through this crate's fused ops ([`crate::ops`], the default) or candle's
    /// own composition (the reference they are tested against; a GPU always uses candle's).
    pub fn set_fused_training(&mut self, on: bool) {
        self.fused = on;
    }

    /// Runs `patches` (`[B, N, 3]`, f32) in training (`train`, batch statistics) or inference mode.
    pub fn forward_t(&self, patches: &Tensor, train: bool) -> Result<Output> {
        let (b, n, _) = patches.dims3()?;
        let dev = patches.device();
        let mode = Mode {
            train,
            fused: self.fused && dev.is_cpu(),
        };
        let rows = patches.reshape((b * n, 3))?;
        let (x, rotation) = match &self.qstn {
            Some(stn) => {
                let identity = Tensor::new(&[1f32, 0., 0., 0.], dev)?.unsqueeze(0)?;
                let read = self.config.stn_reads();
                let q = if read < n {
                    let mut picks = Vec::new();
                    stn_rows(&patches.flatten_all()?.to_vec1::<f32>()?, b, n, read, &mut picks);
                    let picks: Vec<u32> = picks.iter().map(|&i| i as u32).collect();
                    let idx = Tensor::from_vec(picks, b * read, dev)?;
                    stn.forward_t(&rows.index_select(&idx, 0)?, b, mode)?
                } else {
                    stn.forward_t(&rows, b, mode)?
                };
                let q = q.broadcast_add(&identity)?;
                let r = quaternion_to_rotation(&q)?;
                (patches.matmul(&r)?, r)
            }
            None => (
                patches.clone(),
                Tensor::eye(3, DType::F32, dev)?.unsqueeze(0)?.repeat((b, 1, 1))?,
            ),
        };
        let mut local = self.local.forward_t(&Input::Rows(&x.reshape((b * n, 3))?), mode)?;
        let c = local.dim(1)?;
        if let Some(stn) = &self.fstn {
            let eye = Tensor::eye(c, DType::F32, dev)?.reshape((1, c * c))?;
            let t = stn
                .forward_t(&local, b, mode)?
                .broadcast_add(&eye)?
                .reshape((b, c, c))?;
            local = local.reshape((b, n, c))?.matmul(&t)?.reshape((b * n, c))?;
        }
        let g = self.global.forward_t(&Input::Rows(&local), mode)?;
        let gc = g.dim(1)?;
        let pooled = pool(&g.reshape((b, n, gc))?, self.config.pooling, mode)?;
        let head_in = match self.config.head {
            Head::Center => Input::Rows(&pooled),
            Head::Dense => Input::Split {
                local: &local,
                pooled: &pooled,
                points: n,
            },
        };
        let mut y = self.out.forward(&self.head.forward_t(&head_in, mode)?)?;
        if self.config.head == Head::Dense {
            y = y.reshape((b, n, self.config.outputs()))?;
        }
        let prediction = match self.config.stage {
            Stage::Outliers => candle_nn::ops::sigmoid(&y)?,
            Stage::Denoise => {
                // Back from the canonical frame: x' = x·R, so d = d'·Rᵀ.
                let rt = rotation.transpose(1, 2)?.contiguous()?;
                match self.config.head {
                    Head::Center => y.unsqueeze(1)?.matmul(&rt)?.squeeze(1)?,
                    Head::Dense => y.matmul(&rt)?,
                }
            }
        };
        Ok(Output {
            prediction,
            rotation,
            pooled,
        })
    }
}

/// Replaces every variable of `varmap` with values drawn from `seed`, in name order: linear weights Kaiming-normal
/// (std √2/√fan_in), linear biases uniform ±1/√fan_in, BatchNorm weights 1, biases and running means 0, running
/// variances 1; and the last linear layer of each STN zero, so that it starts at the identity.
pub fn init_weights(varmap: &VarMap, seed: u64) -> Result<()> {
    let data = varmap.data().lock().expect("varmap lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = pointclean_spatial::SplitMix64::new(seed);
    for name in names {
        let var = &data[name];
        let shape = var.shape().clone();
        let n = shape.elem_count();
        let is_bn = name.split('.').any(|p| p.starts_with("bn"));
        let is_stn_out = (name.starts_with("qstn.out") || name.starts_with("fstn.out")) && !is_bn;
        let fan_in = if shape.dims().len() == 2 { shape.dims()[1] } else { 0 };
        let values: Vec<f32> = if is_stn_out {
            vec![0.0; n]
        } else if name.ends_with("running_var") {
            vec![1.0; n]
        } else if name.ends_with("running_mean") {
            vec![0.0; n]
        } else if is_bn {
            vec![if name.ends_with("weight") { 1.0 } else { 0.0 }; n]
        } else if name.ends_with("weight") {
            let std = (2.0 / fan_in.max(1) as f64).sqrt();
            (0..n)
                .map(|_| {
                    let (u1, u2) = (1.0 - rng.uniform(), rng.uniform());
                    (std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
                })
                .collect()
        } else {
            // A linear bias: its layer's fan-in is the weight's second dimension.
            let wname = name.trim_end_matches("bias").to_string() + "weight";
            let fan = data.get(&wname).map_or(1, |w| w.dims().get(1).copied().unwrap_or(1));
            let bound = 1.0 / (fan as f64).sqrt();
            (0..n).map(|_| ((rng.uniform() * 2.0 - 1.0) * bound) as f32).collect()
        };
        var.set(&Tensor::from_vec(values, shape, var.device())?)?;
    }
    Ok(())
}

/// A network with fresh, seeded weights, and the [`VarMap`] that holds them (for training or saving).
pub fn fresh(config: &Config, seed: u64, device: &Device) -> Result<(PcpNet, VarMap)> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let net = PcpNet::new(config, vb)?;
    init_weights(&varmap, seed)?;
    Ok((net, varmap))
}

/// Number of trainable values (BatchNorm running statistics excluded).
pub fn parameter_count(varmap: &VarMap) -> usize {
    let data = varmap.data().lock().expect("varmap lock");
    data.iter()
        .filter(|(k, _)| !k.contains("running_"))
        .map(|(_, v)| v.elem_count())
        .sum()
}
