//! Rendered views to image files, written atomically: RGB as PNG (or JPEG by
//! extension), depth as 16-bit PNG in millimetres (0 = no depth, the
//! convention of most RGB-D tools), masks as 8-bit PNG (255 = robot).

use std::io::Cursor;
use std::path::Path;

use image::{ExtendedColorType, ImageFormat};

use crate::SimError;
use crate::render::Rendering;

fn encode(
    path: &Path,
    bytes: &[u8],
    w: u32,
    h: u32,
    ty: ExtendedColorType,
) -> Result<(), SimError> {
    let fmt = ImageFormat::from_path(path).unwrap_or(ImageFormat::Png);
    if !matches!(fmt, ImageFormat::Png | ImageFormat::Jpeg) {
        return Err(SimError::Input(format!(
            "{}: write .png or .jpg",
            path.display()
        )));
    }
    let mut buf = Cursor::new(Vec::new());
    image::write_buffer_with_format(&mut buf, bytes, w, h, ty, fmt)
        .map_err(|e| SimError::Input(format!("{}: encoding: {e}", path.display())))?;
    vrb_epic::write_atomic(path, buf.get_ref())?;
    Ok(())
}

/// The RGB image (PNG, or JPEG for `.jpg`).
pub fn save_rgb(path: &Path, f: &Rendering) -> Result<(), SimError> {
    encode(path, &f.rgb, f.width, f.height, ExtendedColorType::Rgb8)
}

/// Depth in millimetres as a 16-bit grey PNG; beyond 65.535 m or invalid: 0.
pub fn save_depth_mm(path: &Path, f: &Rendering) -> Result<(), SimError> {
    let d = f
        .depth
        .as_ref()
        .ok_or_else(|| SimError::Input("depth was not rendered".into()))?;
    let samples: Vec<u16> = d
        .iter()
        .map(|z| {
            let mm = (z * 1000.0).round();
            if mm.is_finite() && (1.0..=65535.0).contains(&mm) {
                mm as u16
            } else {
                0
            }
        })
        .collect();
    if ImageFormat::from_path(path).ok() != Some(ImageFormat::Png) {
        return Err(SimError::Input(format!(
            "{}: depth is written as 16-bit .png",
            path.display()
        )));
    }
    let img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(f.width, f.height, samples)
        .ok_or_else(|| SimError::Input("depth buffer size".into()))?;
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, ImageFormat::Png)
        .map_err(|e| SimError::Input(format!("{}: encoding: {e}", path.display())))?;
    vrb_epic::write_atomic(path, buf.get_ref())?;
    Ok(())
}

/// The robot mask, 255 where the robot is the visible surface.
pub fn save_mask(path: &Path, f: &Rendering) -> Result<(), SimError> {
    let m = f
        .robot_mask
        .as_ref()
        .ok_or_else(|| SimError::Input("the robot mask was not rendered".into()))?;
    let bytes: Vec<u8> = m.iter().map(|b| if *b { 255 } else { 0 }).collect();
    encode(path, &bytes, f.width, f.height, ExtendedColorType::L8)
}
