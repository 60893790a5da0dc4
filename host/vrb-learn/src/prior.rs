//! What proposes a contact and a trajectory from an image: the VRB model,
//! and the baselines of the paper's comparison (random; contact-only, the
//! form of the heatmap baselines HAP and Hotspots; trajectory-only).

use std::path::{Path, PathBuf};

use image::RgbImage;
use rand::Rng;
use serde::{Deserialize, Serialize};
use vrb_model::predict::{Engine, PixelBox, TrajectoryMode, predict};
use vrb_robot::act::ImageAffordance;
use vrb_robot::camera::{DepthImage, Pixel};

use crate::crop::{TRAINING_CROP_SPAN_M, pixels_per_metre};

/// Which prior.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
pub enum PriorKind {
    /// The model's contacts (sampled around its 5 means) and trajectory.
    Vrb,
    /// A uniform contact in the crop and a random direction.
    Random,
    /// The model's contacts with a random direction.
    ContactOnly,
    /// A uniform contact with the model's trajectory.
    TrajectoryOnly,
}

impl PriorKind {
    /// Every prior, in the table's order.
    pub const ALL: [PriorKind; 4] = [
        Self::Vrb,
        Self::Random,
        Self::ContactOnly,
        Self::TrajectoryOnly,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Vrb => "vrb",
            Self::Random => "random",
            Self::ContactOnly => "contact-only",
            Self::TrajectoryOnly => "trajectory-only",
        }
    }

    /// Whether it needs the model.
    pub fn needs_model(self) -> bool {
        self != Self::Random
    }
}

vrb_choice::named!(PriorKind, "prior", &PriorKind::ALL);

/// Spread of VRB's contact sampling around each mean, as a fraction of the crop side.
pub const CONTACT_SIGMA: f64 = 0.03;
/// Length of a random trajectory, as a fraction of the crop side.
pub const RANDOM_TRAVEL: f64 = 0.3;
/// Waypoints in a proposal (the model's count).
pub const WAYPOINTS: usize = 5;

/// The length the model's trajectories are set to, keeping their
/// direction: a fraction of a training crop's side, which spans
/// [`TRAINING_CROP_SPAN_M`] at the contact, so set in metres at the
/// object's depth. The L2 head regresses toward the labels' mean, whose
/// length shrinks where motions go several ways.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Travel(f64);

/// Why a [`Travel`] cannot be had.
#[derive(Debug, thiserror::Error)]
pub enum TravelError {
    /// The labels could not be read.
    #[error(transparent)]
    Labels(#[from] vrb_extract::ExtractError),
    /// No crop with waypoints.
    #[error("{}: no crop with waypoints to take a travel (trajectory length) from", .0.display())]
    Empty(PathBuf),
    /// Not a length a trajectory can have.
    #[error("travel {0}: must be a fraction in (0, 2] of a training crop's side")]
    Bad(f64),
    /// Not a quantile of the labels' travels.
    #[error("travel quantile {0}: must lie in (0, 1]")]
    Quantile(f64),
}

impl Travel {
    /// The longest accepted: twice a training crop's side.
    pub const MAX: f64 = 2.0;

    /// A fraction in (0, [`Travel::MAX`]].
    pub fn new(fraction: f64) -> Result<Self, TravelError> {
        if fraction.is_finite() && fraction > 0.0 && fraction <= Self::MAX {
            Ok(Self(fraction))
        } else {
            Err(TravelError::Bad(fraction))
        }
    }

    /// The travel at quantile `q` (0.5: the median) of the labels in `dir`
    /// (the human videos a model learned from, never the robot's scene).
    pub fn from_labels(dir: &Path, q: f64) -> Result<Self, TravelError> {
        if !(q > 0.0 && q <= 1.0) {
            return Err(TravelError::Quantile(q));
        }
        let labels = vrb_extract::labels::Labels::read(dir)?;
        let m = labels
            .travel_percentile(q)
            .ok_or_else(|| TravelError::Empty(dir.to_path_buf()))?;
        Self::new(m).map_err(|_| TravelError::Empty(dir.to_path_buf()))
    }

    /// The fraction of a training crop's side.
    pub fn fraction(self) -> f64 {
        self.0
    }

    /// [`Travel::pixels`] for crop `c` of a view with `depth` through
    /// focal length `fx`, the object's depth read over the crop's central half.
    pub fn pixels_in(self, c: PixelBox, depth: &DepthImage, fx: f64) -> f64 {
        let k = pixels_per_metre([c.x, c.y, c.w, c.h], depth, fx);
        self.pixels(k, c.w.min(c.h) as f64)
    }

    /// `predicted` for none, else the fraction (exact, for comparing).
    pub fn name(t: Option<Travel>) -> String {
        t.map_or_else(|| "predicted".into(), |t| t.0.to_string())
    }

    /// The length in image pixels: this fraction of
    /// [`TRAINING_CROP_SPAN_M`] at `px_per_m` (the object's depth), or of
    /// the crop's `side` where no depth is valid.
    pub fn pixels(self, px_per_m: Option<f64>, side: f64) -> f64 {
        match px_per_m {
            Some(k) if k.is_finite() && k > 0.0 => self.0 * TRAINING_CROP_SPAN_M * k,
            _ => self.0 * side,
        }
    }
}

/// Scales `w` about its first point so its last lies `len` pixels from
/// it; a motion of no length has no direction and stays.
pub fn set_length(w: &mut [Pixel], len: f64) {
    let (Some(f), Some(l)) = (w.first().copied(), w.last().copied()) else {
        return;
    };
    let now = ((l.u - f.u).powi(2) + (l.v - f.v).powi(2)).sqrt();
    if now < 1e-9 {
        return;
    }
    let k = len / now;
    for p in w.iter_mut() {
        p.u = f.u + (p.u - f.u) * k;
        p.v = f.v + (p.v - f.v) * k;
    }
}

/// A standard normal sample.
pub fn gaussian(rng: &mut impl Rng) -> f64 {
    // Box-Muller; u1 in (0, 1] keeps the log finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn uniform_in(rng: &mut impl Rng, b: PixelBox) -> Pixel {
    Pixel {
        u: b.x as f64 + rng.random::<f64>() * b.w as f64,
        v: b.y as f64 + rng.random::<f64>() * b.h as f64,
    }
}

fn line(from: Pixel, dir: (f64, f64), len: f64) -> Vec<Pixel> {
    (0..WAYPOINTS)
        .map(|k| {
            let t = len * k as f64 / (WAYPOINTS - 1) as f64;
            Pixel {
                u: from.u + dir.0 * t,
                v: from.v + dir.1 * t,
            }
        })
        .collect()
}

fn mean(p: &[Pixel]) -> Pixel {
    let n = p.len().max(1) as f64;
    Pixel {
        u: p.iter().map(|q| q.u).sum::<f64>() / n,
        v: p.iter().map(|q| q.v).sum::<f64>() / n,
    }
}

/// One of a network's trajectory hypotheses drawn by its probability (a
/// proposal, like the contacts around the means, is a sample of the
/// model's distribution); none when it predicts a single trajectory, so
/// such models draw nothing here.
pub fn sample_mode<'a>(
    modes: &'a [TrajectoryMode],
    rng: &mut dyn rand::RngCore,
) -> Option<&'a [[f32; 2]]> {
    if modes.len() < 2 {
        return None;
    }
    let total: f32 = modes.iter().map(|m| m.probability.max(0.0)).sum();
    let mut u = rng.random::<f32>() * total;
    for m in modes {
        u -= m.probability.max(0.0);
        if u < 0.0 {
            return Some(&m.waypoints);
        }
    }
    modes.last().map(|m| m.waypoints.as_slice())
}

/// Proposes an affordance for the crop `b` of `rgb` (image pixels).
/// `engine` is needed by every prior but `Random`; VRB's contacts are
/// sampled around the model's means with `sigma` x the crop side
/// ([`CONTACT_SIGMA`] in collection; 0 gives the means). With
/// `travel_px` ([`Travel::pixels`]) every prior's trajectory takes that
/// length (the random one's too, so the priors differ in where and which
/// way, not how far).
pub fn propose(
    kind: PriorKind,
    engine: Option<&Engine>,
    rgb: &RgbImage,
    b: PixelBox,
    sigma: f64,
    travel_px: Option<f64>,
    rng: &mut impl Rng,
) -> Result<ImageAffordance, String> {
    let side = b.w.min(b.h) as f64;
    let random_dir = |rng: &mut dyn rand::RngCore| {
        let a = rng.random::<f64>() * std::f64::consts::TAU;
        (a.cos(), a.sin())
    };
    let model = |rng: &mut dyn rand::RngCore| -> Result<ImageAffordance, String> {
        let e = engine.ok_or_else(|| format!("the {} prior needs --model", kind.name()))?;
        let p = predict(e, rgb, Some(b)).map_err(|e| e.to_string())?;
        let waypoints = sample_mode(&p.modes, rng).unwrap_or(&p.waypoints);
        let px = |v: &[[f32; 2]]| -> Vec<Pixel> {
            v.iter()
                .map(|q| Pixel {
                    u: q[0] as f64,
                    v: q[1] as f64,
                })
                .collect()
        };
        let mut waypoints = px(waypoints);
        if let Some(len) = travel_px {
            set_length(&mut waypoints, len);
        }
        Ok(ImageAffordance {
            contacts: px(&p.contacts),
            waypoints,
        })
    };
    Ok(match kind {
        PriorKind::Vrb => {
            let mut a = model(rng)?;
            for c in &mut a.contacts {
                c.u += gaussian(rng) * sigma * side;
                c.v += gaussian(rng) * sigma * side;
            }
            a
        }
        PriorKind::Random => {
            let contacts: Vec<Pixel> = (0..5).map(|_| uniform_in(rng, b)).collect();
            let len = travel_px.unwrap_or(RANDOM_TRAVEL * side);
            let waypoints = line(mean(&contacts), random_dir(rng), len);
            ImageAffordance {
                contacts,
                waypoints,
            }
        }
        PriorKind::ContactOnly => {
            let m = model(rng)?;
            let len = m
                .waypoints
                .last()
                .zip(m.waypoints.first())
                .map_or(RANDOM_TRAVEL * side, |(l, f)| {
                    ((l.u - f.u).powi(2) + (l.v - f.v).powi(2)).sqrt()
                });
            ImageAffordance {
                waypoints: line(mean(&m.contacts), random_dir(rng), len),
                contacts: m.contacts,
            }
        }
        PriorKind::TrajectoryOnly => {
            let m = model(rng)?;
            let contacts: Vec<Pixel> = (0..5).map(|_| uniform_in(rng, b)).collect();
            ImageAffordance {
                contacts,
                waypoints: m.waypoints,
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn names_round_trip_and_bad_ones_are_named() {
        for p in PriorKind::ALL {
            assert_eq!(p.name().parse::<PriorKind>().unwrap(), p);
        }
        assert!(
            "hap"
                .parse::<PriorKind>()
                .unwrap_err()
                .to_string()
                .contains("hap")
        );
    }

    #[test]
    fn the_random_prior_stays_in_the_crop_and_needs_no_model() {
        let img = RgbImage::new(100, 80);
        let b = PixelBox {
            x: 10,
            y: 5,
            w: 50,
            h: 50,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..50 {
            let a = propose(
                PriorKind::Random,
                None,
                &img,
                b,
                CONTACT_SIGMA,
                None,
                &mut rng,
            )
            .unwrap();
            assert_eq!(a.contacts.len(), 5);
            assert_eq!(a.waypoints.len(), WAYPOINTS);
            for c in &a.contacts {
                assert!((10.0..60.0).contains(&c.u) && (5.0..55.0).contains(&c.v));
            }
            let (f, l) = (a.waypoints[0], a.waypoints[WAYPOINTS - 1]);
            let len = ((l.u - f.u).powi(2) + (l.v - f.v).powi(2)).sqrt();
            assert!((len - RANDOM_TRAVEL * 50.0).abs() < 1e-9);
        }
        let e = propose(PriorKind::Vrb, None, &img, b, CONTACT_SIGMA, None, &mut rng).unwrap_err();
        assert!(e.contains("--model"));
    }

    #[test]
    fn gaussian_samples_have_unit_spread() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let v: Vec<f64> = (0..20_000).map(|_| gaussian(&mut rng)).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let s = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        assert!(m.abs() < 0.03 && (s - 1.0).abs() < 0.03, "{m} {s}");
    }

    #[test]
    fn hypotheses_are_drawn_by_their_probability_and_one_draws_nothing() {
        let mode = |p: f32, dx: f32| TrajectoryMode {
            probability: p,
            waypoints: vec![[0.0, 0.0], [dx, 0.0]],
        };
        let modes = [mode(0.7, 1.0), mode(0.2, 2.0), mode(0.1, 3.0)];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut n = [0usize; 3];
        for _ in 0..10_000 {
            let w = sample_mode(&modes, &mut rng).unwrap();
            n[w[1][0] as usize - 1] += 1;
        }
        for (got, p) in n.iter().zip([0.7, 0.2, 0.1]) {
            assert!((*got as f64 / 1e4 - p).abs() < 0.02, "{n:?}");
        }
        // A single trajectory draws no number: earlier models' streams stay.
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let b = a.clone();
        assert!(sample_mode(&modes[..1], &mut a).is_none());
        assert_eq!(a, b);
    }

    fn length(w: &[Pixel]) -> f64 {
        let (f, l) = (w[0], w[w.len() - 1]);
        ((l.u - f.u).powi(2) + (l.v - f.v).powi(2)).sqrt()
    }

    #[test]
    fn a_set_length_keeps_the_start_and_direction() {
        let mut w = line(Pixel { u: 10.0, v: 20.0 }, (0.6, 0.8), 5.0);
        set_length(&mut w, 20.0);
        assert_eq!((w[0].u, w[0].v), (10.0, 20.0));
        assert!((length(&w) - 20.0).abs() < 1e-9, "{}", length(&w));
        let (du, dv) = (w[WAYPOINTS - 1].u - 10.0, w[WAYPOINTS - 1].v - 20.0);
        assert!((du / 20.0 - 0.6).abs() < 1e-9 && (dv / 20.0 - 0.8).abs() < 1e-9);
        // The middle waypoints scale with it (a straight line stays evenly spaced).
        assert!((w[2].u - 10.0 - du / 2.0).abs() < 1e-9);
        let mut still = vec![Pixel { u: 3.0, v: 4.0 }; WAYPOINTS];
        set_length(&mut still, 20.0);
        assert!(still.iter().all(|p| (p.u, p.v) == (3.0, 4.0)));
    }

    #[test]
    fn a_travel_is_metres_at_the_objects_depth_or_else_the_crop_side() {
        let t = Travel::new(0.2).unwrap();
        // 0.2 of the training crop's span, at 300 px per metre.
        let want = 0.2 * TRAINING_CROP_SPAN_M * 300.0;
        assert!((t.pixels(Some(300.0), 80.0) - want).abs() < 1e-9);
        for no_depth in [None, Some(0.0), Some(f64::NAN)] {
            assert_eq!(t.pixels(no_depth, 80.0), 0.2 * 80.0);
        }
    }

    #[test]
    fn travels_outside_the_crop_range_and_missing_labels_are_refused_by_name() {
        for bad in [0.0, -0.1, 2.5, f64::NAN, f64::INFINITY] {
            let e = Travel::new(bad).unwrap_err().to_string();
            assert!(e.contains("(0, 2]"), "{e}");
        }
        let dir = tempfile::tempdir().unwrap();
        let e = Travel::from_labels(dir.path(), 0.5)
            .unwrap_err()
            .to_string();
        assert!(e.contains("labels.jsonl"), "{e}");
        std::fs::write(dir.path().join("labels.jsonl"), "").unwrap();
        let e = Travel::from_labels(dir.path(), 0.5)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no crop with waypoints"), "{e}");
        for bad in [0.0, -0.5, 1.5, f64::NAN] {
            let e = Travel::from_labels(dir.path(), bad)
                .unwrap_err()
                .to_string();
            assert!(e.contains("quantile") && e.contains("(0, 1]"), "{e}");
        }
    }

    #[test]
    fn the_committed_models_labels_give_its_documented_travel() {
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
        let dir = root.join("fixtures/models/tiny");
        let t = Travel::from_labels(&dir, 0.5).unwrap().fraction();
        assert!((t - 0.2245).abs() < 5e-5, "{t}");
        let upper = Travel::from_labels(&dir, 0.75).unwrap().fraction();
        assert!((upper - 0.363).abs() < 5e-4, "{upper}");
    }

    #[test]
    fn every_priors_trajectory_takes_the_travel() {
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
        let engine = Engine::open(&root.join("fixtures/models/tiny/model.vrbq")).unwrap();
        let img = RgbImage::from_fn(200, 160, |x, y| image::Rgb([x as u8, y as u8, 90]));
        let b = PixelBox {
            x: 20,
            y: 10,
            w: 120,
            h: 120,
        };
        let t = Travel::new(0.2).unwrap();
        for kind in PriorKind::ALL {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let a = propose(
                kind,
                Some(&engine),
                &img,
                b,
                CONTACT_SIGMA,
                Some(t.pixels(None, 120.0)),
                &mut rng,
            )
            .unwrap();
            assert!(
                (length(&a.waypoints) - 0.2 * 120.0).abs() < 1e-3,
                "{kind:?}"
            );
        }
    }
}
