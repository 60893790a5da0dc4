//! Training examples from an extraction's labels: each crop with its five
//! contact points (crop fractions) and waypoint offsets from the first
//! (crop fractions), resized to the network's crop. A deterministic split
//! by segment keeps every crop of a segment on one side.

use std::path::Path;

use image::RgbImage;
use image::imageops::FilterType;
use rand::Rng;
use vrb_extract::Labels;

use crate::TrainError;

/// One example at the network's crop size.
#[derive(Clone, Debug)]
pub struct Example {
    /// RGB8, row-major, `crop x crop`.
    pub rgb: Vec<u8>,
    /// Contact points, crop fractions `[K][2]`.
    pub contacts: Vec<[f32; 2]>,
    /// Waypoint offsets from the first waypoint, crop fractions `[N][2]`.
    pub waypoints: Vec<[f32; 2]>,
    /// The segment it came from.
    pub segment: String,
}

/// Whether a segment is held out (about `fraction` of them; fixed hash).
pub fn held_out(segment: &str, fraction: f64) -> bool {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in segment.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    ((h >> 11) as f64 / (1u64 << 53) as f64) < fraction
}

/// Loads every crop of a labels folder, resized to `crop` pixels.
pub fn load(dir: &Path, crop: usize) -> Result<Vec<Example>, TrainError> {
    let labels = Labels::read(dir).map_err(|e| TrainError::Data(e.to_string()))?;
    let mut out = Vec::new();
    for s in &labels.samples {
        for c in &s.crops {
            let path = labels.crop_path(c);
            let img = image::open(&path)
                .map_err(|e| TrainError::Data(format!("{}: {e}", path.display())))?
                .to_rgb8();
            let side = img.width().min(img.height()) as f32;
            if side < 8.0 {
                return Err(TrainError::Data(format!(
                    "{}: {}x{} is too small",
                    path.display(),
                    img.width(),
                    img.height()
                )));
            }
            let img = image::imageops::resize(&img, crop as u32, crop as u32, FilterType::Triangle);
            let frac = |p: &[f64; 2]| [p[0] as f32 / side, p[1] as f32 / side];
            let w0 = c.waypoints.first().copied().unwrap_or([0.0, 0.0]);
            out.push(Example {
                rgb: img.into_raw(),
                contacts: c.contacts.iter().map(frac).collect(),
                waypoints: c
                    .waypoints
                    .iter()
                    .map(|w| frac(&[w[0] - w0[0], w[1] - w0[1]]))
                    .collect(),
                segment: s.segment_id.clone(),
            });
        }
    }
    if out.is_empty() {
        return Err(TrainError::Data(format!(
            "{}: no crops in labels.jsonl",
            dir.display()
        )));
    }
    Ok(out)
}

/// Training-time augmentation: a random sub-crop (85-100 % of the side,
/// resized back, labels moved and scaled with it) and colour jitter
/// (brightness, contrast, saturation within +-20 %). Never used at inference.
pub fn augment(e: &Example, crop: usize, rng: &mut impl Rng) -> Example {
    let img = RgbImage::from_raw(crop as u32, crop as u32, e.rgb.clone())
        .unwrap_or_else(|| RgbImage::new(crop as u32, crop as u32));
    let s = rng.random_range(0.85..=1.0f32);
    let side = ((crop as f32) * s).round().max(4.0) as u32;
    let max = crop as u32 - side;
    let (ox, oy) = (rng.random_range(0..=max), rng.random_range(0..=max));
    let sub = image::imageops::crop_imm(&img, ox, oy, side, side).to_image();
    let mut img = image::imageops::resize(&sub, crop as u32, crop as u32, FilterType::Triangle);
    let (b, c, sat) = (
        rng.random_range(0.8..1.2f32),
        rng.random_range(0.8..1.2f32),
        rng.random_range(0.8..1.2f32),
    );
    for p in img.pixels_mut() {
        let [r, g, bl] = p.0.map(|v| v as f32);
        let grey = 0.299 * r + 0.587 * g + 0.114 * bl;
        let f = |v: f32| (((grey + (v - grey) * sat) - 128.0) * c + 128.0) * b;
        p.0 = [f(r), f(g), f(bl)].map(|v| v.round().clamp(0.0, 255.0) as u8);
    }
    let k = crop as f32 / side as f32;
    let (fx, fy) = (ox as f32 / crop as f32, oy as f32 / crop as f32);
    Example {
        rgb: img.into_raw(),
        contacts: e
            .contacts
            .iter()
            .map(|p| [(p[0] - fx) * k, (p[1] - fy) * k])
            .collect(),
        waypoints: e.waypoints.iter().map(|p| [p[0] * k, p[1] * k]).collect(),
        segment: e.segment.clone(),
    }
}
