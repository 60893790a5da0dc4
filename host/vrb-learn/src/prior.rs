//! What proposes a contact and a trajectory from an image: the VRB model,
//! and the baselines of the paper's comparison (random; contact-only, the
//! form of the heatmap baselines HAP and Hotspots; trajectory-only).

use image::RgbImage;
use rand::Rng;
use serde::Serialize;
use vrb_model::predict::{Engine, PixelBox, predict};
use vrb_robot::act::ImageAffordance;
use vrb_robot::camera::Pixel;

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

/// Proposes an affordance for the crop `b` of `rgb` (image pixels).
/// `engine` is needed by every prior but `Random`; VRB's contacts are
/// sampled around the model's means with `sigma` x the crop side
/// ([`CONTACT_SIGMA`] in collection; 0 gives the means).
pub fn propose(
    kind: PriorKind,
    engine: Option<&Engine>,
    rgb: &RgbImage,
    b: PixelBox,
    sigma: f64,
    rng: &mut impl Rng,
) -> Result<ImageAffordance, String> {
    let side = b.w.min(b.h) as f64;
    let random_dir = |rng: &mut dyn rand::RngCore| {
        let a = rng.random::<f64>() * std::f64::consts::TAU;
        (a.cos(), a.sin())
    };
    let model = || -> Result<ImageAffordance, String> {
        let e = engine.ok_or_else(|| format!("the {} prior needs --model", kind.name()))?;
        let p = predict(e, rgb, Some(b)).map_err(|e| e.to_string())?;
        let px = |v: &[[f32; 2]]| -> Vec<Pixel> {
            v.iter()
                .map(|q| Pixel {
                    u: q[0] as f64,
                    v: q[1] as f64,
                })
                .collect()
        };
        Ok(ImageAffordance {
            contacts: px(&p.contacts),
            waypoints: px(&p.waypoints),
        })
    };
    Ok(match kind {
        PriorKind::Vrb => {
            let mut a = model()?;
            for c in &mut a.contacts {
                c.u += gaussian(rng) * sigma * side;
                c.v += gaussian(rng) * sigma * side;
            }
            a
        }
        PriorKind::Random => {
            let contacts: Vec<Pixel> = (0..5).map(|_| uniform_in(rng, b)).collect();
            let waypoints = line(mean(&contacts), random_dir(rng), RANDOM_TRAVEL * side);
            ImageAffordance {
                contacts,
                waypoints,
            }
        }
        PriorKind::ContactOnly => {
            let m = model()?;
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
            let m = model()?;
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
            let a = propose(PriorKind::Random, None, &img, b, CONTACT_SIGMA, &mut rng).unwrap();
            assert_eq!(a.contacts.len(), 5);
            assert_eq!(a.waypoints.len(), WAYPOINTS);
            for c in &a.contacts {
                assert!((10.0..60.0).contains(&c.u) && (5.0..55.0).contains(&c.v));
            }
            let (f, l) = (a.waypoints[0], a.waypoints[WAYPOINTS - 1]);
            let len = ((l.u - f.u).powi(2) + (l.v - f.v).powi(2)).sqrt();
            assert!((len - RANDOM_TRAVEL * 50.0).abs() < 1e-9);
        }
        let e = propose(PriorKind::Vrb, None, &img, b, CONTACT_SIGMA, &mut rng).unwrap_err();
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
}
