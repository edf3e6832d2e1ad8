//! Training-time CPU ops with hand-written backward: batch normalisation with batch statistics (optionally followed
//! by ReLU), residual add + ReLU, max over a patch's points, and the spread of a per-patch row over the patch's
//! points (the dense head). Candle composes these from broadcasts and reductions over a non-last dimension, which
//! dominate its CPU training step; here each is one or two passes over `[rows, channels]` in parallel row blocks.
//!
//! Sums run over fixed blocks of rows combined in block order, so results do not depend on the thread count. They
//! equal candle's compositions within float rounding (`tests/ops.rs`), ties of max pooling included: like candle,
//! every point holding the maximum gets the gradient (PyTorch gives it to one). A patch's zero-padding rows are
//! always tied, so this matters: on the tiny training test the first-point rule gave a 55 % higher validation loss
//! after 4 epochs (0.256 vs 0.165), and candle's rule reproduced candle's losses to 1e-8.

use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Storage, Tensor};
use rayon::prelude::*;

/// Rows per parallel block.
const BLOCK: usize = 128;

fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => bail!("fused op: the input is not contiguous"),
    }
}

/// Runs `f` on the contiguous `f32` data of `K` CPU tensors at once.
fn read<const K: usize, R>(ts: [&Tensor; K], f: impl FnOnce([&[f32]; K]) -> Result<R>) -> Result<R> {
    let ts = ts.map(|t| t.contiguous());
    let mut owned = Vec::with_capacity(K);
    for t in ts {
        owned.push(t?);
    }
    let guards: Vec<_> = owned.iter().map(|t| t.storage_and_layout()).collect();
    let mut slices = Vec::with_capacity(K);
    for (s, l) in &guards {
        match &**s {
            Storage::Cpu(c) => slices.push(slice(c, l)?),
            _ => bail!("fused op: CPU tensors only"),
        }
    }
    let Ok(slices) = <[&[f32]; K]>::try_from(slices) else {
        unreachable!("one slice per tensor")
    };
    f(slices)
}

fn tensor(v: Vec<f32>, shape: impl Into<Shape>, like: &Tensor) -> Result<Tensor> {
    Tensor::from_vec(v, shape, like.device())
}

/// Per-channel sums of `f(row)` over the rows of `[R, C]` data, in fixed blocks added in block order.
fn column_sums<const K: usize>(rows: usize, c: usize, f: impl Fn(usize, &mut [[f64; K]]) + Sync) -> Vec<[f64; K]> {
    let blocks = rows.div_ceil(BLOCK);
    let parts: Vec<Vec<[f64; K]>> = (0..blocks)
        .into_par_iter()
        .map(|b| {
            let mut acc = vec![[0f64; K]; c];
            for r in b * BLOCK..((b + 1) * BLOCK).min(rows) {
                f(r, &mut acc);
            }
            acc
        })
        .collect();
    let mut total = vec![[0f64; K]; c];
    for p in parts {
        for (t, v) in total.iter_mut().zip(p) {
            for k in 0..K {
                t[k] += v[k];
            }
        }
    }
    total
}

/// Per-channel mean and biased variance of `x` (`[R, C]`), accumulated in `f64`.
pub fn batch_stats(x: &Tensor) -> Result<(Vec<f64>, Vec<f64>)> {
    let (r, c) = x.dims2()?;
    if r == 0 {
        bail!("batch statistics of no rows");
    }
    read([x], |[d]| {
        let sums = column_sums::<2>(r, c, |row, acc| {
            for (a, &v) in acc.iter_mut().zip(&d[row * c..(row + 1) * c]) {
                let v = v as f64;
                a[0] += v;
                a[1] += v * v;
            }
        });
        let n = r as f64;
        let mean: Vec<f64> = sums.iter().map(|s| s[0] / n).collect();
        let var = sums
            .iter()
            .zip(&mean)
            .map(|(s, m)| (s[1] / n - m * m).max(0.0))
            .collect();
        Ok((mean, var))
    })
}

/// `y = γ·(x − mean)·inv_std + β`, then ReLU if asked, over `[R, C]` with `γ, β: [C]`; the statistics are the
/// batch's own (training mode), so the backward pass includes their dependence on `x`.
pub struct BatchNorm {
    /// Per-channel batch mean.
    pub mean: Vec<f32>,
    /// Per-channel `1/√(var + eps)`.
    pub inv_std: Vec<f32>,
    /// Apply ReLU after the affine step.
    pub relu: bool,
}

impl CustomOp3 for BatchNorm {
    fn name(&self) -> &'static str {
        "pointclean-batch-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, gamma, beta) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let c = gamma.len();
        if l1.dims().len() != 2 || l1.dims()[1] != c || beta.len() != c || self.mean.len() != c {
            bail!("batch norm: shapes {:?}, γ {c}, β {}", l1.dims(), beta.len());
        }
        let scale: Vec<f32> = gamma.iter().zip(&self.inv_std).map(|(g, s)| g * s).collect();
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(BLOCK * c)
            .zip(x.par_chunks(BLOCK * c))
            .for_each(|(yo, xi)| {
                for (yr, xr) in yo.chunks_exact_mut(c).zip(xi.chunks_exact(c)) {
                    for k in 0..c {
                        let v = (xr[k] - self.mean[k]) * scale[k] + beta[k];
                        yr[k] = if self.relu { v.max(0.0) } else { v };
                    }
                }
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (r, c) = x.dims2()?;
        let n = r as f64;
        let (dx, dgamma, dbeta) = read([x, res, grad, gamma], |[x, y, g, gamma]| {
            let masked = |i: usize| if self.relu && y[i] <= 0.0 { 0.0 } else { g[i] };
            let sums = column_sums::<2>(r, c, |row, acc| {
                for (k, a) in acc.iter_mut().enumerate() {
                    let i = row * c + k;
                    let gm = masked(i) as f64;
                    let xh = ((x[i] - self.mean[k]) * self.inv_std[k]) as f64;
                    a[0] += gm;
                    a[1] += gm * xh;
                }
            });
            let mean_g: Vec<f32> = sums.iter().map(|s| (s[0] / n) as f32).collect();
            let mean_gx: Vec<f32> = sums.iter().map(|s| (s[1] / n) as f32).collect();
            let scale: Vec<f32> = gamma.iter().zip(&self.inv_std).map(|(g, s)| g * s).collect();
            let mut dx = vec![0f32; r * c];
            dx.par_chunks_mut(BLOCK * c).enumerate().for_each(|(b, out)| {
                for (j, o) in out.chunks_exact_mut(c).enumerate() {
                    let row = b * BLOCK + j;
                    for k in 0..c {
                        let i = row * c + k;
                        let xh = (x[i] - self.mean[k]) * self.inv_std[k];
                        o[k] = scale[k] * (masked(i) - mean_g[k] - xh * mean_gx[k]);
                    }
                }
            });
            let dgamma = sums.iter().map(|s| s[1] as f32).collect::<Vec<_>>();
            let dbeta = sums.iter().map(|s| s[0] as f32).collect::<Vec<_>>();
            Ok((dx, dgamma, dbeta))
        })?;
        Ok((
            Some(tensor(dx, (r, c), x)?),
            Some(tensor(dgamma, c, x)?),
            Some(tensor(dbeta, c, x)?),
        ))
    }
}

/// `relu(a + b)` (a ResBlock's residual join).
pub struct AddRelu;

impl CustomOp2 for AddRelu {
    fn name(&self) -> &'static str {
        "pointclean-add-relu"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (a, b) = (slice(s1, l1)?, slice(s2, l2)?);
        if l1.shape() != l2.shape() {
            bail!("add-relu: shapes {:?} and {:?}", l1.dims(), l2.dims());
        }
        let mut y = vec![0f32; a.len()];
        y.par_chunks_mut(1 << 14)
            .zip(a.par_chunks(1 << 14).zip(b.par_chunks(1 << 14)))
            .for_each(|(y, (a, b))| {
                for i in 0..y.len() {
                    y[i] = (a[i] + b[i]).max(0.0);
                }
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(&self, a: &Tensor, _b: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = read([res, grad], |[y, g]| {
            let mut d = vec![0f32; y.len()];
            d.par_chunks_mut(1 << 14).enumerate().for_each(|(b, d)| {
                let o = b << 14;
                for i in 0..d.len() {
                    d[i] = if y[o + i] > 0.0 { g[o + i] } else { 0.0 };
                }
            });
            Ok(d)
        })?;
        let d = tensor(d, a.shape(), a)?;
        Ok((Some(d.clone()), Some(d)))
    }
}

/// Max over the points of each patch: `[B, N, C]` → `[B, C]`.
pub struct MaxPool;

impl CustomOp1 for MaxPool {
    fn name(&self) -> &'static str {
        "pointclean-max-pool"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let &[b, n, c] = l.dims() else {
            bail!("max pool: expected [B, N, C], got {:?}", l.dims())
        };
        if n == 0 {
            bail!("max pool over no points");
        }
        let mut y = vec![0f32; b * c];
        y.par_chunks_mut(c).zip(x.par_chunks(n * c)).for_each(|(y, x)| {
            y.copy_from_slice(&x[..c]);
            for row in x.chunks_exact(c).skip(1) {
                for k in 0..c {
                    y[k] = y[k].max(row[k]);
                }
            }
        });
        Ok((CpuStorage::F32(y), Shape::from((b, c))))
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (b, n, c) = arg.dims3()?;
        let dx = read([arg, res, grad], |[x, y, g]| {
            let mut dx = vec![0f32; b * n * c];
            dx.par_chunks_mut(n * c).enumerate().for_each(|(p, d)| {
                let (x, y, g) = (
                    &x[p * n * c..(p + 1) * n * c],
                    &y[p * c..(p + 1) * c],
                    &g[p * c..(p + 1) * c],
                );
                for (d, x) in d.chunks_exact_mut(c).zip(x.chunks_exact(c)) {
                    for k in 0..c {
                        if x[k] == y[k] {
                            d[k] = g[k];
                        }
                    }
                }
            });
            Ok(dx)
        })?;
        Ok(Some(tensor(dx, (b, n, c), arg)?))
    }
}

/// Each patch's row repeated for its `points` points: `[B, C]` → `[B·points, C]`.
pub struct Spread {
    /// Points per patch.
    pub points: usize,
}

impl CustomOp1 for Spread {
    fn name(&self) -> &'static str {
        "pointclean-spread"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let &[b, c] = l.dims() else {
            bail!("spread: expected [B, C], got {:?}", l.dims())
        };
        let n = self.points;
        let mut y = vec![0f32; b * n * c];
        y.par_chunks_mut(n * c).zip(x.par_chunks(c)).for_each(|(y, x)| {
            for row in y.chunks_exact_mut(c) {
                row.copy_from_slice(x);
            }
        });
        Ok((CpuStorage::F32(y), Shape::from((b * n, c))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (b, c) = arg.dims2()?;
        let n = self.points;
        let d = read([grad], |[g]| {
            let mut d = vec![0f32; b * c];
            d.par_chunks_mut(c).enumerate().for_each(|(p, d)| {
                for row in g[p * n * c..(p + 1) * n * c].chunks_exact(c) {
                    for k in 0..c {
                        d[k] += row[k];
                    }
                }
            });
            Ok(d)
        })?;
        Ok(Some(tensor(d, (b, c), arg)?))
    }
}
