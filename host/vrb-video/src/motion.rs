//! A clip's plan, drawn from its seed, and the motion of the head and the
//! hand over time: the person looks around, turns to the part, reaches with
//! one hand (the other sometimes in view), grips, moves the part along its
//! joint, holds, and sometimes looks away again. Some clips have no contact
//! ([`Outcome`]): the hands stay idle, or the reach stops short and withdraws.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::hand::{SKIN_TONES, Side};

pub use vrb_epic::truth::Outcome;

/// Minimum-jerk profile on [0, 1].
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// The head's pose at `eye` looking at `look`, level (no roll); the camera
/// looks along the body's -z (MuJoCo's convention).
pub fn look_at(eye: &Point3<f64>, look: &Point3<f64>) -> Isometry3<f64> {
    let (x, y) = vrb_sim::assets::look_at_axes(eye.coords.into(), look.coords.into());
    let (x, y) = (Vector3::from(x), Vector3::from(y));
    let z = x.cross(&y);
    let base = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&base),
    )
}

/// Camera image post-processing drawn per clip: what a head-mounted
/// camera's pipeline does to a frame.
#[derive(Clone, Copy, Debug)]
pub struct Look {
    /// Exposure gain.
    pub exposure: f64,
    /// Tone curve exponent.
    pub gamma: f64,
    /// Gaussian blur sigma in pixels (0: none): focus and motion blur.
    pub blur: f32,
    /// Sensor noise, 8-bit levels (s.d.).
    pub noise: f64,
    /// JPEG quality.
    pub jpeg_quality: u8,
}

/// One clip's script: what the person does and when, how the camera develops.
#[derive(Clone, Debug)]
pub struct Script {
    /// Whether the hand reaches and moves the part, stays idle, or misses.
    pub outcome: Outcome,
    /// For a missed reach: how far short of the contact the hand stops (m).
    pub short_of: f64,
    /// The part moves the other way: it starts where its motion ends (a
    /// door open, a kettle put back), as EPIC's "close" follows "open".
    pub reversed: bool,
    /// The acting hand.
    pub side: Side,
    /// Whether the other hand rests in view, and when (seconds).
    pub other_hand: Option<(f64, f64)>,
    /// Seconds before the reach starts.
    pub t_idle: f64,
    /// Seconds of the reach.
    pub t_reach: f64,
    /// Seconds of moving the part.
    pub t_manip: f64,
    /// Seconds holding at the end.
    pub t_hold: f64,
    /// Where the person stands: distance in front of the part (m), lateral
    /// offset (m, toward the acting hand's side), eye height (m; when
    /// crouching, above the grip).
    pub stand: [f64; 3],
    /// Whether the person bends down to the part (else stands upright).
    pub crouch: bool,
    /// Where the gaze starts, relative to the part (m): looking around.
    pub look_away: [f64; 3],
    /// When the head turns to the part (seconds), at most `t_idle`.
    pub t_turn: f64,
    /// Where the gaze drifts while holding (relative to the part, m).
    pub look_after: [f64; 3],
    /// Head sway: per axis amplitude (m), frequency (Hz), phase.
    pub sway: [[f64; 3]; 3],
    /// Gaze wander: two axes of amplitude (m), frequency, phase.
    pub wander: [[f64; 3]; 2],
    /// Head roll amplitude (rad) and phase.
    pub roll: [f64; 2],
    /// Whether the hand starts in view.
    pub hand_in_view_at_start: bool,
    /// Skin colour (sRGB).
    pub skin: [u8; 3],
    /// Sleeve colour (sRGB).
    pub sleeve: [u8; 3],
    /// Per light, a gain on its colour.
    pub light_gain: f64,
    /// The camera's image pipeline.
    pub look: Look,
    /// The detector noise's seed.
    pub noise_seed: u64,
}

impl Script {
    /// The clip's length, seconds.
    pub fn duration(&self) -> f64 {
        self.t_idle + self.t_reach + self.t_manip + self.t_hold
    }
    /// When the fingers reach the part, seconds.
    pub fn t_contact(&self) -> f64 {
        self.t_idle + self.t_reach
    }
    /// The part's state for a fraction `s` of the motion done.
    pub fn phase(&self, s: f64) -> f64 {
        if self.reversed { 1.0 - s } else { s }
    }
}

fn sym(r: &mut ChaCha8Rng, a: f64) -> f64 {
    r.random_range(-a..=a)
}

fn wave(r: &mut ChaCha8Rng, amp: std::ops::Range<f64>, hz: std::ops::Range<f64>) -> [f64; 3] {
    let (a, f) = (r.random_range(amp), r.random_range(hz));
    [a, f, r.random_range(0.0..std::f64::consts::TAU)]
}

/// A skin tone between two neighbours of [`SKIN_TONES`].
fn skin_tone(r: &mut ChaCha8Rng) -> [u8; 3] {
    let i = r.random_range(0..SKIN_TONES.len() - 1);
    let f = r.random_range(0.0..1.0);
    let (a, b) = (SKIN_TONES[i], SKIN_TONES[i + 1]);
    [0, 1, 2].map(|k| (a[k] as f64 + (b[k] as f64 - a[k] as f64) * f).round() as u8)
}

/// The camera's look: exposure, tone curve, blur (35 % of clips), noise, JPEG.
fn look(r: &mut ChaCha8Rng) -> Look {
    Look {
        exposure: r.random_range(0.8..1.25),
        gamma: r.random_range(0.85..1.15),
        blur: if r.random_bool(0.35) {
            r.random_range(0.5..1.4)
        } else {
            0.0
        },
        noise: r.random_range(0.5..4.0),
        jpeg_quality: r.random_range(60..=95),
    }
}

/// Draws a script.
pub fn draw(r: &mut ChaCha8Rng) -> Script {
    let side = if r.random_bool(0.8) {
        Side::Right
    } else {
        Side::Left
    };
    let t_idle = r.random_range(0.5..1.1);
    let t_reach = r.random_range(0.8..1.2);
    let t_manip = r.random_range(0.9..1.4);
    let t_hold = r.random_range(0.2..0.5);
    let total = t_idle + t_reach + t_manip + t_hold;
    let other_hand = r.random_bool(0.25).then(|| {
        let a: f64 = r.random_range(0.0..total * 0.5);
        let len: f64 = r.random_range(0.5..total);
        (a, (a + len).min(total))
    });
    let look_away = if r.random_bool(0.5) {
        [sym(r, 0.8), sym(r, 0.2), sym(r, 0.4)]
    } else {
        [sym(r, 0.08), sym(r, 0.05), sym(r, 0.06)]
    };
    let look_after = if r.random_bool(0.3) {
        [sym(r, 0.6), 0.0, sym(r, 0.3)]
    } else {
        [0.0; 3]
    };
    // Amplitude, frequency (Hz) and phase of each sinusoid.
    let sway = [(); 3].map(|_| wave(r, 0.003..0.012, 0.2..0.9));
    let wander = [(); 2].map(|_| wave(r, 0.02..0.07, 0.15..0.5));
    let skin = skin_tone(r);
    let sleeve = [0, 1, 2].map(|_| r.random_range(20..230u8));
    Script {
        outcome: Outcome::Contact,
        short_of: 0.0,
        reversed: false,
        side,
        other_hand,
        t_idle,
        t_reach,
        t_manip,
        t_hold,
        stand: [
            r.random_range(0.42..0.75),
            r.random_range(-0.05..0.18),
            r.random_range(1.4..1.72),
        ],
        crouch: r.random_bool(0.3),
        look_away,
        t_turn: r.random_range(0.0..t_idle * 0.6),
        look_after,
        sway,
        wander,
        roll: [
            r.random_range(0.005..0.04),
            r.random_range(0.0..std::f64::consts::TAU),
        ],
        hand_in_view_at_start: r.random_bool(0.4),
        skin,
        sleeve,
        light_gain: r.random_range(0.75..1.25),
        look: look(r),
        noise_seed: r.random(),
    }
}

/// Turns a share `no_contact` of scripts into clips without contact, half
/// with idle hands, half with a reach that stops 6-18 cm short. Drawn from
/// its own stream `r`, so every other clip keeps the plan [`draw`] gave it.
pub fn draw_outcome(r: &mut ChaCha8Rng, no_contact: f64, p: &mut Script) {
    if !r.random_bool(no_contact.clamp(0.0, 1.0)) {
        return;
    }
    p.outcome = if r.random_bool(0.5) {
        Outcome::Idle
    } else {
        Outcome::Missed
    };
    p.short_of = r.random_range(0.06..0.18);
}

/// Reverses the motion of a share `reverse` of scripts whose part can run
/// backwards (`reversible`), from its own stream `r` as [`draw_outcome`].
pub fn draw_reversal(r: &mut ChaCha8Rng, reverse: f64, reversible: bool, p: &mut Script) {
    p.reversed = r.random_bool(reverse.clamp(0.0, 1.0)) && reversible;
}

/// Where the person stands for a grip point with an outward normal:
/// (eye, the gaze's target at the part).
pub fn stance(
    p: &Script,
    grip: &Point3<f64>,
    outward: &Vector3<f64>,
    stand_line: f64,
) -> (Point3<f64>, Point3<f64>) {
    let n = Vector3::new(outward.x, outward.y, 0.0)
        .try_normalize(1e-9)
        .unwrap_or(-Vector3::y());
    // The person's right, facing the part.
    let right = (-n).cross(&Vector3::z());
    let eye_z = if p.crouch {
        (grip.z + p.stand[2] - 0.9).clamp(0.9, 1.72)
    } else {
        p.stand[2]
    };
    let eye = grip + n * p.stand[0] + right * (p.stand[1] * p.side.sign());
    let eye = Point3::new(eye.x, eye.y.min(stand_line), eye_z);
    (eye, grip - Vector3::z() * 0.08)
}

/// The head's pose at time `t`: a gaze that starts away from the part,
/// turns to it, may drift off at the end, with sway, wander and roll.
pub fn head_pose(p: &Script, eye: &Point3<f64>, target: &Point3<f64>, t: f64) -> Isometry3<f64> {
    let mut e = eye.coords;
    for (k, w) in p.sway.iter().enumerate() {
        e[k] += w[0] * (std::f64::consts::TAU * w[1] * t + w[2]).sin();
    }
    let turn = min_jerk((t - p.t_turn) / 0.6);
    let after = min_jerk((t - p.t_contact() - p.t_manip) / 0.5);
    let mut look = target.coords
        + Vector3::from(p.look_away) * (1.0 - turn)
        + Vector3::from(p.look_after) * after;
    look.x += p.wander[0][0] * (std::f64::consts::TAU * p.wander[0][1] * t + p.wander[0][2]).sin();
    look.z += p.wander[1][0] * (std::f64::consts::TAU * p.wander[1][1] * t + p.wander[1][2]).sin();
    let roll = p.roll[0] * (std::f64::consts::TAU * 0.3 * t + p.roll[1]).sin();
    let level = look_at(&e.into(), &look.into());
    Isometry3::from_parts(
        level.translation,
        level.rotation * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll),
    )
}

/// A point given in the head camera's OpenCV axes (x right, y down, z
/// forward), in the world.
pub fn in_view(head: &Isometry3<f64>, local: Vector3<f64>) -> Point3<f64> {
    let cv =
        head.rotation * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    Point3::from(head.translation.vector + cv * local)
}

/// The shoulder of a side: beside and below the eye.
pub fn shoulder(head: &Isometry3<f64>, side: Side) -> Point3<f64> {
    in_view(head, Vector3::new(0.2 * side.sign(), 0.5, -0.1))
}
