//! Skin segmentation inside a hand box (the hoi-forecast recipe): the union
//! of HSV [0,40,0]-[25,255,255] and YCrCb [0,138,67]-[255,173,133] in
//! OpenCV's 8-bit conventions, a 3x3 opening then closing, the largest
//! 8-connected region, and its boundary.

use image::{GrayImage, Luma, RgbImage};
use imageproc::distance_transform::Norm;
use imageproc::region_labelling::{Connectivity, connected_components};

/// OpenCV 8-bit HSV: H in 0..180 (degrees / 2), S and V in 0..=255.
pub fn hsv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (r as f32, g as f32, b as f32);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let s = if max > 0.0 { 255.0 * d / max } else { 0.0 };
    let h = if d <= 0.0 {
        0.0
    } else if max == r {
        60.0 * (g - b) / d
    } else if max == g {
        120.0 + 60.0 * (b - r) / d
    } else {
        240.0 + 60.0 * (r - g) / d
    };
    let h = if h < 0.0 { h + 360.0 } else { h };
    (
        (h / 2.0).round().min(179.0) as u8,
        s.round() as u8,
        max as u8,
    )
}

/// OpenCV 8-bit YCrCb.
pub fn ycrcb(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (r as f32, g as f32, b as f32);
    let y = 0.299 * r + 0.587 * g + 0.114 * b;
    let cr = (r - y) * 0.713 + 128.0;
    let cb = (b - y) * 0.564 + 128.0;
    let c = |v: f32| v.round().clamp(0.0, 255.0) as u8;
    (c(y), c(cr), c(cb))
}

/// Whether a pixel is skin by either colour-space rule.
pub fn is_skin(r: u8, g: u8, b: u8) -> bool {
    let (h, s, _) = hsv(r, g, b);
    let (_, cr, cb) = ycrcb(r, g, b);
    (h <= 25 && s >= 40) || ((138..=173).contains(&cr) && (67..=133).contains(&cb))
}

/// The skin region inside a pixel box of the image: the largest region's
/// boundary pixels in image coordinates (pixel centres), and its area.
pub fn hand_boundary(img: &RgbImage, bx: [f64; 4]) -> (Vec<[f64; 2]>, usize) {
    let (w, h) = img.dimensions();
    let x0 = bx[0].floor().clamp(0.0, w as f64) as u32;
    let y0 = bx[1].floor().clamp(0.0, h as f64) as u32;
    let x1 = bx[2].ceil().clamp(0.0, w as f64) as u32;
    let y1 = bx[3].ceil().clamp(0.0, h as f64) as u32;
    if x1 <= x0 + 2 || y1 <= y0 + 2 {
        return (Vec::new(), 0);
    }
    let (cw, ch) = (x1 - x0, y1 - y0);
    let mut mask = GrayImage::new(cw, ch);
    for y in 0..ch {
        for x in 0..cw {
            let p = img.get_pixel(x0 + x, y0 + y).0;
            if is_skin(p[0], p[1], p[2]) {
                mask.put_pixel(x, y, Luma([255]));
            }
        }
    }
    let mask = imageproc::morphology::open(&mask, Norm::LInf, 1);
    let mask = imageproc::morphology::close(&mask, Norm::LInf, 1);
    let labels = connected_components(&mask, Connectivity::Eight, Luma([0u8]));
    let mut area = std::collections::HashMap::<u32, usize>::new();
    for p in labels.pixels() {
        if p.0[0] != 0 {
            *area.entry(p.0[0]).or_default() += 1;
        }
    }
    let Some((&best, &n)) = area
        .iter()
        .max_by_key(|(l, n)| (**n, std::cmp::Reverse(**l)))
    else {
        return (Vec::new(), 0);
    };
    let at = |x: i64, y: i64| {
        x >= 0
            && y >= 0
            && x < cw as i64
            && y < ch as i64
            && labels.get_pixel(x as u32, y as u32).0[0] == best
    };
    let mut pts = Vec::new();
    for y in 0..ch as i64 {
        for x in 0..cw as i64 {
            if at(x, y) && !(at(x - 1, y) && at(x + 1, y) && at(x, y - 1) && at(x, y + 1)) {
                pts.push([(x0 as i64 + x) as f64 + 0.5, (y0 as i64 + y) as f64 + 0.5]);
            }
        }
    }
    (pts, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_conversions_match_opencv() {
        // cv2.cvtColor of single pixels (RGB order here).
        assert_eq!(hsv(255, 0, 0), (0, 255, 255));
        assert_eq!(hsv(0, 255, 0), (60, 255, 255));
        assert_eq!(hsv(0, 0, 255), (120, 255, 255));
        assert_eq!(hsv(128, 128, 128), (0, 0, 128));
        assert_eq!(ycrcb(255, 255, 255), (255, 128, 128));
        assert_eq!(ycrcb(0, 0, 0), (0, 128, 128));
        assert_eq!(ycrcb(255, 0, 0), (76, 255, 85));
    }

    #[test]
    fn skin_tones_are_skin_and_kitchen_greys_and_blues_are_not() {
        for (r, g, b) in [
            (224, 172, 140),
            (198, 134, 66),
            (141, 85, 36),
            (255, 205, 180),
        ] {
            assert!(is_skin(r, g, b), "({r}, {g}, {b})");
        }
        for (r, g, b) in [
            (128, 128, 128),
            (40, 60, 200),
            (20, 20, 20),
            (90, 160, 90),
            (240, 240, 245),
        ] {
            assert!(!is_skin(r, g, b), "({r}, {g}, {b})");
        }
    }

    #[test]
    fn the_largest_skin_region_and_its_boundary() {
        let mut img = RgbImage::from_pixel(60, 40, image::Rgb([100, 110, 130]));
        for y in 10..30 {
            for x in 10..40 {
                img.put_pixel(x, y, image::Rgb([220, 160, 130]));
            }
        }
        // A small speck elsewhere: removed by the opening / not the largest.
        img.put_pixel(50, 5, image::Rgb([220, 160, 130]));
        let (pts, area) = hand_boundary(&img, [0.0, 0.0, 60.0, 40.0]);
        assert_eq!(area, 30 * 20);
        // The boundary of a 30 x 20 rectangle: 2 * (30 + 20) - 4 pixels.
        assert_eq!(pts.len(), 96);
        assert!(
            pts.iter()
                .all(|p| p[0] >= 10.0 && p[0] < 40.0 && p[1] >= 10.0 && p[1] < 30.0)
        );
    }
}
