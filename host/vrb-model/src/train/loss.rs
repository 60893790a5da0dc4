//! The training loss: L2 between predicted and labelled contact points,
//! matched without regard to order (the GMM's means have none: the best of
//! the K! assignments), plus L2 on the waypoint offsets. With several
//! trajectory hypotheses the waypoint term is winner-takes-all (the closest
//! hypothesis takes the gradient, the others a small share so none is left
//! untrained), and the scores learn which one wins.

use burn::tensor::{Int, Tensor, TensorData};

/// All permutations of `0..k` (k <= 6: 720).
pub fn permutations(k: usize) -> Vec<Vec<usize>> {
    fn go(prefix: &mut Vec<usize>, left: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if left.is_empty() {
            out.push(prefix.clone());
            return;
        }
        for i in 0..left.len() {
            let x = left.remove(i);
            prefix.push(x);
            go(prefix, left, out);
            prefix.pop();
            left.insert(i, x);
        }
    }
    let mut out = Vec::new();
    go(&mut Vec::new(), &mut (0..k).collect(), &mut out);
    out
}

/// For each sample, the order of the targets that best matches the
/// predictions (`[b, k, 2]` values): `order[i][j]` = the target for prediction j.
pub fn best_assignment(pred: &[f32], target: &[f32], b: usize, k: usize) -> Vec<Vec<usize>> {
    let perms = permutations(k);
    (0..b)
        .map(|s| {
            let cost = |i: usize, j: usize| {
                let p = &pred[(s * k + i) * 2..(s * k + i) * 2 + 2];
                let t = &target[(s * k + j) * 2..(s * k + j) * 2 + 2];
                (p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)
            };
            perms
                .iter()
                .min_by(|a, c| {
                    let ca: f32 = a.iter().enumerate().map(|(i, j)| cost(i, *j)).sum();
                    let cc: f32 = c.iter().enumerate().map(|(i, j)| cost(i, *j)).sum();
                    ca.total_cmp(&cc)
                })
                .cloned()
                .unwrap_or_else(|| (0..k).collect())
        })
        .collect()
}

/// Share of the waypoint gradient the hypotheses that did not win get
/// between them (a relaxed winner-takes-all: with none, a hypothesis that
/// starts far from every label never moves).
pub const LOSER_SHARE: f32 = 0.05;
/// Default weight of the hypotheses' score cross-entropy against the L2
/// terms (about a tenth: the L2 terms are 0.05-0.4 in crop fractions squared).
pub const MODE_WEIGHT: f32 = 0.1;

/// The loss terms (means over the batch).
pub struct Losses {
    /// Matched contact L2 (crop fractions squared, summed over the K points).
    pub contact: Tensor<1>,
    /// Waypoint L2 (summed over the 2N coordinates; of the winning
    /// hypothesis, mostly, when there are several).
    pub waypoint: Tensor<1>,
    /// Cross-entropy of the hypotheses' scores against the winner, times
    /// the mode weight; none with one hypothesis.
    pub mode: Option<Tensor<1>>,
}

impl Losses {
    /// What the optimiser minimises: the sum of the terms.
    pub fn total(&self) -> Tensor<1> {
        let l = self.contact.clone() + self.waypoint.clone();
        match &self.mode {
            Some(m) => l + m.clone(),
            None => l,
        }
    }
}

fn host_values<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
}

/// Index of the smallest of each row of a `[b, m]` row-major slice.
pub fn row_argmin(v: &[f32], m: usize) -> Vec<usize> {
    v.chunks_exact(m.max(1))
        .map(|r| {
            r.iter()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map_or(0, |(i, _)| i)
        })
        .collect()
}

/// Winner-takes-all waypoint L2 over `[b, m 2N]` hypotheses and the score
/// cross-entropy against each sample's winner.
fn multi_mode(
    waypoints: Tensor<2>,
    logits: Tensor<2>,
    t_waypoints: Tensor<2>,
    mode_weight: f32,
) -> (Tensor<1>, Tensor<1>) {
    let [b, m] = logits.dims();
    let n2 = t_waypoints.dims()[1];
    let device = waypoints.device();
    let err = (waypoints.reshape([b, m, n2]) - t_waypoints.unsqueeze_dim::<3>(1))
        .powi_scalar(2)
        .sum_dim(2)
        .reshape([b, m]);
    let winner = row_argmin(&host_values(&err), m);
    let loser = if m > 1 {
        LOSER_SHARE / (m - 1) as f32
    } else {
        0.0
    };
    let weights: Vec<f32> = winner
        .iter()
        .flat_map(|&w| (0..m).map(move |j| if j == w { 1.0 - LOSER_SHARE } else { loser }))
        .collect();
    let weights = Tensor::<2>::from_data(TensorData::new(weights, [b, m]), &device);
    let waypoint = (err * weights).sum_dim(1).mean();
    let idx: Vec<i64> = winner.iter().map(|&w| w as i64).collect();
    let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [b, 1]), &device);
    let log_p = burn::tensor::activation::log_softmax(logits, 1);
    let mode = log_p.gather(1, idx).mean().neg().mul_scalar(mode_weight);
    (waypoint, mode)
}

/// [`losses`] of a forward pass against its batch's targets.
pub fn of_output(
    out: crate::net::NetOutput,
    t_contacts: Tensor<3>,
    t_waypoints: Tensor<2>,
    mode_weight: f32,
) -> Losses {
    losses(
        out.contacts,
        out.waypoints,
        out.mode_logits,
        t_contacts,
        t_waypoints,
        mode_weight,
    )
}

/// Contact targets `[b, k, 2]` reordered to the predictions, then the losses;
/// `mode_logits` (`[b, M]`) when `waypoints` holds M hypotheses, their
/// score term weighted by `mode_weight`.
pub fn losses(
    contacts: Tensor<3>,
    waypoints: Tensor<2>,
    mode_logits: Option<Tensor<2>>,
    t_contacts: Tensor<3>,
    t_waypoints: Tensor<2>,
    mode_weight: f32,
) -> Losses {
    let [b, k, _] = contacts.dims();
    let device = contacts.device();
    let pv = host_values(&contacts);
    let tv = host_values(&t_contacts);
    let order = best_assignment(&pv, &tv, b, k);
    // Gather the targets in the chosen order: index [b, k, 2].
    let idx: Vec<i64> = order
        .iter()
        .flat_map(|o| o.iter().flat_map(|j| [*j as i64, *j as i64]))
        .collect();
    let idx = Tensor::<3, Int>::from_data(TensorData::new(idx, [b, k, 2]), &device);
    let matched = t_contacts.gather(1, idx);
    let contact = (contacts - matched)
        .powi_scalar(2)
        .sum_dim(2)
        .sum_dim(1)
        .mean();
    let (waypoint, mode) = match mode_logits {
        Some(logits) => {
            let (w, m) = multi_mode(waypoints, logits, t_waypoints, mode_weight);
            (w, Some(m))
        }
        None => (
            (waypoints - t_waypoints).powi_scalar(2).sum_dim(1).mean(),
            None,
        ),
    };
    Losses {
        contact,
        waypoint,
        mode,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn permutations_are_all_distinct() {
        let p = permutations(5);
        assert_eq!(p.len(), 120);
        let set: std::collections::HashSet<_> = p.iter().collect();
        assert_eq!(set.len(), 120);
    }

    #[test]
    fn the_matching_loss_ignores_the_targets_order() {
        let d = Device::flex();
        let pred = Tensor::<3>::from_data(
            TensorData::new(
                (0..20).map(|i| i as f32 * 0.05).collect::<Vec<_>>(),
                [2, 5, 2],
            ),
            &d,
        );
        let t: Vec<f32> = (0..20)
            .map(|i| i as f32 * 0.05 + 0.01 * ((i * 7 % 5) as f32))
            .collect();
        let target = Tensor::<3>::from_data(TensorData::new(t.clone(), [2, 5, 2]), &d);
        // The same targets, points shuffled within each sample.
        let mut shuffled = t.clone();
        for s in 0..2 {
            for (dst, src) in [3usize, 0, 4, 1, 2].iter().enumerate() {
                for c in 0..2 {
                    shuffled[(s * 5 + dst) * 2 + c] = t[(s * 5 + src) * 2 + c];
                }
            }
        }
        let target2 = Tensor::<3>::from_data(TensorData::new(shuffled, [2, 5, 2]), &d);
        let w = Tensor::<2>::zeros([2, 10], &d);
        let a: f32 = losses(
            pred.clone(),
            w.clone(),
            None,
            target,
            w.clone(),
            MODE_WEIGHT,
        )
        .contact
        .into_scalar();
        let b: f32 = losses(pred, w.clone(), None, target2, w, MODE_WEIGHT)
            .contact
            .into_scalar();
        assert!((a - b).abs() < 1e-7, "{a} vs {b}");
        assert!(a > 0.0);
    }

    fn tensor2(v: Vec<f32>, shape: [usize; 2]) -> Tensor<2> {
        Tensor::<2>::from_data(TensorData::new(v, shape), &Device::flex())
    }

    #[test]
    fn winner_takes_all_charges_the_closest_hypothesis_and_scores_it() {
        // One sample, two hypotheses of one waypoint (dx, dy): the label
        // goes right; hypothesis 1 matches it, hypothesis 0 goes left.
        let label = tensor2(vec![0.2, 0.0], [1, 2]);
        let hyps = tensor2(vec![-0.2, 0.0, 0.2, 0.0], [1, 4]);
        let c = Tensor::<3>::zeros([1, 1, 2], &Device::flex());
        let even = tensor2(vec![0.0, 0.0], [1, 2]);
        let l = losses(
            c.clone(),
            hyps.clone(),
            Some(even),
            c.clone(),
            label.clone(),
            MODE_WEIGHT,
        );
        // Only the loser's share of its 0.16 error counts, not its average.
        let w: f32 = l.waypoint.into_scalar();
        assert!((w - LOSER_SHARE * 0.16).abs() < 1e-6, "{w}");
        let ce: f32 = l.mode.unwrap().into_scalar();
        assert!(
            (ce - MODE_WEIGHT * std::f32::consts::LN_2).abs() < 1e-5,
            "{ce}"
        );
        // Scoring the winner higher lowers the score term; the loser higher raises it.
        let right = losses(
            c.clone(),
            hyps.clone(),
            Some(tensor2(vec![0.0, 3.0], [1, 2])),
            c.clone(),
            label.clone(),
            MODE_WEIGHT,
        );
        let wrong = losses(
            c.clone(),
            hyps,
            Some(tensor2(vec![3.0, 0.0], [1, 2])),
            c,
            label,
            MODE_WEIGHT,
        );
        let (r, w): (f32, f32) = (
            right.mode.unwrap().into_scalar(),
            wrong.mode.unwrap().into_scalar(),
        );
        assert!(r < ce && ce < w, "{r} {ce} {w}");
    }

    #[test]
    fn one_hypothesis_keeps_the_plain_l2_and_no_score_term() {
        let c = Tensor::<3>::zeros([1, 1, 2], &Device::flex());
        let l = losses(
            c.clone(),
            tensor2(vec![-0.2, 0.0], [1, 2]),
            None,
            c,
            tensor2(vec![0.2, 0.0], [1, 2]),
            MODE_WEIGHT,
        );
        assert!(l.mode.is_none());
        let w: f32 = l.waypoint.into_scalar();
        assert!((w - 0.16).abs() < 1e-6, "{w}");
    }
}
