//! A deterministic test card for a model's input: gradients, a bright disc
//! and stripes, RGB8. The same bytes on the host and on the controller, so
//! the firmware's self-test and the host engine run the same crop.

/// Fills `out` (`side * side * 3` bytes, RGB8 row-major) with card `seed`;
/// false (and `out` untouched) when `out` is not that size.
pub fn test_card(side: usize, seed: u32, out: &mut [u8]) -> bool {
    if side.checked_mul(side).and_then(|n| n.checked_mul(3)) != Some(out.len()) {
        return false;
    }
    let c = side as f32;
    let (cx, cy) = (
        c * (0.3 + 0.4 * ((seed.wrapping_mul(7) % 10) as f32 / 10.0)),
        c * (0.3 + 0.4 * ((seed.wrapping_mul(3) % 10) as f32 / 10.0)),
    );
    let r2 = (c / 6.0) * (c / 6.0);
    for (i, px) in out.chunks_exact_mut(3).enumerate() {
        let (x, y) = (i % side, i / side);
        let (dx, dy) = (x as f32 - cx, y as f32 - cy);
        let disc = if dx * dx + dy * dy < r2 { 200.0 } else { 0.0 };
        let stripe = if (x / 6 + seed as usize).is_multiple_of(2) {
            40.0
        } else {
            0.0
        };
        px[0] = (x as f32 / c * 150.0 + disc * 0.5).min(255.0) as u8;
        px[1] = (y as f32 / c * 150.0 + stripe).min(255.0) as u8;
        px[2] = (disc + stripe).min(255.0) as u8;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_card_fills_its_size_only_and_depends_on_its_seed() {
        let mut a = [0u8; 12 * 12 * 3];
        let mut b = [0u8; 12 * 12 * 3];
        assert!(test_card(12, 1, &mut a));
        assert!(test_card(12, 2, &mut b));
        assert_ne!(a, b);
        assert!(!test_card(11, 1, &mut a));
        assert!(!test_card(usize::MAX, 1, &mut a));
    }
}
