//! Procedural articulated furniture: cabinets with doors hinged left or
//! right, drawers, sliding doors, lidded boxes, toggle and rocker switches,
//! kettles and pots; handles as vertical and horizontal bars, knobs and
//! recessed grips. Sizes are drawn per object, materials given by the scene.
//!
//! Local frame of every object: origin at the middle of its front bottom
//! edge, the front facing -y, the body extending into +y and +z.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::hand::Grip;
use crate::part::{Motion, Part, Source};

/// What the object is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// A cabinet whose door swings open on a vertical hinge.
    HingedDoor {
        /// Hinge on the left edge (seen from the front), else the right.
        left: bool,
    },
    /// A unit with one drawer.
    Drawer,
    /// A cabinet with a door sliding sideways.
    SlidingDoor,
    /// A box whose lid opens upward on a hinge at its back.
    Lid,
    /// A wall toggle switch.
    Toggle,
    /// A wall rocker switch.
    Rocker,
    /// A kettle, lifted by its handle.
    Kettle,
    /// A pot, lifted by a side handle.
    Pot,
}

impl Kind {
    /// The category name (see [`Part::kind`]).
    pub fn name(self) -> &'static str {
        match self {
            Kind::HingedDoor { .. } => "hinged-door",
            Kind::Drawer => "drawer",
            Kind::SlidingDoor => "sliding-door",
            Kind::Lid => "lid",
            Kind::Toggle => "toggle-switch",
            Kind::Rocker => "rocker-switch",
            Kind::Kettle => "kettle",
            Kind::Pot => "pot",
        }
    }
    fn narration(self) -> (&'static str, &'static str) {
        match self {
            Kind::HingedDoor { .. } | Kind::SlidingDoor => ("open", "cupboard"),
            Kind::Drawer => ("open", "drawer"),
            Kind::Lid => ("open", "lid"),
            Kind::Toggle | Kind::Rocker => ("turn-on", "switch"),
            Kind::Kettle => ("take", "kettle"),
            Kind::Pot => ("take", "pan"),
        }
    }
}

/// A handle's shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Handle {
    /// A bar along z on two standoffs.
    VerticalBar,
    /// A bar along x on two standoffs.
    HorizontalBar,
    /// A round knob on a stem.
    Knob,
    /// A dark finger grip set into the panel.
    Recessed,
}

impl Handle {
    fn grip(self) -> Grip {
        match self {
            Handle::VerticalBar => Grip::VerticalBar,
            Handle::HorizontalBar | Handle::Recessed => Grip::HorizontalBar,
            Handle::Knob => Grip::Knob,
        }
    }
}

/// The materials an object is drawn with (names of the scene's materials).
#[derive(Clone, Debug, Serialize)]
pub struct Materials {
    /// Carcass, door, drawer front.
    pub body: String,
    /// Handles.
    pub handle: String,
    /// Inside surfaces and recesses.
    pub inside: String,
}

/// One generated object.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct Furniture {
    /// Root body name (`vw_<index>`).
    pub name: String,
    /// What it is.
    pub kind: Kind,
    pub handle: Handle,
    /// Width, depth, height, metres.
    pub size: [f64; 3],
    /// World position of the local origin.
    pub pos: [f64; 3],
    /// Rotation about world z, rad.
    pub yaw: f64,
    /// Joint travel (rad or m, signed) or, for carried things, the lift.
    pub travel: f64,
    /// Carried things' horizontal shift, metres.
    pub shift: [f64; 2],
    pub materials: Materials,
}

/// Moving bodies' inertia, stated: the scene's compiler may take inertia
/// from collision groups only (metaworld's files set that), and these
/// geoms are visual.
const INERTIAL: &str = "<inertial pos='0 0 0' mass='0.5' diaginertia='0.01 0.01 0.01'/>\n";

/// Panel thickness, metres.
const T: f64 = 0.018;
/// How far bars and knobs stand off their panel, metres.
const STANDOFF: f64 = 0.035;

fn geom(kind: &str, size: &str, pos: [f64; 3], mat: &str) -> String {
    format!(
        "<geom type='{kind}' size='{size}' pos='{} {} {}' material='{mat}' group='1' contype='0' conaffinity='0'/>\n",
        pos[0], pos[1], pos[2]
    )
}

fn boxg(half: [f64; 3], pos: [f64; 3], mat: &str) -> String {
    geom(
        "box",
        &format!("{} {} {}", half[0], half[1], half[2]),
        pos,
        mat,
    )
}

fn capsule(from: [f64; 3], to: [f64; 3], r: f64, mat: &str) -> String {
    format!(
        "<geom type='capsule' size='{r}' fromto='{} {} {} {} {} {}' material='{mat}' group='1' contype='0' conaffinity='0'/>\n",
        from[0], from[1], from[2], to[0], to[1], to[2]
    )
}

/// Which way a handle stands off its panel.
#[derive(Clone, Copy)]
enum Out {
    /// Toward -y (a front panel).
    Front,
    /// Toward +z (a lid's top).
    Up,
}

fn off(p: [f64; 3], out: Out, d: f64) -> [f64; 3] {
    match out {
        Out::Front => [p[0], p[1] - d, p[2]],
        Out::Up => [p[0], p[1], p[2] + d],
    }
}

/// A handle centred at `at` on a panel's surface; returns its geoms and the grip point.
fn handle_mjcf(h: Handle, at: [f64; 3], out: Out, len: f64, m: &Materials) -> (String, [f64; 3]) {
    let mat = m.handle.as_str();
    let mut s = String::new();
    let grip = match h {
        Handle::VerticalBar | Handle::HorizontalBar => {
            let axis = match (h, out) {
                (Handle::VerticalBar, Out::Front) => [0.0, 0.0, 1.0],
                (Handle::VerticalBar, Out::Up) => [0.0, 1.0, 0.0],
                _ => [1.0, 0.0, 0.0],
            };
            let end = |k: f64| {
                [
                    at[0] + k * axis[0] * len / 2.0,
                    at[1] + k * axis[1] * len / 2.0,
                    at[2] + k * axis[2] * len / 2.0,
                ]
            };
            for k in [-1.0, 1.0] {
                s += &capsule(end(k), off(end(k), out, STANDOFF), 0.006, mat);
            }
            s += &capsule(
                off(end(-1.0), out, STANDOFF),
                off(end(1.0), out, STANDOFF),
                0.009,
                mat,
            );
            off(at, out, STANDOFF)
        }
        Handle::Knob => {
            s += &capsule(at, off(at, out, 0.022), 0.007, mat);
            let c = off(at, out, 0.03);
            s += &geom("sphere", "0.017", c, mat);
            c
        }
        Handle::Recessed => {
            let half = match out {
                Out::Front => [0.05, 0.002, 0.014],
                Out::Up => [0.05, 0.014, 0.002],
            };
            s += &boxg(half, off(at, out, 0.001), &m.inside);
            off(at, out, 0.004)
        }
    };
    (s, grip)
}

/// Five panels: bottom, two sides, back and (unless `open_top`) a top.
fn carcass(w: f64, d: f64, h: f64, m: &Materials, open_top: bool) -> String {
    let b = m.body.as_str();
    let mut s = boxg([w / 2.0, d / 2.0, T / 2.0], [0.0, d / 2.0, T / 2.0], b);
    if !open_top {
        s += &boxg([w / 2.0, d / 2.0, T / 2.0], [0.0, d / 2.0, h - T / 2.0], b);
    }
    for x in [-1.0, 1.0] {
        s += &boxg(
            [T / 2.0, d / 2.0, h / 2.0],
            [x * (w - T) / 2.0, d / 2.0, h / 2.0],
            b,
        );
    }
    s += &boxg(
        [w / 2.0 - T, T / 2.0, h / 2.0 - T],
        [0.0, d - T / 2.0, h / 2.0],
        &m.inside,
    );
    s
}

/// Sizes (width, depth, height), handle and travel drawn for a kind.
fn dims(r: &mut ChaCha8Rng, kind: Kind) -> ([f64; 3], Handle, f64) {
    let bars = [Handle::VerticalBar, Handle::Knob, Handle::Recessed];
    let flat = [Handle::HorizontalBar, Handle::Knob, Handle::Recessed];
    let pick = |r: &mut ChaCha8Rng, hs: &[Handle]| hs[r.random_range(0..hs.len())];
    match kind {
        Kind::HingedDoor { left } => {
            let a = r.random_range(0.9..1.5);
            let size = [
                r.random_range(0.3..0.6),
                r.random_range(0.3..0.5),
                r.random_range(0.45..0.8),
            ];
            (size, pick(r, &bars), if left { -a } else { a })
        }
        Kind::Drawer => (
            [
                r.random_range(0.3..0.6),
                r.random_range(0.35..0.5),
                r.random_range(0.14..0.3),
            ],
            pick(r, &flat),
            -r.random_range(0.15..0.28),
        ),
        Kind::SlidingDoor => {
            let w = r.random_range(0.5..0.9);
            (
                [w, r.random_range(0.3..0.45), r.random_range(0.4..0.7)],
                pick(r, &bars),
                w * r.random_range(0.3..0.45),
            )
        }
        Kind::Lid => (
            [
                r.random_range(0.2..0.4),
                r.random_range(0.15..0.3),
                r.random_range(0.1..0.22),
            ],
            pick(r, &flat),
            -r.random_range(1.0..1.5),
        ),
        Kind::Toggle => ([0.08, 0.01, 0.12], Handle::Knob, r.random_range(0.5..0.8)),
        Kind::Rocker => (
            [0.08, 0.01, 0.12],
            Handle::Recessed,
            r.random_range(0.25..0.4),
        ),
        Kind::Kettle => {
            let side = r.random_bool(0.5);
            let h = if side {
                Handle::VerticalBar
            } else {
                Handle::HorizontalBar
            };
            (
                [r.random_range(0.12..0.19), 0.0, r.random_range(0.14..0.24)],
                h,
                r.random_range(0.08..0.16),
            )
        }
        Kind::Pot => (
            [r.random_range(0.18..0.28), 0.0, r.random_range(0.08..0.15)],
            Handle::HorizontalBar,
            r.random_range(0.06..0.12),
        ),
    }
}

impl Furniture {
    /// Draws an object of `kind` (sizes, handle, travel) at `pos`.
    pub fn draw(
        r: &mut ChaCha8Rng,
        index: usize,
        kind: Kind,
        pos: [f64; 3],
        yaw: f64,
        materials: Materials,
    ) -> Self {
        let (size, handle, travel) = dims(r, kind);
        let shift = [r.random_range(-0.25..0.25), r.random_range(-0.1..0.05)];
        Self {
            name: format!("vw_{index}"),
            kind,
            handle,
            size,
            pos,
            yaw,
            travel,
            shift,
            materials,
        }
    }

    /// The object's MJCF body (for a `<worldbody>`) and the part a person acts on.
    pub fn build(&self) -> (String, Part) {
        let n = &self.name;
        let mut s = format!(
            "<body name='{n}' pos='{} {} {}' euler='0 0 {}'>\n",
            self.pos[0], self.pos[1], self.pos[2], self.yaw
        );
        let mv = format!("{n}_move");
        let (fixed, moving, grip_local) = match self.kind {
            Kind::HingedDoor { left } => self.hinged(left, &mv),
            Kind::Drawer => self.drawer(&mv),
            Kind::SlidingDoor => self.sliding(&mv),
            Kind::Lid => self.lid(&mv),
            Kind::Toggle | Kind::Rocker => self.switch(&mv),
            Kind::Kettle | Kind::Pot => {
                let (body, g) = self.vessel();
                (String::new(), body, g)
            }
        };
        s += &fixed;
        s += &moving;
        s += "</body>\n";
        (s, self.part(mv, grip_local))
    }

    fn part(&self, mv: String, grip_local: [f64; 3]) -> Part {
        let (verb, noun) = self.kind.narration();
        let switch = matches!(self.kind, Kind::Toggle | Kind::Rocker);
        let (body, motion) = match self.kind {
            Kind::Kettle | Kind::Pot => (
                self.name.clone(),
                Motion::Carry {
                    lift: self.travel,
                    shift: self.shift,
                },
            ),
            _ => (
                mv,
                Motion::Joint {
                    from: if switch { -self.travel / 2.0 } else { 0.0 },
                    to: if switch {
                        self.travel / 2.0
                    } else {
                        self.travel
                    },
                },
            ),
        };
        Part {
            kind: self.kind.name(),
            source: Source::Procedural,
            root: self.name.clone(),
            body,
            grip_local,
            grip: self.handle.grip(),
            motion,
            verb,
            noun,
        }
    }

    /// A cabinet and its door on a vertical hinge at the left or right edge.
    fn hinged(&self, left: bool, mv: &str) -> (String, String, [f64; 3]) {
        let ([w, d, h], m) = (self.size, &self.materials);
        let sx = if left { 1.0 } else { -1.0 };
        let at = [sx * (w - 0.06), -T, h * 0.55];
        let (hs, g) = handle_mjcf(self.handle, at, Out::Front, h * 0.35, m);
        let door = boxg(
            [w / 2.0 - 0.002, T / 2.0, h / 2.0 - 0.002],
            [sx * w / 2.0, -T / 2.0, h / 2.0],
            &m.body,
        );
        let body = format!(
            "<body name='{mv}' pos='{} 0 0'>\n<joint type='hinge' axis='0 0 1' range='-1.6 1.6'/>\n{INERTIAL}{door}{hs}</body>\n",
            -sx * w / 2.0
        );
        (carcass(w, d, h, m, false), body, g)
    }

    /// A unit and its drawer sliding out toward the person.
    fn drawer(&self, mv: &str) -> (String, String, [f64; 3]) {
        let ([w, d, h], m) = (self.size, &self.materials);
        let (hs, g) = handle_mjcf(self.handle, [0.0, -T, h * 0.55], Out::Front, w * 0.4, m);
        let front = boxg(
            [w / 2.0 - 0.003, T / 2.0, h / 2.0 - 0.003],
            [0.0, -T / 2.0, h / 2.0],
            &m.body,
        );
        let tray = boxg(
            [w / 2.0 - 0.03, d * 0.42, 0.006],
            [0.0, d * 0.45, 0.03],
            &m.inside,
        );
        let body = format!(
            "<body name='{mv}'>\n<joint type='slide' axis='0 1 0' range='-0.4 0'/>\n{INERTIAL}{front}{tray}{hs}</body>\n"
        );
        (carcass(w, d, h, m, false), body, g)
    }

    /// A cabinet whose left door slides right, behind a fixed right one.
    fn sliding(&self, mv: &str) -> (String, String, [f64; 3]) {
        let ([w, d, h], m) = (self.size, &self.materials);
        let mut fixed = carcass(w, d, h, m, false);
        fixed += &boxg(
            [w / 4.0, T / 2.0, h / 2.0 - 0.003],
            [w / 4.0, -T / 2.0, h / 2.0],
            &m.body,
        );
        let at = [-w / 2.0 + 0.06, -2.0 * T, h * 0.5];
        let (hs, g) = handle_mjcf(self.handle, at, Out::Front, h * 0.3, m);
        let door = boxg(
            [w / 4.0, T / 2.0, h / 2.0 - 0.003],
            [-w / 4.0, -1.5 * T, h / 2.0],
            &m.body,
        );
        let body = format!(
            "<body name='{mv}'>\n<joint type='slide' axis='1 0 0' range='0 1'/>\n{INERTIAL}{door}{hs}</body>\n"
        );
        (fixed, body, g)
    }

    /// A box whose lid hinges up at the back, its handle on top at the front.
    fn lid(&self, mv: &str) -> (String, String, [f64; 3]) {
        let ([w, d, h], m) = (self.size, &self.materials);
        let mut fixed = carcass(w, d, h, m, true);
        fixed += &boxg(
            [w / 2.0, T / 2.0, h / 2.0],
            [0.0, T / 2.0, h / 2.0],
            &m.body,
        );
        let (hs, g) = handle_mjcf(self.handle, [0.0, -d + 0.03, T], Out::Up, w * 0.4, m);
        let top = boxg(
            [w / 2.0 + 0.005, d / 2.0 + 0.005, T / 2.0],
            [0.0, -d / 2.0, T / 2.0],
            &m.body,
        );
        let body = format!(
            "<body name='{mv}' pos='0 {d} {h}'>\n<joint type='hinge' axis='1 0 0' range='-1.6 0'/>\n{INERTIAL}{top}{hs}</body>\n"
        );
        (fixed, body, g)
    }

    /// A wall plate (centred on the origin) with a toggle lever or a rocker.
    fn switch(&self, mv: &str) -> (String, String, [f64; 3]) {
        let m = &self.materials;
        let plate = boxg([0.04, 0.005, 0.06], [0.0, -0.005, 0.0], &m.body);
        let (geoms, g) = if self.kind == Kind::Toggle {
            let lever = capsule([0.0, 0.0, 0.0], [0.0, -0.022, 0.012], 0.005, &m.handle);
            (lever, [0.0, -0.024, 0.013])
        } else {
            (
                boxg([0.02, 0.006, 0.035], [0.0, -0.006, 0.0], &m.handle),
                [0.0, -0.013, 0.018],
            )
        };
        let body = format!(
            "<body name='{mv}' pos='0 -0.01 0'>\n<joint type='hinge' axis='1 0 0' range='-1 1'/>\n{INERTIAL}{geoms}</body>\n"
        );
        (plate, body, g)
    }

    /// A kettle or a pot: a free body (its handle's grip in the root's frame).
    fn vessel(&self) -> (String, [f64; 3]) {
        let [dia, _, h] = self.size;
        let r = dia / 2.0;
        let m = &self.materials;
        let mut s = format!("<freejoint/>\n{INERTIAL}");
        s += &geom(
            "cylinder",
            &format!("{r} {}", h / 2.0),
            [0.0, 0.0, h / 2.0],
            &m.body,
        );
        let g = if self.kind == Kind::Kettle {
            s += &geom(
                "cylinder",
                &format!("{} 0.01", r * 0.5),
                [0.0, 0.0, h + 0.01],
                &m.handle,
            );
            s += &capsule(
                [-r * 0.8, 0.0, h * 0.4],
                [-r - 0.06, 0.0, h * 0.8],
                0.012,
                &m.body,
            );
            if self.handle == Handle::VerticalBar {
                for z in [h * 0.25, h * 0.85] {
                    s += &capsule([r * 0.9, 0.0, z], [r + 0.04, 0.0, z], 0.008, &m.handle);
                }
                s += &capsule(
                    [r + 0.04, 0.0, h * 0.25],
                    [r + 0.04, 0.0, h * 0.85],
                    0.011,
                    &m.handle,
                );
                [r + 0.04, 0.0, h * 0.55]
            } else {
                let top = h + 0.08;
                for x in [-r * 0.45, r * 0.45] {
                    s += &capsule([x, 0.0, h], [x, 0.0, top], 0.008, &m.handle);
                }
                s += &capsule(
                    [-r * 0.45, 0.0, top],
                    [r * 0.45, 0.0, top],
                    0.011,
                    &m.handle,
                );
                [0.0, 0.0, top]
            }
        } else {
            for x in [-1.0, 1.0] {
                s += &capsule(
                    [x * r, -0.03, h * 0.85],
                    [x * (r + 0.035), -0.03, h * 0.85],
                    0.007,
                    &m.handle,
                );
                s += &capsule(
                    [x * r, 0.03, h * 0.85],
                    [x * (r + 0.035), 0.03, h * 0.85],
                    0.007,
                    &m.handle,
                );
                s += &capsule(
                    [x * (r + 0.035), -0.03, h * 0.85],
                    [x * (r + 0.035), 0.03, h * 0.85],
                    0.01,
                    &m.handle,
                );
            }
            [-(r + 0.035), 0.0, h * 0.85]
        };
        (s, g)
    }
}
