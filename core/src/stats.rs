//! Order statistics of benchmark samples, in place (sorting, no heap): the
//! one definition the firmware's and the host's benchmarks share.

use core::cmp::Ordering;

/// Values with a total order (floats by `total_cmp`: NaNs sort last).
pub trait Sample: Copy {
    /// The total order.
    fn order(&self, other: &Self) -> Ordering;
}

impl Sample for f64 {
    fn order(&self, other: &Self) -> Ordering {
        self.total_cmp(other)
    }
}

impl Sample for f32 {
    fn order(&self, other: &Self) -> Ordering {
        self.total_cmp(other)
    }
}

impl Sample for u32 {
    fn order(&self, other: &Self) -> Ordering {
        self.cmp(other)
    }
}

/// Nearest-rank percentile, `p` in `0..=1` (clamped): the sorted value at
/// `round((len - 1) p)`. Sorts `v`; `None` when it is empty.
pub fn percentile<T: Sample>(v: &mut [T], p: f64) -> Option<T> {
    if v.is_empty() {
        return None;
    }
    v.sort_unstable_by(T::order);
    let i = ((v.len() - 1) as f64 * p.clamp(0.0, 1.0) + 0.5) as usize;
    v.get(i.min(v.len() - 1)).copied()
}

/// The upper median: the sorted value at `len / 2`. Sorts `v`; `None` when
/// it is empty.
pub fn median<T: Sample>(v: &mut [T]) -> Option<T> {
    v.sort_unstable_by(T::order);
    v.get(v.len() / 2).copied()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn empty_samples_have_no_statistics() {
        assert_eq!(median::<f64>(&mut []), None);
        assert_eq!(percentile::<u32>(&mut [], 0.5), None);
    }

    #[test]
    fn known_values() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0, 4.0]), Some(3.0));
        assert_eq!(median(&mut [5u32, 1, 3]), Some(3));
        assert_eq!(
            percentile(&mut [0.0f32, 10.0, 20.0, 30.0, 40.0], 0.99),
            Some(40.0)
        );
        assert_eq!(
            percentile(&mut [0.0, 10.0, 20.0, 30.0, 40.0], 0.5),
            Some(20.0)
        );
        assert_eq!(percentile(&mut [2.0, f64::NAN, 1.0], 0.0), Some(1.0));
    }

    proptest! {
        #[test]
        fn percentiles_are_samples_in_order(v in proptest::collection::vec(-1e6f64..1e6, 1..60), p in 0.0f64..=1.0) {
            let mut a = v.clone();
            let x = percentile(&mut a, p).unwrap();
            prop_assert!(v.contains(&x));
            let below = v.iter().filter(|&&y| y < x).count();
            let at_most = v.iter().filter(|&&y| y <= x).count();
            let rank = ((v.len() - 1) as f64 * p).round() as usize;
            prop_assert!(below <= rank && rank < at_most);
        }
    }
}
