//! The training loss: L2 between predicted and labelled contact points,
//! matched without regard to order (the GMM's means have none: the best of
//! the K! assignments), plus L2 on the waypoint offsets.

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

/// The two loss terms (means over the batch of squared distances).
pub struct Losses {
    /// Matched contact L2 (crop fractions squared, summed over the K points).
    pub contact: Tensor<1>,
    /// Waypoint L2 (summed over the 2N coordinates).
    pub waypoint: Tensor<1>,
}

/// Contact targets `[b, k, 2]` reordered to the predictions, then the losses.
pub fn losses(
    contacts: Tensor<3>,
    waypoints: Tensor<2>,
    t_contacts: Tensor<3>,
    t_waypoints: Tensor<2>,
) -> Losses {
    let [b, k, _] = contacts.dims();
    let device = contacts.device();
    let pv = contacts
        .to_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default();
    let tv = t_contacts
        .to_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default();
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
    let waypoint = (waypoints - t_waypoints).powi_scalar(2).sum_dim(1).mean();
    Losses { contact, waypoint }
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
        let a: f32 = losses(pred.clone(), w.clone(), target, w.clone())
            .contact
            .into_scalar();
        let b: f32 = losses(pred, w.clone(), target2, w).contact.into_scalar();
        assert!((a - b).abs() < 1e-7, "{a} vs {b}");
        assert!(a > 0.0);
    }
}
