//! Savitzky-Golay smoothing: a least-squares polynomial fit over a sliding
//! window, evaluated at its centre; near the ends the fit of the first
//! (last) full window is evaluated at each position (scipy's `mode="interp"`).

use nalgebra::{DMatrix, DVector};

/// The window the contact series is smoothed with.
pub const WINDOW: usize = 7;
/// The polynomial order (2: for a centred window the same filter as order 3).
pub const ORDER: usize = 2;

/// Least-squares weights that evaluate the window's fitted polynomial at
/// offset `at` from its centre (0 = the centre). `None` for an even or too
/// small window, or an order not below the window.
pub fn weights(window: usize, order: usize, at: isize) -> Option<Vec<f64>> {
    if window.is_multiple_of(2) || order >= window {
        return None;
    }
    let half = (window / 2) as isize;
    // Vandermonde A (window x order+1); weights = e_at^T (A^T A)^-1 A^T.
    let a = DMatrix::from_fn(window, order + 1, |i, j| {
        ((i as isize - half) as f64).powi(j as i32)
    });
    let ata = a.transpose() * &a;
    let inv = ata.try_inverse()?;
    let at_row = DVector::from_fn(order + 1, |j, _| (at as f64).powi(j as i32));
    let w = (at_row.transpose() * inv * a.transpose()).transpose();
    Some(w.iter().copied().collect())
}

/// Smooths a series; shorter than the window, it is returned unchanged.
pub fn smooth(x: &[f64], window: usize, order: usize) -> Vec<f64> {
    let n = x.len();
    let half = window / 2;
    let Some(centre) = weights(window, order, 0) else {
        return x.to_vec();
    };
    if n < window {
        return x.to_vec();
    }
    let dot = |w: &[f64], start: usize| {
        w.iter()
            .zip(&x[start..start + window])
            .map(|(a, b)| a * b)
            .sum::<f64>()
    };
    let mut y = vec![0.0; n];
    for (i, v) in y.iter_mut().enumerate().take(n - half).skip(half) {
        *v = dot(&centre, i - half);
    }
    for i in 0..half {
        let at = i as isize - half as isize;
        if let Some(w) = weights(window, order, at) {
            y[i] = dot(&w, 0);
        }
        if let Some(w) = weights(window, order, -at) {
            y[n - 1 - i] = dot(&w, n - window);
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_classic_7_point_quadratic_weights() {
        // Savitzky & Golay (1964), table I: (-2, 3, 6, 7, 6, 3, -2) / 21.
        let w = weights(7, 2, 0).unwrap();
        for (a, b) in w.iter().zip([-2.0, 3.0, 6.0, 7.0, 6.0, 3.0, -2.0]) {
            assert!((a - b / 21.0).abs() < 1e-12, "{w:?}");
        }
        // 5-point quadratic: (-3, 12, 17, 12, -3) / 35; cubic equals quadratic at the centre.
        let w5 = weights(5, 2, 0).unwrap();
        for (a, b) in w5.iter().zip([-3.0, 12.0, 17.0, 12.0, -3.0]) {
            assert!((a - b / 35.0).abs() < 1e-12);
        }
        let w73 = weights(7, 3, 0).unwrap();
        assert!(w73.iter().zip(&w).all(|(a, b)| (a - b).abs() < 1e-12));
        assert!(weights(6, 2, 0).is_none() && weights(3, 3, 0).is_none());
    }

    #[test]
    fn polynomials_up_to_the_order_pass_unchanged_even_at_the_ends() {
        let x: Vec<f64> = (0..20)
            .map(|i| 0.5 * (i as f64).powi(2) - 3.0 * i as f64 + 1.0)
            .collect();
        let y = smooth(&x, 7, 2);
        for (a, b) in x.iter().zip(&y) {
            assert!((a - b).abs() < 1e-9);
        }
    }

    #[test]
    fn a_one_frame_dropout_in_contact_stays_below_the_threshold() {
        // Why a single missed frame breaks a contact run: 1 - 7/21 < 0.75.
        let mut x = vec![1.0; 15];
        x[7] = 0.0;
        let y = smooth(&x, WINDOW, ORDER);
        assert!((y[7] - (1.0 - 7.0 / 21.0)).abs() < 1e-12);
    }
}
