//! The paper's losses (§5), in normalised patch units.

use candle_core::{Result, Tensor, D};

/// A distance no real target reaches (patch units are ≤ 1), added to masked-out targets before a minimum.
const FAR: f64 = 1e6;

/// Outlier loss L_o = |õ − o|, the mean absolute error between predicted probabilities and 0/1 labels (same shape).
pub fn outlier_l1(prediction: &Tensor, labels: &Tensor) -> Result<Tensor> {
    (prediction - labels)?.abs()?.mean_all()
}

/// Denoising loss L_a = α·min_j‖p̃ − c_j‖² + (1−α)·max_j‖p̃ − c_j‖² (α = 0.99 in the paper), where the c_j are
/// the clean points within the patch radius of the noisy centre.
///
/// `prediction`: `[B, 3]` (centre head: the displaced centre, i.e. the predicted displacement since patches are
/// centred) or `[B, N, 3]` (dense head: each point's displaced position in patch units). `targets`: `[B, M, 3]`,
/// `target_mask`: `[B, M]` (1 for a real clean point, 0 for padding, which never counts — unlike the reference
/// code). `point_mask` (dense head only): `[B, N]`, 1 for the patch's real points. Patches (or points) without any
/// clean target are left out of the mean.
pub fn nearest_farthest(
    prediction: &Tensor,
    targets: &Tensor,
    target_mask: &Tensor,
    point_mask: Option<&Tensor>,
    alpha: f64,
) -> Result<Tensor> {
    let dense = prediction.rank() == 3;
    // d2: [B, M] or [B, N, M]
    let (d2, tmask) = if dense {
        let diff = prediction.unsqueeze(2)?.broadcast_sub(&targets.unsqueeze(1)?)?;
        (diff.sqr()?.sum(D::Minus1)?, target_mask.unsqueeze(1)?)
    } else {
        let diff = prediction.unsqueeze(1)?.broadcast_sub(targets)?;
        (diff.sqr()?.sum(D::Minus1)?, target_mask.clone())
    };
    let far = ((tmask.ones_like()? - &tmask)? * FAR)?;
    let nearest = d2.broadcast_add(&far)?.min(D::Minus1)?;
    let farthest = d2.broadcast_mul(&tmask)?.max(D::Minus1)?;
    let per = ((nearest * alpha)? + (farthest * (1.0 - alpha))?)?;
    // Weight: the prediction has at least one target (and, dense, is a real point).
    let has_target = target_mask.max(D::Minus1)?; // [B]
    let weight = if dense {
        let w = has_target.unsqueeze(1)?.broadcast_as(per.shape())?.contiguous()?;
        match point_mask {
            Some(m) => (w * m)?,
            None => w,
        }
    } else {
        has_target
    };
    let per = per.mul(&weight)?;
    let total = weight.sum_all()?.to_scalar::<f32>()?.max(1.0);
    per.sum_all()? / total as f64
}

/// L_b = ‖p̃ − NN(p′, P)‖² (or L_c with the ground-truth correspondence as `target`): mean squared distance to a
/// precomputed target, over the rows `mask` keeps (`[B]` or `[B, N]`).
pub fn squared_distance(prediction: &Tensor, target: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
    let d2 = (prediction - target)?.sqr()?.sum(D::Minus1)?;
    match mask {
        Some(m) => {
            let total = m.sum_all()?.to_scalar::<f32>()?.max(1.0);
            d2.mul(m)?.sum_all()? / total as f64
        }
        None => d2.mean_all(),
    }
}

/// The Chamfer loss of a dense head: `mean_i min_j ‖p̃_i − t_j‖² + mean_j min_i ‖t_j − p̃_i‖²` over each patch's
/// real rows (`mask`, `[B, N]`), where `t_j` are the rows' L_b targets (`[B, N, 3]`: the clean point nearest each
/// noisy point). Unlike L_b it scores the predictions as a set: a network that cannot tell which noisy point lies on
/// a ridge and which in the valley beside it is rewarded for putting some on each rather than all on their mean,
/// and the second term scores the clean surface the predictions leave uncovered, which the metric counts.
pub fn chamfer(prediction: &Tensor, targets: &Tensor, mask: &Tensor) -> Result<Tensor> {
    // d2[b, i, j] = ‖p̃_i − t_j‖²
    let d2 = prediction
        .unsqueeze(2)?
        .broadcast_sub(&targets.unsqueeze(1)?)?
        .sqr()?
        .sum(D::Minus1)?;
    let far = ((mask.ones_like()? - mask)? * FAR)?; // [B, N]
    let to_target = d2.broadcast_add(&far.unsqueeze(1)?)?.min(D::Minus1)?; // [B, N]: each p̃_i's nearest t_j
    let to_prediction = d2.broadcast_add(&far.unsqueeze(2)?)?.min(1)?; // [B, N]: each t_j's nearest p̃_i
    let total = mask.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
    (to_target.mul(mask)?.sum_all()? + to_prediction.mul(mask)?.sum_all()?)? / total
}
