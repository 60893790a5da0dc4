//! Training examples from an extraction's labels: each crop with its five
//! contact points (crop fractions) and waypoint offsets from the first
//! (crop fractions), resized to the network's crop. A deterministic split
//! by segment keeps every crop of a segment on one side.

use std::path::Path;
use std::sync::Arc;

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
    /// The stored crop at its own resolution, for sub-crops that zoom in
    /// further than the network's crop could resolve (`None`: use `rgb`).
    pub source: Option<Arc<RgbImage>>,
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
            let small =
                image::imageops::resize(&img, crop as u32, crop as u32, FilterType::Triangle);
            let frac = |p: &[f64; 2]| [p[0] as f32 / side, p[1] as f32 / side];
            let w0 = c.waypoints.first().copied().unwrap_or([0.0, 0.0]);
            out.push(Example {
                rgb: small.into_raw(),
                contacts: c.contacts.iter().map(frac).collect(),
                waypoints: c
                    .waypoints
                    .iter()
                    .map(|w| frac(&[w[0] - w0[0], w[1] - w0[1]]))
                    .collect(),
                segment: s.segment_id.clone(),
                source: Some(Arc::new(img)),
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

/// How augmentation draws its square sub-crop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SubCrop {
    /// Side log-uniform from `zoom_min` to 1, origin kept so every contact
    /// stays inside with a margin, cut from the stored crop at its own
    /// resolution (the default from 2026-12-22 to 2026-12-24).
    KeepContacts,
    /// Side uniform in 85-100 %, origin uniform (contacts may leave the
    /// crop), cut from the network-sized crop: the recipe the committed
    /// `tiny` model was trained with, draw for draw (`zoom_min` unused).
    #[default]
    Uniform,
}

impl SubCrop {
    /// Every rule, for help texts.
    pub const ALL: [SubCrop; 2] = [SubCrop::Uniform, SubCrop::KeepContacts];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            SubCrop::KeepContacts => "keep-contacts",
            SubCrop::Uniform => "uniform",
        }
    }
}

vrb_choice::named!(SubCrop, "sub-crop rule", &SubCrop::ALL);

/// [`augment`] under `rule`.
pub fn augment_by(
    e: &Example,
    crop: usize,
    rule: SubCrop,
    zoom_min: f32,
    rng: &mut impl Rng,
) -> Example {
    match rule {
        SubCrop::KeepContacts => augment(e, crop, zoom_min, rng),
        SubCrop::Uniform => augment_uniform(e, crop, rng),
    }
}

/// [`SubCrop::Uniform`]'s augmentation: the sub-crop from the
/// network-sized crop, then the same colour jitter.
fn augment_uniform(e: &Example, crop: usize, rng: &mut impl Rng) -> Example {
    let img = RgbImage::from_raw(crop as u32, crop as u32, e.rgb.clone())
        .unwrap_or_else(|| RgbImage::new(crop as u32, crop as u32));
    let s = rng.random_range(0.85..=1.0f32);
    let side = ((crop as f32) * s).round().max(4.0) as u32;
    let max = crop as u32 - side;
    let (ox, oy) = (rng.random_range(0..=max), rng.random_range(0..=max));
    let sub = image::imageops::crop_imm(&img, ox, oy, side, side).to_image();
    let full = crop as f32;
    finish(
        e,
        sub,
        crop,
        (ox as f32 / full, oy as f32 / full, full / side as f32),
        rng,
    )
}

/// Resizes `sub` to the crop, jitters its colours and moves `e`'s labels
/// into it (`(fx, fy, k)`: its origin in crop fractions and its scale).
fn finish(
    e: &Example,
    sub: RgbImage,
    crop: usize,
    (fx, fy, k): (f32, f32, f32),
    rng: &mut impl Rng,
) -> Example {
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
    Example {
        rgb: img.into_raw(),
        contacts: e
            .contacts
            .iter()
            .map(|p| [(p[0] - fx) * k, (p[1] - fy) * k])
            .collect(),
        waypoints: e.waypoints.iter().map(|p| [p[0] * k, p[1] * k]).collect(),
        segment: e.segment.clone(),
        source: None,
    }
}

/// Training-time augmentation: a random square sub-crop (its side a
/// log-uniform fraction from `zoom_min` to 1 of the crop's, holding every
/// contact with a margin where it can; resized back, labels moved and scaled
/// with it) and colour jitter (brightness, contrast, saturation within
/// +-20 %). Never used at inference.
pub fn augment(e: &Example, crop: usize, zoom_min: f32, rng: &mut impl Rng) -> Example {
    let src = match &e.source {
        Some(img) => img.as_ref().clone(),
        None => RgbImage::from_raw(crop as u32, crop as u32, e.rgb.clone())
            .unwrap_or_else(|| RgbImage::new(crop as u32, crop as u32)),
    };
    let (s, fx, fy) = sub_crop(&e.contacts, zoom_min, rng);
    let full = src.width().min(src.height()) as f32;
    let side = (full * s).round().clamp(4.0, full) as u32;
    let (ox, oy) = (
        ((fx * full).round() as u32).min(src.width() - side),
        ((fy * full).round() as u32).min(src.height() - side),
    );
    let sub = image::imageops::crop_imm(&src, ox, oy, side, side).to_image();
    let origin = (ox as f32 / full, oy as f32 / full, full / side as f32);
    finish(e, sub, crop, origin, rng)
}

/// `e` seen in a mirror (left and right swapped): its image flipped,
/// contacts at `1 - u`, waypoint offsets with `-du`. Scenes and motions are
/// mirror-symmetric in the world at large, while a generator's (or a
/// dataset's) handedness need not be.
pub fn mirror(e: &Example, crop: usize) -> Example {
    let mut rgb = e.rgb.clone();
    for row in rgb.chunks_exact_mut(crop * 3) {
        let (mut a, mut b) = (0, crop.saturating_sub(1));
        while a < b {
            for k in 0..3 {
                row.swap(a * 3 + k, b * 3 + k);
            }
            (a, b) = (a + 1, b - 1);
        }
    }
    Example {
        rgb,
        contacts: e.contacts.iter().map(|p| [1.0 - p[0], p[1]]).collect(),
        waypoints: e.waypoints.iter().map(|p| [-p[0], p[1]]).collect(),
        segment: e.segment.clone(),
        source: None,
    }
}

/// Margin kept between a contact and a zoomed sub-crop's edge (crop fraction).
const ZOOM_MARGIN: f32 = 0.05;

/// A sub-crop `(side, x, y)` in crop fractions: the side log-uniform in
/// `zoom_min..=1` but never below what holds the contacts with their margin,
/// the origin uniform among those that hold them.
fn sub_crop(contacts: &[[f32; 2]], zoom_min: f32, rng: &mut impl Rng) -> (f32, f32, f32) {
    let zmin = zoom_min.clamp(0.05, 1.0);
    let mut s = (rng.random_range(zmin.ln()..=0.0f32)).exp();
    let axis = |k: usize| {
        let lo = contacts.iter().map(|c| c[k]).fold(f32::INFINITY, f32::min);
        let hi = contacts
            .iter()
            .map(|c| c[k])
            .fold(f32::NEG_INFINITY, f32::max);
        (lo.clamp(0.0, 1.0), hi.clamp(0.0, 1.0))
    };
    let (x, y) = (axis(0), axis(1));
    if contacts.is_empty() {
        return (
            s,
            rng.random_range(0.0..=1.0 - s),
            rng.random_range(0.0..=1.0 - s),
        );
    }
    let span = (x.1 - x.0).max(y.1 - y.0) + 2.0 * ZOOM_MARGIN;
    s = s.max(span.min(1.0));
    let mut origin = |(lo, hi): (f32, f32)| {
        let a = (hi + ZOOM_MARGIN - s).clamp(0.0, 1.0 - s);
        let b = (lo - ZOOM_MARGIN).clamp(0.0, 1.0 - s);
        if a < b {
            rng.random_range(a..=b)
        } else {
            a.min(b)
        }
    };
    let ox = origin(x);
    let oy = origin(y);
    (s, ox, oy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A 150 px source, dark, with a bright 5 px square at `c` (crop fractions).
    fn marked(c: [f32; 2]) -> Example {
        let mut img = RgbImage::new(150, 150);
        let (cx, cy) = ((c[0] * 150.0) as i64, (c[1] * 150.0) as i64);
        for y in (cy - 2).max(0)..=(cy + 2).min(149) {
            for x in (cx - 2).max(0)..=(cx + 2).min(149) {
                img.put_pixel(x as u32, y as u32, image::Rgb([255, 255, 255]));
            }
        }
        Example {
            rgb: vec![0; 96 * 96 * 3],
            contacts: vec![c; 5],
            waypoints: vec![[0.0, 0.0], [0.1, -0.05]],
            segment: "P01_01_0".into(),
            source: Some(Arc::new(img)),
        }
    }

    proptest! {
        #[test]
        fn a_zoomed_sub_crop_keeps_its_contact_on_the_marked_pixel(
            cx in 0.06f32..0.94, cy in 0.06f32..0.94, seed in 0u64..1000
        ) {
            let e = marked([cx, cy]);
            let a = augment(&e, 96, 0.3, &mut ChaCha8Rng::seed_from_u64(seed));
            let c = a.contacts[0];
            prop_assert!((0.0..=1.0).contains(&c[0]) && (0.0..=1.0).contains(&c[1]), "{c:?}");
            let (x, y) = ((c[0] * 96.0) as usize, (c[1] * 96.0) as usize);
            let px = &a.rgb[(y.min(95) * 96 + x.min(95)) * 3..][..3];
            // Colour jitter scales brightness by at most 20 %.
            prop_assert!(px.iter().all(|v| *v > 120), "{px:?} at {c:?}");
        }
    }

    proptest! {
        #[test]
        fn a_mirrored_example_keeps_its_contact_on_the_marked_pixel(
            cx in 0.06f32..0.94, cy in 0.06f32..0.94, seed in 0u64..1000
        ) {
            let e = augment(&marked([cx, cy]), 96, 0.3, &mut ChaCha8Rng::seed_from_u64(seed));
            let m = mirror(&e, 96);
            let c = m.contacts[0];
            prop_assert!((c[0] - (1.0 - e.contacts[0][0])).abs() < 1e-6 && c[1] == e.contacts[0][1]);
            let (x, y) = ((c[0] * 96.0) as usize, (c[1] * 96.0) as usize);
            let px = &m.rgb[(y.min(95) * 96 + x.min(95)) * 3..][..3];
            prop_assert!(px.iter().all(|v| *v > 120), "{px:?} at {c:?}");
            prop_assert_eq!(m.waypoints[1], [-e.waypoints[1][0], e.waypoints[1][1]]);
            // Twice is the identity.
            prop_assert_eq!(mirror(&m, 96).rgb, e.rgb);
        }
    }

    #[test]
    fn the_uniform_rule_zooms_at_most_to_85_percent_whatever_zoom_min_says() {
        let e = marked([0.5, 0.5]);
        let mut r = ChaCha8Rng::seed_from_u64(3);
        let scales: Vec<f32> = (0..200)
            .map(|_| augment_by(&e, 96, SubCrop::Uniform, 0.3, &mut r).waypoints[1][0] / 0.1)
            .collect();
        let widest = scales.iter().fold(0.0f32, |a, &b| a.max(b));
        assert!(widest <= 1.0 / 0.85 + 0.02 && widest > 1.1, "{widest}");
        // It cuts from the network-sized crop, not the stored one.
        let a = augment_by(&e, 96, SubCrop::Uniform, 0.3, &mut r);
        assert_eq!(a.rgb.len(), 96 * 96 * 3);
        assert_eq!("uniform".parse::<SubCrop>().unwrap(), SubCrop::Uniform);
        assert!("zoomed".parse::<SubCrop>().is_err());
    }

    #[test]
    fn zoom_min_sets_how_far_augmentation_zooms_in() {
        let e = marked([0.5, 0.5]);
        let widest = |zoom: f32| {
            let mut r = ChaCha8Rng::seed_from_u64(3);
            (0..200)
                .map(|_| augment(&e, 96, zoom, &mut r).waypoints[1][0] / 0.1)
                .fold(0.0f32, f32::max)
        };
        // The waypoint offsets scale with the zoom: 1/side at most.
        assert!(widest(0.85) <= 1.0 / 0.85 + 0.02, "{}", widest(0.85));
        assert!(widest(0.3) > 2.5, "{}", widest(0.3));
    }
}
