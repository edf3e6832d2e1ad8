//! Inference without candle: the folded network as plain matmuls (`gemm`, AVX-512 where the CPU has it) over
//! small groups of patches whose activations stay in cache, with bias, residual and ReLU fused into one pass per
//! layer. Same numbers as [`PcpNet::forward_t`] in inference mode (within float rounding; tested to 1e-4), several
//! times faster on a CPU because candle materialises every intermediate tensor of a whole batch.
//!
//! Also splits the dense head's first layer: `[local | pooled]·W = local·W_l + pooled·W_p`, the pooled half once
//! per patch instead of once per point.
//!
//! Patches go through in groups of a fixed size (the last one zero-padded), so a patch's prediction is the same
//! bits whichever batch and thread it travels in.

use candle_nn::Linear;

use crate::pcpnet::{stn_rows, Config, Head, PcpNet, Pooling, Stage};
use crate::Result;

/// `y = x·Wᵀ + b` with `W` row-major `[cout, cin]`.
#[derive(Debug, Clone)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    cin: usize,
    cout: usize,
}

impl Dense {
    fn of(l: &Linear) -> Result<Dense> {
        let (cout, cin) = l.weight().dims2()?;
        let w = l.weight().flatten_all()?.to_vec1::<f32>()?;
        let b = match l.bias() {
            Some(b) => b.to_vec1::<f32>()?,
            None => vec![0.0; cout],
        };
        Ok(Dense { w, b, cin, cout })
    }

    /// Multiply-adds ×2 over `rows` rows.
    fn flops(&self, rows: usize) -> f64 {
        2.0 * (self.cin * self.cout * rows) as f64
    }

    /// Columns `from..to` of the input side.
    fn columns(&self, from: usize, to: usize, bias: bool) -> Dense {
        let mut w = Vec::with_capacity(self.cout * (to - from));
        for o in 0..self.cout {
            w.extend_from_slice(&self.w[o * self.cin + from..o * self.cin + to]);
        }
        Dense {
            w,
            b: if bias { self.b.clone() } else { vec![0.0; self.cout] },
            cin: to - from,
            cout: self.cout,
        }
    }

    /// `out[rows × cout] (+)= x[rows × cin(stride)]·Wᵀ` (no bias).
    fn matmul(&self, x: &[f32], x_stride: usize, rows: usize, out: &mut [f32], accumulate: bool) {
        assert!(x.len() >= (rows.max(1) - 1) * x_stride + self.cin && out.len() >= rows * self.cout);
        // SAFETY: the asserts bound every index gemm touches: lhs rows×cin with row stride x_stride, rhs
        // cin×cout read from W [cout, cin] (row stride 1, column stride cin), dst rows×cout row-major.
        unsafe {
            gemm::gemm(
                rows,
                self.cout,
                self.cin,
                out.as_mut_ptr(),
                1,
                self.cout as isize,
                accumulate,
                x.as_ptr(),
                1,
                x_stride as isize,
                self.w.as_ptr(),
                self.cin as isize,
                1,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
}

/// A folded ResBlock: `relu(relu(x·W1 + b1)·W2 + shortcut(x) + b2 + bs)`.
#[derive(Debug, Clone)]
struct Block {
    l1: Dense,
    l2: Dense,
    shortcut: Option<Dense>,
    /// b2 + bs.
    bias: Vec<f32>,
}

fn relu_bias(v: &mut [f32], bias: &[f32]) {
    for row in v.chunks_exact_mut(bias.len()) {
        for (x, b) in row.iter_mut().zip(bias) {
            *x = (*x + b).max(0.0);
        }
    }
}

impl Block {
    fn cout(&self) -> usize {
        self.l1.cout
    }

    fn flops(&self, rows: usize) -> f64 {
        self.l1.flops(rows) + self.l2.flops(rows) + self.shortcut.as_ref().map_or(0.0, |s| s.flops(rows))
    }

    /// `out = block(x)` over `rows` rows; `tmp` is scratch.
    fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>, tmp: &mut Vec<f32>) {
        let c = self.cout();
        room(tmp, rows * c);
        room(out, rows * c);
        self.l1.matmul(x, self.l1.cin, rows, tmp, false);
        relu_bias(&mut tmp[..rows * c], &self.l1.b);
        match &self.shortcut {
            Some(s) => s.matmul(x, s.cin, rows, out, false),
            None => out[..rows * c].copy_from_slice(&x[..rows * c]),
        }
        self.l2.matmul(tmp, c, rows, out, true);
        relu_bias(&mut out[..rows * c], &self.bias);
    }
}

fn blocks(mlp: &[crate::pcpnet::ResBlockWeights]) -> Result<Vec<Block>> {
    mlp.iter()
        .map(|b| {
            let l1 = Dense::of(&b.l1)?;
            let l2 = Dense::of(&b.l2)?;
            let shortcut = b.shortcut.as_ref().map(Dense::of).transpose()?;
            let bias = match &shortcut {
                Some(s) => l2.b.iter().zip(&s.b).map(|(a, b)| a + b).collect(),
                None => l2.b.clone(),
            };
            Ok(Block { l1, l2, shortcut, bias })
        })
        .collect()
}

#[derive(Debug, Clone)]
struct Stn {
    point: Vec<Block>,
    fc: Vec<Block>,
    out: Dense,
}

fn blocks_flops(blocks: &[Block], rows: usize) -> f64 {
    blocks.iter().map(|b| b.flops(rows)).sum()
}

impl Stn {
    /// Over one patch of `n` points.
    fn flops(&self, n: usize) -> f64 {
        blocks_flops(&self.point, n) + blocks_flops(&self.fc, 1) + self.out.flops(1)
    }
}

/// The dense head's first block with its input split into the per-point and the pooled part.
#[derive(Debug, Clone)]
struct SplitBlock {
    l1_local: Dense,
    l1_pooled: Dense,
    sc_local: Option<Dense>,
    sc_pooled: Option<Dense>,
    l2: Dense,
    bias: Vec<f32>,
}

/// A network ready for fast CPU inference.
#[derive(Debug)]
pub struct Inference {
    config: Config,
    qstn: Option<Stn>,
    local: Vec<Block>,
    fstn: Option<Stn>,
    global: Vec<Block>,
    head: Vec<Block>,
    split: Option<SplitBlock>,
    out: Dense,
    group: usize,
    pool: std::sync::Mutex<Vec<Scratch>>,
}

impl Clone for Inference {
    fn clone(&self) -> Inference {
        Inference {
            config: self.config.clone(),
            qstn: self.qstn.clone(),
            local: self.local.clone(),
            fstn: self.fstn.clone(),
            global: self.global.clone(),
            head: self.head.clone(),
            split: self.split.clone(),
            out: self.out.clone(),
            group: self.group,
            pool: std::sync::Mutex::new(Vec::new()),
        }
    }
}

/// Per-thread buffers, kept between calls (re-growing them every batch page-faulted ~8% of the time away).
#[derive(Debug, Default)]
struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
    tmp: Vec<f32>,
    x: Vec<f32>,
    local: Vec<f32>,
    pooled: Vec<f32>,
    rot: Vec<f32>,
    fc_a: Vec<f32>,
    fc_b: Vec<f32>,
    per_patch: Vec<f32>,
    per_patch_sc: Vec<f32>,
    /// The rows the quaternion STN reads, and those rows.
    picks: Vec<usize>,
    stn_input: Vec<f32>,
}

fn pool(x: &[f32], patches: usize, n: usize, c: usize, pooling: Pooling, out: &mut Vec<f32>) {
    out.clear();
    out.resize(
        patches * c,
        if pooling == Pooling::Max {
            f32::NEG_INFINITY
        } else {
            0.0
        },
    );
    for p in 0..patches {
        let dst = &mut out[p * c..(p + 1) * c];
        for row in x[p * n * c..(p + 1) * n * c].chunks_exact(c) {
            match pooling {
                Pooling::Max => dst.iter_mut().zip(row).for_each(|(d, v)| *d = d.max(*v)),
                Pooling::Sum => dst.iter_mut().zip(row).for_each(|(d, v)| *d += v),
            }
        }
    }
}

/// `v` at least `len` long, for a buffer whose first `len` values the caller overwrites: grows it (zero-filled)
/// but never shrinks it, so a warm buffer is not filled again (the fills were 5 % of a noisy cloud's clean).
fn room(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

fn run_blocks(blocks: &[Block], x: &[f32], rows: usize, s_a: &mut Vec<f32>, s_b: &mut Vec<f32>, tmp: &mut Vec<f32>) {
    // Result ends in s_a.
    let len = rows * blocks.first().map_or(x.len() / rows.max(1), |b| b.l1.cin);
    room(s_a, len);
    s_a[..len].copy_from_slice(&x[..len]);
    run_blocks_in_place(blocks, rows, s_a, s_b, tmp);
}

/// `s_a = blocks(s_a)`.
fn run_blocks_in_place(blocks: &[Block], rows: usize, s_a: &mut Vec<f32>, s_b: &mut Vec<f32>, tmp: &mut Vec<f32>) {
    for b in blocks {
        b.forward(s_a, rows, s_b, tmp);
        std::mem::swap(s_a, s_b);
    }
}

/// Rotation (row-major 3×3) of a quaternion (w, x, y, z) with s = 2/|q|².
fn rotation(q: &[f32]) -> [f32; 9] {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    let s = 2.0 / (w * w + x * x + y * y + z * z);
    [
        1.0 - s * (y * y + z * z),
        s * (x * y - z * w),
        s * (x * z + y * w),
        s * (x * y + z * w),
        1.0 - s * (x * x + z * z),
        s * (y * z - x * w),
        s * (x * z - y * w),
        s * (y * z + x * w),
        1.0 - s * (x * x + y * y),
    ]
}

/// What the engine's gemm reaches on one of its layer shapes: `[2048 × k]·[k × n]`, the way [`Inference`] calls
/// it (one single-threaded gemm per thread, over `threads` threads), in GFLOP/s; median of 5 timings of `reps`
/// calls per thread. The ceiling a network's GFLOP/s is read against.
pub fn gemm_gflops(k: usize, n: usize, threads: usize, reps: usize) -> f64 {
    let rows = 2048;
    let layer = Dense {
        w: vec![0.25; k * n],
        b: vec![0.0; n],
        cin: k,
        cout: n,
    };
    let x = vec![0.5f32; rows * k];
    let threads = threads.max(1);
    let rate = |reps: usize| {
        let t = std::time::Instant::now();
        std::thread::scope(|s| {
            for _ in 0..threads {
                s.spawn(|| {
                    let mut out = vec![0f32; rows * n];
                    for _ in 0..reps {
                        layer.matmul(&x, k, rows, &mut out, false);
                    }
                    std::hint::black_box(&out);
                });
            }
        });
        layer.flops(rows) * (reps * threads) as f64 / t.elapsed().as_secs_f64() / 1e9
    };
    rate(1);
    let mut v: Vec<f64> = (0..5).map(|_| rate(reps.max(1))).collect();
    v.sort_by(f64::total_cmp);
    v[2]
}

impl Inference {
    /// Folds `net`'s batch norms and copies its weights.
    pub fn new(net: &PcpNet) -> Result<Inference> {
        let f = net.folded()?;
        let w = f.weights();
        let stn = |s: &Option<crate::pcpnet::StnWeights>| -> Result<Option<Stn>> {
            s.as_ref()
                .map(|s| {
                    Ok(Stn {
                        point: blocks(&s.point)?,
                        fc: blocks(&s.fc)?,
                        out: Dense::of(&s.out)?,
                    })
                })
                .transpose()
        };
        let config = net.config().clone();
        let mut head = blocks(&w.head)?;
        let local_w = *config.local.last().unwrap_or(&3);
        let split = if config.head == Head::Dense && !head.is_empty() {
            let first = head.remove(0);
            let cin = first.l1.cin;
            Some(SplitBlock {
                l1_local: first.l1.columns(0, local_w, false),
                l1_pooled: first.l1.columns(local_w, cin, true),
                sc_local: first.shortcut.as_ref().map(|s| s.columns(0, local_w, false)),
                sc_pooled: first.shortcut.as_ref().map(|s| s.columns(local_w, cin, false)),
                l2: first.l2.clone(),
                bias: first.bias.clone(),
            })
        } else {
            None
        };
        // About 2k rows per group: activations stay in L2.
        let group = (2048 / config.points).clamp(1, 32);
        Ok(Inference {
            qstn: stn(&w.qstn)?,
            local: blocks(&w.local)?,
            fstn: stn(&w.fstn)?,
            global: blocks(&w.global)?,
            head,
            split,
            out: Dense::of(&w.out)?,
            group,
            config,
            pool: std::sync::Mutex::new(Vec::new()),
        })
    }

    /// The architecture.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The same weights with the quaternion STN reading `points` rows of each patch ([`Config::stn_points`];
    /// `None`: every row), as if the model's configuration said so.
    pub fn reading_stn(&self, points: Option<usize>) -> Inference {
        let mut net = self.clone();
        net.config.stn_points = points;
        net
    }

    /// Rows predicted per patch: N (dense) or 1 (centre).
    pub fn rows(&self) -> usize {
        match self.config.head {
            Head::Dense => self.config.points,
            Head::Center => 1,
        }
    }

    /// The multiply-adds ×2 of the matmuls one patch costs here (what [`Self::predict`] does; bias, ReLU,
    /// pooling and the rotations not counted): the measure of a GFLOP/s figure beside gemm's.
    pub fn flops_per_patch(&self) -> f64 {
        let n = self.config.points;
        let cl = self.local.last().map_or(3, Block::cout);
        let transform = |s: &Stn, reads: usize, c: usize| s.flops(reads) + 2.0 * (c * c * n) as f64;
        let mut f = self
            .qstn
            .as_ref()
            .map_or(0.0, |q| transform(q, self.config.stn_reads(), 3));
        f += blocks_flops(&self.local, n) + self.fstn.as_ref().map_or(0.0, |t| transform(t, n, cl));
        f += blocks_flops(&self.global, n);
        let head_rows = self.rows();
        if let Some(sb) = &self.split {
            let pooled = sb.l1_pooled.flops(1) + sb.sc_pooled.as_ref().map_or(0.0, |d| d.flops(1));
            let local = sb.l1_local.flops(n) + sb.sc_local.as_ref().map_or(0.0, |d| d.flops(n));
            f += pooled + local + sb.l2.flops(n);
        }
        f + blocks_flops(&self.head, head_rows) + self.out.flops(head_rows)
    }

    /// Predictions for `count` patches (`[count, N, 3]` f32 in `patches`) over `threads` threads:
    /// `count × rows() × outputs` values (probabilities, or displacements in patch units rotated back).
    pub fn predict(&self, patches: &[f32], count: usize, threads: usize) -> Vec<f32> {
        let n = self.config.points;
        assert_eq!(patches.len(), count * n * 3, "[count, N, 3] patches");
        let per = self.rows() * self.config.outputs();
        let mut out = vec![0f32; count * per];
        let groups = count.div_ceil(self.group);
        let threads = threads.clamp(1, groups.max(1));
        let g = self.group;
        let work = |first: usize, out: &mut [f32]| {
            let mut s = self.pool.lock().map(|mut p| p.pop()).ok().flatten().unwrap_or_default();
            let mut input = vec![0f32; g * n * 3];
            let mut result = vec![0f32; g * per];
            for (k, dst) in out.chunks_mut(g * per).enumerate() {
                let gi = first + k;
                let have = (count - gi * g).min(g);
                input[..have * n * 3].copy_from_slice(&patches[gi * g * n * 3..(gi * g + have) * n * 3]);
                input[have * n * 3..].fill(0.0);
                self.group_forward(&input, &mut s, &mut result);
                dst.copy_from_slice(&result[..have * per]);
            }
            if let Ok(mut p) = self.pool.lock() {
                p.push(s);
            }
        };
        if threads == 1 {
            work(0, &mut out);
            return out;
        }
        let per_thread = groups.div_ceil(threads);
        std::thread::scope(|scope| {
            for (t, part) in out.chunks_mut(per_thread * g * per).enumerate() {
                scope.spawn(move || work(t * per_thread, part));
            }
        });
        out
    }

    /// The transform of each patch of the group from `n` rows of `cin` values per patch.
    fn stn(&self, stn: &Stn, x: &[f32], n: usize, cin: usize, s: &mut Scratch) -> Vec<f32> {
        let g = self.group;
        let rows = g * n;
        let mut a = std::mem::take(&mut s.a);
        let mut b = std::mem::take(&mut s.b);
        let mut tmp = std::mem::take(&mut s.tmp);
        run_blocks(&stn.point, &x[..rows * cin], rows, &mut a, &mut b, &mut tmp);
        let c = stn.point.last().map_or(cin, |b| b.cout());
        pool(&a, g, n, c, self.config.pooling, &mut s.pooled);
        let mut fa = std::mem::take(&mut s.fc_a);
        let mut fb = std::mem::take(&mut s.fc_b);
        run_blocks(&stn.fc, &s.pooled, g, &mut fa, &mut fb, &mut tmp);
        let mut y = vec![0f32; g * stn.out.cout];
        stn.out.matmul(&fa, stn.out.cin, g, &mut y, false);
        for row in y.chunks_exact_mut(stn.out.cout) {
            for (v, b) in row.iter_mut().zip(&stn.out.b) {
                *v += b;
            }
        }
        s.a = a;
        s.b = b;
        s.tmp = tmp;
        s.fc_a = fa;
        s.fc_b = fb;
        y
    }

    /// One group of exactly `group` patches.
    fn group_forward(&self, input: &[f32], s: &mut Scratch, result: &mut [f32]) {
        let (g, n) = (self.group, self.config.points);
        let rows = g * n;
        let outs = self.config.outputs();
        // Canonical frame.
        s.rot.clear();
        s.x.clear();
        match &self.qstn {
            Some(q) => {
                let read = self.config.stn_reads();
                let mut quat = if read < n {
                    stn_rows(input, g, n, read, &mut s.picks);
                    let mut rows = std::mem::take(&mut s.stn_input);
                    rows.clear();
                    for &r in &s.picks {
                        rows.extend_from_slice(&input[r * 3..r * 3 + 3]);
                    }
                    let quat = self.stn(q, &rows, read, 3, s);
                    s.stn_input = rows;
                    quat
                } else {
                    self.stn(q, input, n, 3, s)
                };
                for p in 0..g {
                    quat[p * 4] += 1.0;
                    let r = rotation(&quat[p * 4..p * 4 + 4]);
                    s.rot.extend_from_slice(&r);
                    for row in input[p * n * 3..(p + 1) * n * 3].chunks_exact(3) {
                        for j in 0..3 {
                            s.x.push(row[0] * r[j] + row[1] * r[3 + j] + row[2] * r[6 + j]);
                        }
                    }
                }
            }
            None => {
                s.x.extend_from_slice(input);
                for _ in 0..g {
                    s.rot.extend_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
                }
            }
        }
        // Local features (and the feature transform).
        let mut a = std::mem::take(&mut s.a);
        let mut b = std::mem::take(&mut s.b);
        let mut tmp = std::mem::take(&mut s.tmp);
        let x = std::mem::take(&mut s.x);
        run_blocks(&self.local, &x, rows, &mut a, &mut b, &mut tmp);
        s.x = x;
        let cl = self.local.last().map_or(3, |b| b.cout());
        let mut local = std::mem::take(&mut s.local);
        local.clear();
        local.extend_from_slice(&a[..rows * cl]);
        s.a = a;
        s.b = b;
        s.tmp = tmp;
        if let Some(f) = &self.fstn {
            let mut t = self.stn(f, &local, n, cl, s);
            let mut moved = vec![0f32; rows * cl];
            for p in 0..g {
                let m = &mut t[p * cl * cl..(p + 1) * cl * cl];
                for i in 0..cl {
                    m[i * cl + i] += 1.0;
                }
                let tm = Dense {
                    // (x·T) = x·(Tᵀ)ᵀ: store Tᵀ row-major as W [cout = cl, cin = cl].
                    w: (0..cl * cl).map(|k| m[(k % cl) * cl + k / cl]).collect(),
                    b: Vec::new(),
                    cin: cl,
                    cout: cl,
                };
                tm.matmul(
                    &local[p * n * cl..(p + 1) * n * cl],
                    cl,
                    n,
                    &mut moved[p * n * cl..(p + 1) * n * cl],
                    false,
                );
            }
            local = moved;
        }
        // Global features, pooled.
        let mut a = std::mem::take(&mut s.a);
        let mut b = std::mem::take(&mut s.b);
        let mut tmp = std::mem::take(&mut s.tmp);
        run_blocks(&self.global, &local, rows, &mut a, &mut b, &mut tmp);
        let cg = self.global.last().map_or(cl, |b| b.cout());
        let mut pooled = std::mem::take(&mut s.pooled);
        pool(&a, g, n, cg, self.config.pooling, &mut pooled);
        // Head.
        let head_rows = if self.config.head == Head::Dense { rows } else { g };
        match (&self.split, self.config.head) {
            (Some(sb), Head::Dense) => {
                let c = sb.l2.cout;
                let mut pp = std::mem::take(&mut s.per_patch);
                room(&mut pp, g * c);
                sb.l1_pooled.matmul(&pooled, cg, g, &mut pp, false);
                room(&mut tmp, rows * c);
                sb.l1_local.matmul(&local, cl, rows, &mut tmp, false);
                for p in 0..g {
                    let add = &pp[p * c..(p + 1) * c];
                    for row in tmp[p * n * c..(p + 1) * n * c].chunks_exact_mut(c) {
                        for ((v, a), b) in row.iter_mut().zip(add).zip(&sb.l1_pooled.b) {
                            *v = (*v + a + b).max(0.0);
                        }
                    }
                }
                room(&mut b, rows * c);
                let mut ps = std::mem::take(&mut s.per_patch_sc);
                match (&sb.sc_local, &sb.sc_pooled) {
                    (Some(l), Some(pq)) => {
                        l.matmul(&local, cl, rows, &mut b, false);
                        room(&mut ps, g * c);
                        pq.matmul(&pooled, cg, g, &mut ps, false);
                        for p in 0..g {
                            let add = &ps[p * c..(p + 1) * c];
                            for row in b[p * n * c..(p + 1) * n * c].chunks_exact_mut(c) {
                                row.iter_mut().zip(add).for_each(|(v, a)| *v += a);
                            }
                        }
                    }
                    _ => {
                        // Identity shortcut over the concatenated input.
                        for p in 0..g {
                            for r in 0..n {
                                let row = &mut b[(p * n + r) * c..(p * n + r + 1) * c];
                                row[..cl].copy_from_slice(&local[(p * n + r) * cl..(p * n + r + 1) * cl]);
                                row[cl..].copy_from_slice(&pooled[p * cg..(p + 1) * cg]);
                            }
                        }
                    }
                }
                sb.l2.matmul(&tmp, c, rows, &mut b, true);
                relu_bias(&mut b[..rows * c], &sb.bias);
                s.per_patch = pp;
                s.per_patch_sc = ps;
                std::mem::swap(&mut a, &mut b);
                run_blocks_in_place(&self.head, rows, &mut a, &mut b, &mut tmp);
            }
            (_, Head::Dense) => {
                let mut cat = Vec::with_capacity(rows * (cl + cg));
                for p in 0..g {
                    for r in 0..n {
                        cat.extend_from_slice(&local[(p * n + r) * cl..(p * n + r + 1) * cl]);
                        cat.extend_from_slice(&pooled[p * cg..(p + 1) * cg]);
                    }
                }
                run_blocks(&self.head, &cat, rows, &mut a, &mut b, &mut tmp);
            }
            (_, Head::Center) => {
                let pooled_copy = pooled.clone();
                run_blocks(&self.head, &pooled_copy, g, &mut a, &mut b, &mut tmp);
            }
        }
        let mut y = vec![0f32; head_rows * outs];
        self.out.matmul(&a, self.out.cin, head_rows, &mut y, false);
        let per_patch_rows = head_rows / g;
        for (i, row) in y.chunks_exact_mut(outs).enumerate() {
            for (v, bb) in row.iter_mut().zip(&self.out.b) {
                *v += bb;
            }
            match self.config.stage {
                Stage::Outliers => row.iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp())),
                Stage::Denoise => {
                    let r = &s.rot[(i / per_patch_rows) * 9..(i / per_patch_rows) * 9 + 9];
                    let d = [row[0], row[1], row[2]];
                    for j in 0..3 {
                        row[j] = d[0] * r[j * 3] + d[1] * r[j * 3 + 1] + d[2] * r[j * 3 + 2];
                    }
                }
            }
        }
        result.copy_from_slice(&y);
        s.a = a;
        s.b = b;
        s.tmp = tmp;
        s.local = local;
        s.pooled = pooled;
    }
}
