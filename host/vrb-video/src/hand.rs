//! The person's hands: a palm with four three-jointed fingers and a
//! three-jointed thumb on a mocap wrist, and a forearm (skin at the wrist, a
//! sleeve above) on a mocap body of its own, for either side. The fingers'
//! hinges close on the part; skin and sleeve colours are set per clip.
//!
//! The hand frame: origin at the finger pads' contact point, fingers along
//! +x, palm normal -z; on a right hand the thumb is on +y.

use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use vrb_sim::SimError;
use vrb_sim::kitchen::{group, object_id};

type Data = MjData<Box<MjModel>>;

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The left hand.
    Left,
    /// The right hand.
    Right,
}

impl Side {
    /// `left` or `right`, as the ground truth writes it.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
    /// +1 for the right hand, -1 for the left: mirrors the hand's y.
    pub fn sign(self) -> f64 {
        match self {
            Side::Left => -1.0,
            Side::Right => 1.0,
        }
    }
    /// The other hand.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }
    fn tag(self) -> &'static str {
        match self {
            Side::Left => "l",
            Side::Right => "r",
        }
    }
}

/// Finger knuckles (x, y on a right hand) and phalanx lengths, metres:
/// index to little finger (a medium adult hand).
const FINGERS: [([f64; 2], [f64; 3], f64); 4] = [
    ([-0.072, 0.030], [0.030, 0.022, 0.018], 0.0088),
    ([-0.070, 0.010], [0.033, 0.024, 0.019], 0.0092),
    ([-0.071, -0.010], [0.031, 0.022, 0.018], 0.0088),
    ([-0.075, -0.029], [0.025, 0.017, 0.015], 0.0078),
];
const THUMB: ([f64; 3], [f64; 3], f64) = ([-0.105, 0.036, -0.004], [0.040, 0.032, 0.027], 0.0105);

/// The MJCF body of one side's hand and forearm, for a `<worldbody>`. Geoms
/// never collide (the videos are kinematic); the hand is drawn in the hand
/// group, the forearm in the arm group, so the hand mask leaves the arm out.
pub fn hand_mjcf(side: Side) -> String {
    let (t, m) = (side.tag(), side.sign());
    let hand = group::HAND;
    let arm = group::ARM;
    let geom = |name: String, extra: String, grp: usize| {
        format!(
            "<geom name='{name}' {extra} rgba='0.8 0.6 0.5 1' contype='0' conaffinity='0' group='{grp}'/>"
        )
    };
    let mut s = format!("<body name='vw_hand_{t}' mocap='true' pos='0 -6 -3'>\n");
    s += &geom(
        format!("vw_{t}_palm"),
        "type='ellipsoid' size='0.05 0.044 0.014' pos='-0.118 0 0.006'".into(),
        hand,
    );
    s += "\n";
    for (i, ([x, y], len, r)) in FINGERS.iter().enumerate() {
        s += &chain(t, &format!("f{i}"), [*x, m * y, 0.006], "", len, *r, hand);
    }
    let ([x, y, z], len, r) = THUMB;
    // The thumb leaves the palm forward and outward, a little below it.
    let yaw = m * 0.75;
    s += &chain(
        t,
        "th",
        [x, m * y, z],
        &format!("euler='0.35 0 {yaw}'"),
        &len,
        r,
        hand,
    );
    s += "</body>\n";
    s += &format!("<body name='vw_forearm_{t}' mocap='true' pos='0 -6 -3'>\n");
    s += &geom(
        format!("vw_{t}_wrist"),
        "type='capsule' size='0.026' fromto='0 0 0 0 0 0.07'".into(),
        arm,
    );
    s += &geom(
        format!("vw_{t}_sleeve"),
        "type='capsule' size='0.038' fromto='0 0 0.06 0 0 0.34'".into(),
        arm,
    );
    s += "\n</body>\n";
    s
}

/// A three-phalanx chain along +x with flexion hinges about +y (toward the
/// palm, -z); the last geom is named `..._tip`, its `to` end the fingertip.
fn chain(
    t: &str,
    f: &str,
    base: [f64; 3],
    orient: &str,
    len: &[f64; 3],
    r: f64,
    grp: usize,
) -> String {
    let mut s = format!(
        "  <body name='vw_{t}_{f}_0' pos='{} {} {}' {orient}>\n",
        base[0], base[1], base[2]
    );
    for (k, l) in len.iter().enumerate() {
        let name = if k == 2 {
            format!("vw_{t}_{f}_tip")
        } else {
            format!("vw_{t}_{f}_{k}")
        };
        let rk = r * (1.0 - 0.08 * k as f64);
        s += &format!(
            "  <joint name='vw_{t}_{f}_j{k}' type='hinge' axis='0 1 0' range='-0.2 1.8'/>\n  <inertial pos='0 0 0' mass='0.01' diaginertia='1e-6 1e-6 1e-6'/>\n  <geom name='{name}' type='capsule' size='{rk}' fromto='0 0 0 {l} 0 0' rgba='0.8 0.6 0.5 1' contype='0' conaffinity='0' group='{grp}'/>\n"
        );
        if k < 2 {
            s += &format!("  <body name='vw_{t}_{f}_{}' pos='{l} 0 0'>\n", k + 1);
        }
    }
    s += "  </body>\n  </body>\n  </body>\n";
    s
}

/// How a hand holds a part: sets the finger closure and, with the part's
/// approach, the hand's orientation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Grip {
    /// A vertical bar or door edge: palm sideways, thumb up, fingers wrapped.
    VerticalBar,
    /// A horizontal bar or a lid's edge: palm down, fingers curled under.
    HorizontalBar,
    /// A knob, a dial, a lever's ball: palm down, fingers around it.
    Knob,
    /// A button or a rocker: the index finger straight, the others curled.
    Press,
    /// A small toggle: thumb and index pinch, the others curled.
    Pinch,
}

impl Grip {
    /// Per-finger closure at contact, index..little then thumb, 0 open .. 1 fist.
    fn closure(self) -> [f64; 5] {
        match self {
            Grip::VerticalBar | Grip::HorizontalBar => [0.85, 0.9, 0.9, 0.95, 0.55],
            Grip::Knob => [0.55, 0.6, 0.65, 0.7, 0.5],
            Grip::Press => [0.05, 0.9, 1.0, 1.0, 0.7],
            Grip::Pinch => [0.45, 0.85, 0.95, 1.0, 0.6],
        }
    }

    /// Whether the palm faces sideways (thumb up) rather than down.
    fn sideways(self) -> bool {
        matches!(self, Grip::VerticalBar)
    }
}

/// The joint angle, per phalanx, of a fully closed finger (rad).
const FIST: [f64; 3] = [1.35, 1.5, 1.0];
/// A relaxed open hand's closure.
pub const RELAXED: f64 = 0.15;

/// One hand of a compiled model, its ids resolved once.
#[derive(Clone, Debug)]
pub struct Hand {
    /// Which hand.
    pub side: Side,
    mocap: usize,
    forearm_mocap: usize,
    /// Every geom of the hand proper (palm, fingers, thumb).
    geoms: Vec<usize>,
    /// The forearm's geoms: wrist (skin) and sleeve.
    arm_geoms: [usize; 2],
    /// Fingertip geoms, index..little then thumb.
    tips: Vec<usize>,
    /// qpos addresses of the flexion joints: five chains of three.
    joints: Vec<usize>,
}

fn mocap(m: &MjModel, name: &str) -> Result<usize, SimError> {
    let b = object_id(m, MjtObjBase::mjOBJ_BODY, name)?;
    usize::try_from(m.body_mocapid()[b])
        .map_err(|_| SimError::Model(format!("body `{name}` is not a mocap body")))
}

impl Hand {
    /// The hand of `side` in a model built with [`hand_mjcf`].
    pub fn find(m: &MjModel, side: Side) -> Result<Self, SimError> {
        let t = side.tag();
        let g = |n: &str| object_id(m, MjtObjBase::mjOBJ_GEOM, n);
        let chains = ["f0", "f1", "f2", "f3", "th"];
        let mut geoms = vec![g(&format!("vw_{t}_palm"))?];
        let mut tips = Vec::new();
        let mut joints = Vec::new();
        for c in chains {
            geoms.push(g(&format!("vw_{t}_{c}_0"))?);
            geoms.push(g(&format!("vw_{t}_{c}_1"))?);
            let tip = g(&format!("vw_{t}_{c}_tip"))?;
            geoms.push(tip);
            tips.push(tip);
            for k in 0..3 {
                let j = object_id(m, MjtObjBase::mjOBJ_JOINT, &format!("vw_{t}_{c}_j{k}"))?;
                joints.push(m.jnt_qposadr()[j] as usize);
            }
        }
        Ok(Self {
            side,
            mocap: mocap(m, &format!("vw_hand_{t}"))?,
            forearm_mocap: mocap(m, &format!("vw_forearm_{t}"))?,
            geoms,
            arm_geoms: [g(&format!("vw_{t}_wrist"))?, g(&format!("vw_{t}_sleeve"))?],
            tips,
            joints,
        })
    }

    /// Colours the skin (hand and wrist) and the sleeve (MuJoCo RGBA).
    pub fn set_colours(&self, m: &mut MjModel, skin: [f32; 4], sleeve: [f32; 4]) {
        for g in &self.geoms {
            m.geom_rgba_mut()[*g] = skin;
        }
        let [wrist, arm] = self.arm_geoms;
        m.geom_rgba_mut()[wrist] = skin;
        m.geom_rgba_mut()[arm] = sleeve;
    }

    /// Places the hand's contact frame, and the forearm from the wrist toward
    /// `shoulder`.
    pub fn place(&self, d: &mut Data, pose: &Isometry3<f64>, shoulder: &Point3<f64>) {
        set_mocap(d, self.mocap, pose);
        let wrist = pose * Point3::new(-0.16, 0.0, 0.006);
        let dir = (shoulder - wrist)
            .try_normalize(1e-9)
            .unwrap_or(-Vector3::z());
        let r = UnitQuaternion::rotation_between(&Vector3::z(), &dir).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        set_mocap(
            d,
            self.forearm_mocap,
            &Isometry3::from_parts(Translation3::from(wrist.coords), r),
        );
    }

    /// Moves the hand and its forearm out of every view.
    pub fn hide(&self, d: &mut Data) {
        let away = Isometry3::translation(0.0, -6.0, -3.0);
        set_mocap(d, self.mocap, &away);
        set_mocap(d, self.forearm_mocap, &away);
    }

    /// Closes the fingers: `c` 0 (open) .. 1 (the grip's full closure).
    pub fn set_closure(&self, d: &mut Data, grip: Grip, c: f64) {
        let c = c.clamp(0.0, 1.0);
        let per = grip.closure();
        let q = d.qpos_mut();
        for (chain, adr) in self.joints.chunks(3).enumerate() {
            let k = RELAXED + (per[chain] - RELAXED) * c;
            for (j, a) in adr.iter().enumerate() {
                q[*a] = FIST[j] * k;
            }
        }
    }

    /// Corners of the hand's geoms' boxes (palm, fingers; not the forearm).
    pub fn points(&self, d: &Data) -> Vec<Point3<f64>> {
        vrb_sim::detect::geom_corners(d, &self.geoms)
    }

    /// The fingertips (index..little, thumb): where the hand touches.
    pub fn fingertips(&self, d: &Data) -> Vec<Point3<f64>> {
        let m = d.model();
        self.tips
            .iter()
            .map(|g| {
                let (c, r) = geom_frame(d, *g);
                Point3::from(c + r * Vector3::new(0.0, 0.0, m.geom_size()[*g][1]))
            })
            .collect()
    }
}

fn set_mocap(d: &mut Data, id: usize, pose: &Isometry3<f64>) {
    let t = pose.translation.vector;
    let q = pose.rotation.into_inner();
    d.mocap_pos_mut()[id] = [t.x, t.y, t.z];
    d.mocap_quat_mut()[id] = [q.w, q.i, q.j, q.k];
}

fn geom_frame(d: &Data, g: usize) -> (Vector3<f64>, Matrix3<f64>) {
    (
        Vector3::from(d.geom_xpos()[g]),
        Matrix3::from_row_slice(&d.geom_xmat()[g]),
    )
}

/// The hand's orientation for a grip: fingers along the approach; a
/// sideways grip turns the palm toward the hand's inside (thumb up).
pub fn hand_rotation(grip: Grip, side: Side, approach: &Vector3<f64>) -> UnitQuaternion<f64> {
    let x = *approach;
    let up = Vector3::z();
    let right = x.cross(&up).try_normalize(1e-9).unwrap_or(Vector3::x());
    let z = if grip.sideways() {
        // Palm normal (-z) toward the body's midline: a right hand's palm faces left.
        right * side.sign()
    } else {
        let z = x.cross(&right).try_normalize(1e-9).unwrap_or(up);
        if z.z < 0.0 { -z } else { z }
    };
    let y = z.cross(&x);
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ))
}

/// Skin tones (sRGB 0-255), light to dark, that the extraction's skin rule
/// (HSV and YCrCb ranges) accepts when lit evenly.
pub const SKIN_TONES: [[u8; 3]; 6] = [
    [236, 188, 160],
    [224, 172, 138],
    [198, 140, 104],
    [168, 112, 80],
    [134, 84, 58],
    [98, 62, 44],
];

/// An sRGB colour as MuJoCo's RGBA (MuJoCo writes colours unconverted).
pub fn rgba(c: [u8; 3]) -> [f32; 4] {
    [
        c[0] as f32 / 255.0,
        c[1] as f32 / 255.0,
        c[2] as f32 / 255.0,
        1.0,
    ]
}
