//! Drawing a prediction over its image: the contact heatmap (a Gaussian at
//! each contact point, coloured cold to hot and blended by strength), the
//! contact points, the trajectory as an arrow, and the cropped box.

use image::{Rgb, RgbImage};
use imageproc::drawing::{
    draw_filled_circle_mut, draw_hollow_circle_mut, draw_hollow_rect_mut, draw_line_segment_mut,
    draw_polygon_mut,
};
use imageproc::point::Point;
use imageproc::rect::Rect;

use crate::predict::Prediction;

/// Heatmap spread as a fraction of the box side (the labels' GMM spread is
/// a few percent of the crop).
pub const SIGMA_OF_BOX: f32 = 0.05;
/// Most opacity of the heatmap.
const MAX_ALPHA: f32 = 0.65;

/// Cold-to-hot colour for `t` in `0..1` (blue, cyan, yellow, red).
fn heat_colour(t: f32) -> [f32; 3] {
    let stops = [
        [0.0, 0.0, 255.0],
        [0.0, 255.0, 255.0],
        [255.0, 255.0, 0.0],
        [255.0, 0.0, 0.0],
    ];
    let x = t.clamp(0.0, 1.0) * 3.0;
    let i = (x.floor() as usize).min(2);
    let f = x - i as f32;
    let (a, b) = (stops[i], stops[i + 1]);
    [0, 1, 2].map(|c| a[c] + (b[c] - a[c]) * f)
}

/// Draws `p` over a copy of `image`.
pub fn draw(image: &RgbImage, p: &Prediction) -> RgbImage {
    let mut out = image.clone();
    let b = p.crop_box;
    let sigma = (SIGMA_OF_BOX * b.w.min(b.h) as f32).max(2.0);
    let reach = 3.0 * sigma;
    let (w, h) = out.dimensions();
    let mut heat = vec![0f32; (w * h) as usize];
    for c in &p.contacts {
        let x0 = (c[0] - reach).floor().max(0.0) as u32;
        let x1 = ((c[0] + reach).ceil().max(0.0) as u32).min(w);
        let y0 = (c[1] - reach).floor().max(0.0) as u32;
        let y1 = ((c[1] + reach).ceil().max(0.0) as u32).min(h);
        for y in y0..y1 {
            for x in x0..x1 {
                let d2 = (x as f32 + 0.5 - c[0]).powi(2) + (y as f32 + 0.5 - c[1]).powi(2);
                heat[(y * w + x) as usize] += (-d2 / (2.0 * sigma * sigma)).exp();
            }
        }
    }
    let peak = heat.iter().copied().fold(0.0, f32::max);
    if peak > 0.0 {
        for (px, v) in out.pixels_mut().zip(&heat) {
            let t = v / peak;
            if t < 0.02 {
                continue;
            }
            let col = heat_colour(t);
            let a = MAX_ALPHA * t.sqrt();
            px.0 = [0, 1, 2].map(|c| (px.0[c] as f32 * (1.0 - a) + col[c] * a).round() as u8);
        }
    }
    draw_hollow_rect_mut(
        &mut out,
        Rect::at(b.x as i32, b.y as i32).of_size(b.w.max(1), b.h.max(1)),
        Rgb([255, 220, 0]),
    );
    for c in &p.contacts {
        let at = (c[0].round() as i32, c[1].round() as i32);
        draw_filled_circle_mut(&mut out, at, 2, Rgb([255, 255, 255]));
        draw_hollow_circle_mut(&mut out, at, 3, Rgb([0, 0, 0]));
    }
    arrow(&mut out, &p.waypoints, Rgb([40, 255, 60]));
    out
}

/// A polyline through `pts`, three pixels wide, with a head at the end.
fn arrow(img: &mut RgbImage, pts: &[[f32; 2]], colour: Rgb<u8>) {
    if pts.len() < 2 {
        return;
    }
    for seg in pts.windows(2) {
        for (ox, oy) in [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            draw_line_segment_mut(
                img,
                (seg[0][0] + ox, seg[0][1] + oy),
                (seg[1][0] + ox, seg[1][1] + oy),
                colour,
            );
        }
    }
    // The head points along the last non-degenerate segment.
    let end = pts[pts.len() - 1];
    let Some(from) = pts[..pts.len() - 1]
        .iter()
        .rev()
        .find(|p| (p[0] - end[0]).hypot(p[1] - end[1]) > 1.0)
    else {
        return;
    };
    let (dx, dy) = (end[0] - from[0], end[1] - from[1]);
    let n = dx.hypot(dy);
    let (ux, uy) = (dx / n, dy / n);
    let len = 9.0;
    let base = [end[0] - ux * len, end[1] - uy * len];
    let tip = Point::new(
        (end[0] + ux * 2.0).round() as i32,
        (end[1] + uy * 2.0).round() as i32,
    );
    let l = Point::new(
        (base[0] - uy * len * 0.6).round() as i32,
        (base[1] + ux * len * 0.6).round() as i32,
    );
    let r = Point::new(
        (base[0] + uy * len * 0.6).round() as i32,
        (base[1] - ux * len * 0.6).round() as i32,
    );
    if tip != l && l != r && r != tip {
        draw_polygon_mut(img, &[tip, l, r], colour);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::PixelBox;

    #[test]
    fn heat_is_hot_at_the_contacts_and_absent_far_away() {
        let img = RgbImage::from_pixel(200, 120, Rgb([100, 100, 100]));
        let p = Prediction {
            contacts: vec![[60.0, 60.0]; 5],
            waypoints: vec![
                [60.0, 60.0],
                [80.0, 60.0],
                [100.0, 60.0],
                [120.0, 60.0],
                [140.0, 60.0],
            ],
            modes: Vec::new(),
            image_size: [200, 120],
            crop_box: PixelBox {
                x: 40,
                y: 0,
                w: 120,
                h: 120,
            },
            engine: "f32",
        };
        let out = draw(&img, &p);
        // Near the contact (beside the marker): red dominates.
        let near = out.get_pixel(60, 64).0;
        assert!(near[0] > 150 && near[2] < 100, "{near:?}");
        // Far from it and outside the box: untouched.
        assert_eq!(out.get_pixel(10, 110).0, [100, 100, 100]);
        // The arrow's shaft and head are drawn in green.
        assert_eq!(out.get_pixel(110, 60).0, [40, 255, 60]);
        assert_eq!(out.get_pixel(138, 60).0, [40, 255, 60]);
        // The box outline.
        assert_eq!(out.get_pixel(40, 100).0, [255, 220, 0]);
    }
}
