//! Scene variation by seed: object placements, colours and texture scales,
//! lighting, fixed-camera poses. A variation is plain data drawn from a seed,
//! then applied to a fresh copy of the model.
//!
//! The held-out evaluation scene is drawn from its own stream (a different
//! domain tag), so no training seed can produce it; generators of training
//! data take a [`TrainSeed`], which cannot name it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The bodies whose placement varies (the kettle varies through its free joint).
pub const MOVABLE_BODIES: [&str; 3] = ["microwave", "slidecabinet", "hingecabinet"];

/// The cameras whose pose varies (the egocentric camera moves on its own).
pub const VARIED_CAMERAS: [&str; 3] = ["left_cap", "right_cap", "front"];

/// A seed for training scenes; never the held-out scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct TrainSeed(pub u64);

/// Which scene: the shipped default, a training variation, or the held-out one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SceneId {
    /// The kitchen exactly as shipped.
    Default,
    /// A training variation.
    Train(TrainSeed),
    /// The evaluation variation no training generator uses.
    HeldOut,
}

/// A scene name [`SceneId::parse`] does not know.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("scene `{0}`: expected `default`, `heldout` or a seed number")]
pub struct UnknownScene(pub String);

impl std::str::FromStr for SceneId {
    type Err = UnknownScene;
    fn from_str(s: &str) -> Result<Self, UnknownScene> {
        SceneId::parse(s)
    }
}

impl SceneId {
    /// `default`, `heldout`, or a number (a training seed).
    pub fn parse(s: &str) -> Result<Self, UnknownScene> {
        match s {
            "default" => Ok(SceneId::Default),
            "heldout" | "held-out" => Ok(SceneId::HeldOut),
            n => n
                .parse::<u64>()
                .map(|v| SceneId::Train(TrainSeed(v)))
                .map_err(|_| UnknownScene(s.to_string())),
        }
    }

    /// The name [`SceneId::parse`] reads back.
    pub fn name(&self) -> String {
        match self {
            SceneId::Default => "default".into(),
            SceneId::HeldOut => "heldout".into(),
            SceneId::Train(TrainSeed(s)) => s.to_string(),
        }
    }
}

/// What changes in one scene, in the units the model uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Variation {
    /// The scene this was drawn for.
    pub scene: SceneId,
    /// Offset (x, y) of each of [`MOVABLE_BODIES`], metres.
    pub body_shift: [[f64; 2]; 3],
    /// Offset (x, y) of the kettle's start position, metres.
    pub kettle_shift: [f64; 2],
    /// Per-material RGB multiplier (cycled over the materials).
    pub material_tint: Vec<[f32; 3]>,
    /// Per-material texture-repeat multiplier (cycled over the materials).
    pub texture_scale: Vec<f32>,
    /// Multiplier of every light's diffuse colour.
    pub light_gain: f32,
    /// Offset added to each light's direction (then normalised).
    pub light_dir_shift: [f64; 3],
    /// Ambient light of the headlight.
    pub ambient: f32,
    /// Offset of each of [`VARIED_CAMERAS`], metres.
    pub camera_shift: [[f64; 3]; 3],
    /// Small rotation (axis-angle vector, radians) of each of [`VARIED_CAMERAS`].
    pub camera_tilt: [[f64; 3]; 3],
}

fn sym(rng: &mut ChaCha8Rng, r: f64) -> f64 {
    rng.random_range(-r..=r)
}

/// The ranges a domain's scenes are drawn from. Training and held-out
/// scenes use disjoint families of light and material appearance
/// ([`Ranges::TRAIN`], [`Ranges::HELD_OUT`]); placements share their ranges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ranges {
    /// Grey level of the material tints.
    pub tint_gain: (f32, f32),
    /// Texture-repeat multiplier.
    pub texture_scale: (f32, f32),
    /// Multiplier of the lights' diffuse colour.
    pub light_gain: (f32, f32),
    /// Ambient light.
    pub ambient: (f32, f32),
}

impl Ranges {
    /// Training scenes (the human videos' kitchens): dimmer light, darker
    /// materials, finer textures.
    pub const TRAIN: Ranges = Ranges {
        tint_gain: (0.7, 0.95),
        texture_scale: (0.6, 1.05),
        light_gain: (0.6, 1.0),
        ambient: (0.05, 0.17),
    };
    /// The held-out evaluation scene: brighter light and materials, coarser textures.
    pub const HELD_OUT: Ranges = Ranges {
        tint_gain: (1.0, 1.2),
        texture_scale: (1.1, 1.6),
        light_gain: (1.05, 1.4),
        ambient: (0.2, 0.3),
    };

    /// Whether no range of `self` overlaps the same range of `other`.
    pub fn disjoint(&self, other: &Ranges) -> bool {
        let apart = |a: (f32, f32), b: (f32, f32)| a.1 < b.0 || b.1 < a.0;
        apart(self.tint_gain, other.tint_gain)
            && apart(self.texture_scale, other.texture_scale)
            && apart(self.light_gain, other.light_gain)
            && apart(self.ambient, other.ambient)
    }
}

fn draw(rng: &mut ChaCha8Rng, r: (f32, f32)) -> f32 {
    rng.random_range(r.0..r.1)
}

impl Variation {
    /// No change at all.
    pub fn none() -> Self {
        Self {
            scene: SceneId::Default,
            body_shift: [[0.0; 2]; 3],
            kettle_shift: [0.0; 2],
            material_tint: vec![[1.0; 3]],
            texture_scale: vec![1.0],
            light_gain: 1.0,
            light_dir_shift: [0.0; 3],
            ambient: 0.1,
            camera_shift: [[0.0; 3]; 3],
            camera_tilt: [[0.0; 3]; 3],
        }
    }

    /// The variation of a scene.
    pub fn of(scene: SceneId) -> Self {
        let (stream, ranges) = match scene {
            SceneId::Default => return Self::none(),
            // Domain tags keep the two streams apart for every seed.
            SceneId::Train(TrainSeed(s)) => ((0x7472_6169_6e00_0000u64, s), Ranges::TRAIN),
            SceneId::HeldOut => ((0x6865_6c64_6f75_7400u64, 0), Ranges::HELD_OUT),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(stream.0);
        rng.set_stream(stream.1);
        let mut v = Self::none();
        v.scene = scene;
        for s in &mut v.body_shift {
            *s = [sym(&mut rng, 0.03), sym(&mut rng, 0.02)];
        }
        v.kettle_shift = [sym(&mut rng, 0.05), sym(&mut rng, 0.04)];
        v.material_tint = (0..32)
            .map(|_| {
                let g = draw(&mut rng, ranges.tint_gain);
                [
                    g * rng.random_range(0.85f32..1.15),
                    g * rng.random_range(0.85f32..1.15),
                    g * rng.random_range(0.85f32..1.15),
                ]
            })
            .collect();
        v.texture_scale = (0..32)
            .map(|_| draw(&mut rng, ranges.texture_scale))
            .collect();
        v.light_gain = draw(&mut rng, ranges.light_gain);
        v.light_dir_shift = [sym(&mut rng, 0.3), sym(&mut rng, 0.3), sym(&mut rng, 0.15)];
        v.ambient = draw(&mut rng, ranges.ambient);
        for s in &mut v.camera_shift {
            *s = [
                sym(&mut rng, 0.03),
                sym(&mut rng, 0.03),
                sym(&mut rng, 0.03),
            ];
        }
        for t in &mut v.camera_tilt {
            let r = 3f64.to_radians();
            *t = [sym(&mut rng, r), sym(&mut rng, r), sym(&mut rng, r)];
        }
        v
    }
}

/// What changes between two trials of one scene: objects a few millimetres
/// apart, the light a little brighter or dimmer (a kitchen is never set up
/// twice the same).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Perturbation {
    /// Added to each movable body's (x, y), metres.
    pub body_shift: [[f64; 2]; 3],
    /// Added to the kettle's (x, y), metres.
    pub kettle_shift: [f64; 2],
    /// Multiplies the light gain.
    pub light_gain: f32,
}

impl Perturbation {
    /// Largest shift of an object, metres.
    pub const SHIFT_M: f64 = 0.004;
    /// Largest relative change of the light.
    pub const LIGHT: f32 = 0.05;

    /// The perturbation of trial `seed`.
    pub fn of(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7472_6961_6c00_0000);
        let mut shift = || [sym(&mut rng, Self::SHIFT_M), sym(&mut rng, Self::SHIFT_M)];
        let body_shift = [shift(), shift(), shift()];
        let kettle_shift = shift();
        Self {
            body_shift,
            kettle_shift,
            light_gain: 1.0 + rng.random_range(-Self::LIGHT..=Self::LIGHT),
        }
    }

    /// Adds itself to a scene's variation.
    pub fn apply(&self, v: &mut Variation) {
        for (b, s) in v.body_shift.iter_mut().zip(&self.body_shift) {
            b[0] += s[0];
            b[1] += s[1];
        }
        v.kettle_shift[0] += self.kettle_shift[0];
        v.kettle_shift[1] += self.kettle_shift[1];
        v.light_gain *= self.light_gain;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_always_gives_the_same_scene_and_seeds_differ() {
        let a = Variation::of(SceneId::Train(TrainSeed(7)));
        assert_eq!(a, Variation::of(SceneId::Train(TrainSeed(7))));
        assert_ne!(
            a.body_shift,
            Variation::of(SceneId::Train(TrainSeed(8))).body_shift
        );
    }

    #[test]
    fn no_training_seed_reproduces_the_held_out_scene() {
        let h = Variation::of(SceneId::HeldOut);
        for s in (0..2000).chain([u64::MAX, 0x6865_6c64_6f75_7400]) {
            let t = Variation::of(SceneId::Train(TrainSeed(s)));
            assert_ne!(t.body_shift, h.body_shift, "seed {s}");
        }
    }

    #[test]
    fn shifts_stay_within_their_ranges() {
        for s in 0..200 {
            let v = Variation::of(SceneId::Train(TrainSeed(s)));
            assert!(
                v.body_shift
                    .iter()
                    .all(|b| b[0].abs() <= 0.03 && b[1].abs() <= 0.02)
            );
            assert!(
                v.camera_tilt
                    .iter()
                    .flatten()
                    .all(|a| a.abs() <= 3f64.to_radians())
            );
            assert!((0.6..1.4).contains(&v.light_gain));
        }
    }

    #[test]
    fn held_out_appearance_ranges_are_disjoint_from_training_ones() {
        assert!(Ranges::TRAIN.disjoint(&Ranges::HELD_OUT));
        let h = Variation::of(SceneId::HeldOut);
        let within = |x: f32, r: (f32, f32)| x >= r.0 && x <= r.1;
        assert!(within(h.light_gain, Ranges::HELD_OUT.light_gain));
        assert!(within(h.ambient, Ranges::HELD_OUT.ambient));
        for s in 0..500 {
            let t = Variation::of(SceneId::Train(TrainSeed(s)));
            assert!(within(t.light_gain, Ranges::TRAIN.light_gain), "seed {s}");
            assert!(within(t.ambient, Ranges::TRAIN.ambient), "seed {s}");
            assert!(
                t.texture_scale
                    .iter()
                    .all(|&x| within(x, Ranges::TRAIN.texture_scale))
            );
            assert!(
                t.texture_scale
                    .iter()
                    .all(|&x| !within(x, Ranges::HELD_OUT.texture_scale))
            );
        }
    }

    #[test]
    fn trial_perturbations_are_small_and_differ_by_seed() {
        let (a, b) = (Perturbation::of(1), Perturbation::of(2));
        assert_ne!(a, b);
        assert_eq!(a, Perturbation::of(1));
        for p in [a, b] {
            assert!(
                p.body_shift
                    .iter()
                    .flatten()
                    .all(|x| x.abs() <= Perturbation::SHIFT_M)
            );
            assert!((p.light_gain - 1.0).abs() <= Perturbation::LIGHT);
        }
        let mut v = Variation::of(SceneId::HeldOut);
        let before = v.body_shift;
        a.apply(&mut v);
        assert!((v.body_shift[0][0] - before[0][0] - a.body_shift[0][0]).abs() < 1e-12);
    }

    #[test]
    fn scene_names_parse() {
        assert_eq!(SceneId::parse("heldout").unwrap(), SceneId::HeldOut);
        assert_eq!(SceneId::parse("12").unwrap(), SceneId::Train(TrainSeed(12)));
        assert!(
            SceneId::parse("x")
                .unwrap_err()
                .to_string()
                .contains("heldout")
        );
    }
}
