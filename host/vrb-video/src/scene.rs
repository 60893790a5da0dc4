//! Scene assembly for the human-video world: a room (floor, wall, a
//! counter over a row of lower units, sometimes wall units), articulated
//! objects from metaworld and from [`crate::furniture`], distractors, lights
//! and photographic textures, both hands and the head camera; compiled once
//! per scene, then used for several clips.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vrb_sim::SimError;
use vrb_sim::kitchen::object_id;

use crate::furniture::{Furniture, Kind, Materials};
use crate::hand::{Hand, Side, hand_mjcf};
use crate::libero::{self, CABINETS};
use crate::metaworld::{ENTRIES, Entry};
use crate::part::{Motion, Part};

type Data = MjData<Box<MjModel>>;

/// Photographs of real materials (robosuite==1.5.2, MIT), by use.
const WOODS: [&str; 7] = [
    "blue-wood",
    "dark-wood",
    "gray-woodgrain",
    "green-wood",
    "light-wood",
    "red-wood",
    "wood-varnished-panels",
];
const WALLS: [&str; 7] = [
    "cream-plaster",
    "gray-plaster",
    "light-gray-plaster",
    "pink-plaster",
    "white-plaster",
    "yellow-plaster",
    "white-bricks",
];
const FLOORS: [&str; 4] = [
    "light-gray-floor-tile",
    "wood-tiles",
    "gray-felt",
    "dark-wood",
];
const COUNTERS: [&str; 4] = ["ceramic", "clay", "gray-plaster", "steel-scratched"];
const METALS: [&str; 4] = ["steel-brushed", "steel-scratched", "metal", "brass-ambra"];
const LABELS: [&str; 5] = ["bread", "can", "cereal", "soda", "lemon"];

/// metaworld texture files that are byte-identical to Franka Kitchen
/// textures, and the robosuite photograph used instead (the two worlds
/// share no texture; `tests/disjoint.rs` checks every file by content).
const REPLACED: [(&str, &str); 2] = [
    ("../textures/metal1.png", "steel-brushed"),
    ("../textures/wood1.png", "light-wood"),
];

/// Which object categories a run may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// Every category except the held-out ones (the training videos).
    #[default]
    Train,
    /// Only the held-out categories as targets (a generalisation test).
    HeldOut,
    /// Every category, held-out ones included (a model for the robot, as
    /// the paper's saw all of EPIC; its held-out figures mean nothing).
    All,
}

impl vrb_choice::Named for Split {
    const WHAT: &'static str = "split";
    const VALUES: &'static [Self] = &[Split::Train, Split::HeldOut, Split::All];
    fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::HeldOut => "held-out",
            Split::All => "all",
        }
    }
}

vrb_choice::from_str_by_name!(Split);

/// Categories never shown in training videos (the held-out object split).
pub const HELD_OUT_KINDS: [&str; 4] = ["lever", "laptop", "pot", "rocker-switch"];

impl Split {
    /// Whether objects of `kind` may appear at all.
    pub fn allows(self, kind: &str) -> bool {
        match self {
            Split::Train => !HELD_OUT_KINDS.contains(&kind),
            Split::HeldOut | Split::All => true,
        }
    }
    /// Whether `kind` may be the clip's target.
    pub fn targets(self, kind: &str) -> bool {
        match self {
            Split::Train => !HELD_OUT_KINDS.contains(&kind),
            Split::HeldOut => HELD_OUT_KINDS.contains(&kind),
            Split::All => true,
        }
    }
}

/// What a scene is made of, for the run's summary and the disjointness test.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct SceneAssets {
    /// Every asset file loaded (meshes, textures, MJCF), relative to the
    /// video assets folder.
    pub files: Vec<String>,
    /// Every named body.
    pub bodies: Vec<String>,
    /// The objects, as `source:kind`.
    pub objects: Vec<String>,
}

/// A scene's MJCF and what it holds, before compiling.
pub struct Layout {
    /// The whole model.
    pub xml: String,
    /// What a person can act on.
    pub parts: Vec<Part>,
    /// Asset files loaded.
    pub files: BTreeSet<PathBuf>,
    /// The objects, as `source:kind`.
    pub objects: Vec<String>,
    /// The y a person stands behind (the counter's front, less a margin).
    pub stand_line: f64,
}

struct Builder<'a> {
    root: &'a Path,
    assets: String,
    world: String,
    files: BTreeSet<PathBuf>,
    textures: usize,
    furniture: usize,
    objects: Vec<String>,
}

impl Builder<'_> {
    /// Draws and adds a piece of furniture; returns its part.
    fn furniture(&mut self, r: &mut ChaCha8Rng, kind: Kind, pos: [f64; 3], yaw: f64) -> Part {
        let m = materials(self, r);
        let f = Furniture::draw(r, self.furniture, kind, pos, yaw, m);
        self.furniture += 1;
        let (xml, part) = f.build();
        self.world += &xml;
        self.objects.push(format!("procedural:{}", kind.name()));
        part
    }

    fn texture(&self, name: &str) -> PathBuf {
        self.root
            .join("robosuite/textures")
            .join(format!("{name}.png"))
    }
    /// A material of a photograph, tiled `repeat` times per metre, tinted
    /// (a cube texture: every face of a box gets the photograph).
    fn photo(&mut self, name: &str, repeat: f64, tint: [f64; 3]) -> String {
        self.photo_as(name, repeat, tint, "cube")
    }
    fn photo_as(&mut self, name: &str, repeat: f64, tint: [f64; 3], kind: &str) -> String {
        let k = self.textures;
        self.textures += 1;
        let file = self.texture(name);
        self.assets += &format!(
            "<texture name='vw_tex{k}' type='{kind}' file='{}'/>\n<material name='vw_mat{k}' texture='vw_tex{k}' texrepeat='{repeat} {repeat}' texuniform='true' rgba='{} {} {} 1' specular='0.2' shininess='0.3'/>\n",
            file.display(),
            tint[0],
            tint[1],
            tint[2]
        );
        self.files.insert(file);
        format!("vw_mat{k}")
    }
    /// A plain colour material.
    fn colour(&mut self, rgb: [f64; 3]) -> String {
        let k = self.textures;
        self.textures += 1;
        self.assets += &format!(
            "<material name='vw_mat{k}' rgba='{} {} {} 1' specular='0.3' shininess='0.4'/>\n",
            rgb[0], rgb[1], rgb[2]
        );
        format!("vw_mat{k}")
    }
}

fn pick<'a>(r: &mut ChaCha8Rng, xs: &[&'a str]) -> &'a str {
    xs[r.random_range(0..xs.len())]
}

fn tint(r: &mut ChaCha8Rng) -> [f64; 3] {
    let b = r.random_range(0.8..1.0);
    [
        b * r.random_range(0.9..1.0),
        b * r.random_range(0.9..1.0),
        b * r.random_range(0.9..1.0),
    ]
}

/// A furniture colour: any hue, mostly muted (painted wood, laminate).
fn random_rgb(r: &mut ChaCha8Rng) -> [f64; 3] {
    let h = r.random_range(0.0..6.0);
    let s: f64 = if r.random_bool(0.8) {
        r.random_range(0.05..0.45)
    } else {
        r.random_range(0.45..0.85)
    };
    let v: f64 = r.random_range(0.25..0.92);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0f64).abs());
    let (a, b, d) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [a + m, b + m, d + m]
}

/// The materials of one piece of furniture: photographs or plain colours.
fn materials(b: &mut Builder, r: &mut ChaCha8Rng) -> Materials {
    let body = if r.random_bool(0.6) {
        let t = tint(r);
        b.photo(pick(r, &WOODS), 1.5, t)
    } else {
        let c = random_rgb(r);
        b.colour(c)
    };
    let handle = if r.random_bool(0.6) {
        b.photo(pick(r, &METALS), 4.0, [1.0; 3])
    } else {
        let g = r.random_range(0.05..0.9);
        b.colour([g, g, g])
    };
    let g = r.random_range(0.05..0.25);
    let inside = b.colour([g, g * 0.95, g * 0.9]);
    Materials {
        body,
        handle,
        inside,
    }
}

/// Counter and room dimensions drawn per scene.
struct Room {
    counter_h: f64,
    front_y: f64,
    wall_y: f64,
}

fn room(b: &mut Builder, r: &mut ChaCha8Rng) -> Room {
    let counter_h = r.random_range(0.86..0.94);
    let front_y = r.random_range(0.3..0.4);
    let wall_y = front_y + r.random_range(0.62..0.7);
    let floor = {
        let (t, n) = (tint(r), pick(r, &FLOORS));
        b.photo_as(n, 1.0, t, "2d")
    };
    // Planes, not boxes, for the big surfaces: MuJoCo tiles a 2d texture
    // on a plane, while it samples a box's texture by direction (a
    // photograph smeared radially over a wall).
    let wall = {
        let (t, n) = (tint(r), pick(r, &WALLS));
        b.photo_as(n, 0.8, t, "2d")
    };
    let top = {
        let (t, n) = (tint(r), pick(r, &COUNTERS));
        b.photo_as(n, 2.0, t, "2d")
    };
    let edge = {
        let g = r.random_range(0.3..0.9);
        b.colour([g, g, g * 0.97])
    };
    let depth = wall_y - front_y;
    b.world += &format!(
        "<geom name='vw_floor' type='plane' size='5 5 0.1' material='{floor}' group='1' contype='0' conaffinity='0'/>\n\
         <geom name='vw_wall' type='plane' size='3 1.5 0.1' pos='0 {wall_y} 1.5' zaxis='0 -1 0' material='{wall}' group='1' contype='0' conaffinity='0'/>\n\
         <geom name='vw_counter' type='box' size='1.8 {} 0.0195' pos='0 {} {}' material='{edge}' group='1' contype='0' conaffinity='0'/>\n\
         <geom name='vw_counter_top' type='plane' size='1.8 {} 0.1' pos='0 {} {}' material='{top}' group='1' contype='0' conaffinity='0'/>\n",
        depth / 2.0 + 0.01,
        (wall_y + front_y) / 2.0 - 0.01,
        counter_h + 0.02,
        depth / 2.0 + 0.01,
        (wall_y + front_y) / 2.0 - 0.01,
        counter_h + 0.04,
    );
    if r.random_bool(0.5) {
        let (x, z) = if r.random_bool(0.5) {
            (-2.2, "1 0 0")
        } else {
            (2.2, "-1 0 0")
        };
        b.world += &format!(
            "<geom name='vw_side_wall' type='plane' size='3 1.5 0.1' pos='{x} 0 1.5' zaxis='{z}' material='{wall}' group='1' contype='0' conaffinity='0'/>\n"
        );
    }
    Room {
        counter_h,
        front_y,
        wall_y,
    }
}

/// Free intervals along x for one row of objects.
struct Row {
    taken: Vec<(f64, f64)>,
}

impl Row {
    fn place(&mut self, r: &mut ChaCha8Rng, w: f64, span: (f64, f64)) -> Option<f64> {
        for _ in 0..20 {
            let x = r.random_range(span.0 + w / 2.0..span.1 - w / 2.0);
            let (a, b) = (x - w / 2.0 - 0.03, x + w / 2.0 + 0.03);
            if self.taken.iter().all(|(c, d)| b < *c || a > *d) {
                self.taken.push((a, b));
                return Some(x);
            }
        }
        None
    }
}

/// Draws a scene's layout. `root` is the video assets folder.
pub fn draw_layout(r: &mut ChaCha8Rng, root: &Path, split: Split) -> Result<Layout, SimError> {
    let mut b = Builder {
        root,
        assets: String::new(),
        world: String::new(),
        files: BTreeSet::new(),
        textures: 0,
        furniture: 0,
        objects: Vec::new(),
    };
    let rm = room(&mut b, r);
    let mut parts = Vec::new();
    lower_row(&mut b, r, &rm, split, &mut parts);
    // Wall units, a switch.
    let mut upper = Row { taken: Vec::new() };
    if r.random_bool(0.6) {
        for _ in 0..r.random_range(1..=2) {
            let kind = if r.random_bool(0.7) {
                Kind::HingedDoor {
                    left: r.random_bool(0.5),
                }
            } else {
                Kind::SlidingDoor
            };
            let probe = Furniture::draw(&mut r.clone(), 0, kind, [0.0; 3], 0.0, dummy());
            if let Some(x) = upper.place(r, probe.size[0], (-1.5, 1.5)) {
                let z = rm.counter_h + r.random_range(0.45..0.6);
                let y = rm.wall_y - probe.size[1];
                parts.push(b.furniture(r, kind, [x, y, z], 0.0));
            }
        }
    }
    let switch = if r.random_bool(0.5) {
        Kind::Toggle
    } else {
        Kind::Rocker
    };
    if split.allows(switch.name()) {
        let x = r.random_range(-1.2..1.2);
        let z = rm.counter_h + r.random_range(0.25..0.4);
        parts.push(b.furniture(r, switch, [x, rm.wall_y, z], 0.0));
    }
    let mut top = Row { taken: Vec::new() };
    counter_top(&mut b, r, &rm, split, &mut top, &mut parts)?;
    distractors(&mut b, r, &rm, &mut top);
    libero_cabinet(&mut b, r, &rm, split, &mut top, &mut parts)?;
    let lights = lights(r, &rm);
    b.world += &lights;
    for side in [Side::Right, Side::Left] {
        b.world += &hand_mjcf(side);
    }
    let fovy = r.random_range(62.0..78.0);
    b.world += &format!(
        "<body name='vw_head' mocap='true' pos='0 -0.5 1.6'>\n<camera name='ego' pos='0 0 0' fovy='{fovy}'/>\n</body>\n"
    );
    let mw = root.join("metaworld");
    let shadow = if r.random_bool(0.3) { 1024 } else { 0 };
    let ambient = r.random_range(0.15..0.35);
    let size = libero_size(&b.objects);
    let xml = format!(
        "<mujoco model='vrb-video-scene'>\n<compiler angle='radian' meshdir='{mw}/objects/' texturedir='{mw}/objects/' autolimits='true'/>\n{size}\
         <option gravity='0 0 0'/>\n<visual>\n<headlight ambient='{ambient} {ambient} {ambient}' diffuse='0.25 0.25 0.25' specular='0.05 0.05 0.05'/>\n\
         <quality offsamples='0' shadowsize='{shadow}'/>\n<global offwidth='1280' offheight='960'/>\n</visual>\n{}\
         <asset>\n{}</asset>\n<worldbody>\n{}</worldbody>\n</mujoco>\n",
        metaworld_deps(&b.world, root)?,
        b.assets,
        b.world,
        mw = mw.display()
    );
    Ok(Layout {
        xml,
        parts,
        files: b.files,
        objects: b.objects,
        stand_line: rm.front_y - 0.12,
    })
}

fn dummy() -> Materials {
    Materials {
        body: String::new(),
        handle: String::new(),
        inside: String::new(),
    }
}

/// The row of lower units under the counter: up to three articulated
/// (doors, drawers, sliding doors), plain fronts between them.
fn lower_row(b: &mut Builder, r: &mut ChaCha8Rng, rm: &Room, split: Split, parts: &mut Vec<Part>) {
    let mut x = r.random_range(-1.7..-1.3);
    let mut articulated = 0;
    let filler = materials(b, r);
    let depth = rm.wall_y - rm.front_y;
    while x < 1.4 {
        let kind = match r.random_range(0..5) {
            0 => Some(Kind::HingedDoor { left: true }),
            1 => Some(Kind::HingedDoor { left: false }),
            2 => Some(Kind::Drawer),
            3 => Some(Kind::SlidingDoor),
            _ => None,
        }
        .filter(|k| articulated < 3 && split.allows(k.name()));
        let Some(kind) = kind else {
            let w = r.random_range(0.25..0.5);
            b.world += &format!(
                "<geom type='box' size='{} {} {}' pos='{} {} {}' material='{}' group='1' contype='0' conaffinity='0'/>\n",
                w / 2.0 - 0.003,
                depth / 2.0,
                rm.counter_h / 2.0,
                x + w / 2.0,
                rm.front_y + depth / 2.0,
                rm.counter_h / 2.0,
                filler.body
            );
            x += w;
            continue;
        };
        let probe = Furniture::draw(&mut r.clone(), 0, kind, [0.0; 3], 0.0, dummy());
        let [w, _, h] = probe.size;
        // Units stand on the floor; a drawer sits at the counter's top, on a plain front.
        let z = if kind == Kind::Drawer {
            rm.counter_h - h
        } else {
            (rm.counter_h - h).min(r.random_range(0.05..0.12))
        };
        let part = b.furniture(r, kind, [x + w / 2.0, rm.front_y, z], 0.0);
        // What the unit leaves of the front below and above it: plain panels.
        for (z0, z1) in [(0.0, z), (z + h, rm.counter_h)] {
            if z1 - z0 > 0.01 {
                b.world += &format!(
                    "<geom type='box' size='{} {} {}' pos='{} {} {}' material='{}' group='1' contype='0' conaffinity='0'/>\n",
                    w / 2.0 - 0.003,
                    depth / 2.0,
                    (z1 - z0) / 2.0,
                    x + w / 2.0,
                    rm.front_y + depth / 2.0,
                    (z0 + z1) / 2.0,
                    filler.body
                );
            }
        }
        parts.push(part);
        articulated += 1;
        x += w + 0.004;
    }
}

/// On the counter: metaworld objects, a lidded box, a kettle or a pot.
fn counter_top(
    b: &mut Builder,
    r: &mut ChaCha8Rng,
    rm: &Room,
    split: Split,
    row: &mut Row,
    parts: &mut Vec<Part>,
) -> Result<(), SimError> {
    let z = rm.counter_h + 0.04;
    let allowed: Vec<&Entry> = ENTRIES.iter().filter(|e| split.allows(e.kind)).collect();
    let n_mw = r.random_range(1..=2).min(allowed.len());
    let mw = b.root.join("metaworld");
    let mut chosen: Vec<&Entry> = Vec::new();
    let mut names: BTreeSet<String> = BTreeSet::new();
    for _ in 0..8 {
        if chosen.len() >= n_mw {
            break;
        }
        let e = allowed[r.random_range(0..allowed.len())];
        let mine = e.names(&mw)?;
        if mine.iter().all(|n| !names.contains(n)) {
            names.extend(mine);
            chosen.push(e);
        }
    }
    for e in chosen {
        let Some(x) = row.place(r, 0.45, (-1.5, 1.5)) else {
            continue;
        };
        let y = rm.front_y + r.random_range(0.22..0.3);
        let yaw = r.random_range(-0.35..0.35);
        b.world += &e.mjcf(&b.root.join("metaworld"), [x, y, z], yaw);
        for f in e.files(&b.root.join("metaworld"))? {
            b.files.insert(replaced(b.root, &f));
        }
        parts.push(e.part());
        b.objects.push(format!("metaworld:{}", e.kind));
    }
    let mut extra = vec![Kind::Lid];
    extra.push(if r.random_bool(0.5) {
        Kind::Kettle
    } else {
        Kind::Pot
    });
    for kind in extra {
        if !split.allows(kind.name()) || r.random_bool(0.3) {
            continue;
        }
        let probe = Furniture::draw(&mut r.clone(), 0, kind, [0.0; 3], 0.0, dummy());
        let Some(x) = row.place(r, probe.size[0] + 0.1, (-1.5, 1.5)) else {
            continue;
        };
        let y = rm.front_y + r.random_range(0.12..0.25);
        let yaw = r.random_range(-0.3..0.3);
        parts.push(b.furniture(r, kind, [x, y, z], yaw));
    }
    Ok(())
}

/// Half the scenes get a LIBERO cabinet on the counter, drawn from a stream
/// of its own (split off `r` without advancing it), so every other draw of
/// a scene is what it was before the cabinets were added.
fn libero_cabinet(
    b: &mut Builder,
    r: &ChaCha8Rng,
    rm: &Room,
    split: Split,
    row: &mut Row,
    parts: &mut Vec<Part>,
) -> Result<(), SimError> {
    let mut lr = ChaCha8Rng::seed_from_u64(r.clone().random::<u64>() ^ 0x6c69_6265_726f);
    if !split.allows("drawer") || !lr.random_bool(0.5) {
        return Ok(());
    }
    let c = CABINETS[lr.random_range(0..CABINETS.len())];
    let Some(x) = row.place(&mut lr, libero::WIDTH, (-1.5, 1.5)) else {
        return Ok(());
    };
    let y = rm.front_y + lr.random_range(0.15..0.25);
    let yaw = lr.random_range(-0.3..0.3);
    let lb = b.root.join("libero");
    b.assets += &c.asset(&lb);
    b.world += &c.mjcf([x, y, rm.counter_h + 0.002], yaw);
    b.files.extend(c.files(&lb)?);
    parts.extend(c.parts());
    b.objects.push(format!("libero:{}", c.model));
    Ok(())
}

/// The `<size>` a scene with these objects declares: the LIBERO cabinets'
/// when it holds one, else none.
fn libero_size(objects: &[String]) -> &'static str {
    if objects.iter().any(|o| o.starts_with("libero:")) {
        libero::SIZE
    } else {
        ""
    }
}

/// The file MuJoCo loads for `f` once [`REPLACED`] textures are swapped.
fn replaced(root: &Path, f: &Path) -> PathBuf {
    for (from, to) in REPLACED {
        if f.ends_with(from.trim_start_matches("../")) {
            return root.join("robosuite/textures").join(format!("{to}.png"));
        }
    }
    f.to_path_buf()
}

/// The dependency files of the metaworld objects in `world`, inlined (their
/// replaced textures swapped).
fn metaworld_deps(world: &str, root: &Path) -> Result<String, SimError> {
    let mw = root.join("metaworld");
    let mut out = String::new();
    for e in ENTRIES
        .iter()
        .filter(|e| world.contains(&format!("'{}'", e.root_body())))
    {
        let path = e.deps_path(&mw);
        let mut text = std::fs::read_to_string(&path).map_err(|err| {
            SimError::Assets(format!("{}: {err} (run `make setup`)", path.display()))
        })?;
        for (from, to) in REPLACED {
            let abs = root.join("robosuite/textures").join(format!("{to}.png"));
            text = text.replace(&format!("\"{from}\""), &format!("\"{}\"", abs.display()));
        }
        let body = text
            .trim()
            .trim_start_matches("<mujocoinclude>")
            .trim_end_matches("</mujocoinclude>");
        out += body;
        out += "\n";
    }
    Ok(out)
}

/// Labelled boxes, cans and fruit on the counter.
fn distractors(b: &mut Builder, r: &mut ChaCha8Rng, rm: &Room, row: &mut Row) {
    for k in 0..r.random_range(2..=5) {
        let w = r.random_range(0.06..0.16);
        let Some(x) = row.place(r, w, (-1.6, 1.6)) else {
            continue;
        };
        let y = rm.front_y + r.random_range(0.1..0.5);
        let z = rm.counter_h + 0.04;
        let mat = {
            let l = pick(r, &LABELS);
            b.photo_as(
                l,
                8.0,
                [1.0; 3],
                if matches!(l, "cereal" | "soda") {
                    "2d"
                } else {
                    "cube"
                },
            )
        };
        let h = r.random_range(0.06..0.3);
        let geom = match r.random_range(0..3) {
            0 => format!(
                "type='box' size='{} {} {}' pos='{x} {y} {}'",
                w / 2.0,
                w * 0.35,
                h / 2.0,
                z + h / 2.0
            ),
            1 => format!(
                "type='cylinder' size='{} {}' pos='{x} {y} {}'",
                w / 2.0,
                h / 2.0,
                z + h / 2.0
            ),
            _ => format!(
                "type='sphere' size='{}' pos='{x} {y} {}'",
                w / 2.0,
                z + w / 2.0
            ),
        };
        b.world += &format!(
            "<geom name='vw_distractor{k}' {geom} material='{mat}' group='1' contype='0' conaffinity='0'/>\n"
        );
    }
}

/// One to three lights above the room, tinted warm or cool.
fn lights(r: &mut ChaCha8Rng, rm: &Room) -> String {
    let mut s = String::new();
    for k in 0..r.random_range(1..=3) {
        let warm = r.random_range(-0.12..0.12);
        let d = r.random_range(0.35..0.8);
        let shadow = k == 0;
        s += &format!(
            "<light name='vw_light{k}' pos='{} {} {}' dir='{} 0.4 -1' diffuse='{} {} {}' specular='0.2 0.2 0.2' castshadow='{shadow}'/>\n",
            r.random_range(-1.5..1.5),
            rm.front_y - r.random_range(0.3..1.2),
            r.random_range(2.3..2.9),
            r.random_range(-0.3..0.3),
            d * (1.0 + warm),
            d,
            d * (1.0 - warm)
        );
    }
    s
}

/// A compiled part: its ids in the model and its starting joint values.
#[derive(Clone, Debug)]
pub struct Placed {
    /// What it is.
    pub part: Part,
    body: usize,
    /// The root body's subtree (the object's detector box).
    pub bodies: Vec<usize>,
    qadr: usize,
    q0: Vec<f64>,
}

/// A compiled scene.
pub struct Scene {
    /// The model as compiled (clips start from copies of it).
    pub model: MjModel,
    /// The state clips edit.
    pub data: Data,
    /// What a person can act on.
    pub parts: Vec<Placed>,
    /// Right and left hands.
    pub hands: [Hand; 2],
    head: usize,
    /// What it is made of.
    pub assets: SceneAssets,
    /// The y a person stands behind.
    pub stand_line: f64,
}

impl Scene {
    /// Compiles a layout.
    pub fn compile(layout: Layout, root: &Path) -> Result<Self, SimError> {
        let m = MjModel::from_xml_string(&layout.xml)
            .map_err(|e| SimError::Model(format!("human-video scene: {e}")))?;
        let nbody = m.ffi().nbody as usize;
        let parent: Vec<usize> = m.body_parentid().iter().map(|&p| p as usize).collect();
        let mut parts = Vec::new();
        for part in layout.parts {
            let body = object_id(&m, MjtObjBase::mjOBJ_BODY, &part.body)?;
            let root_id = object_id(&m, MjtObjBase::mjOBJ_BODY, &part.root)?;
            let bodies = (0..nbody)
                .filter(|&b| {
                    let mut x = b;
                    while x != 0 && x != root_id {
                        x = parent[x];
                    }
                    x == root_id
                })
                .collect();
            let j = m.body_jntadr()[body];
            if j < 0 {
                return Err(SimError::Model(format!(
                    "body `{}` has no joint",
                    part.body
                )));
            }
            let qadr = m.jnt_qposadr()[j as usize] as usize;
            let nq = match part.motion {
                Motion::Carry { .. } => 7,
                Motion::Joint { .. } => 1,
            };
            let q0 = m.qpos0()[qadr..qadr + nq].to_vec();
            parts.push(Placed {
                part,
                body,
                bodies,
                qadr,
                q0,
            });
        }
        let hands = [Hand::find(&m, Side::Right)?, Hand::find(&m, Side::Left)?];
        let head = {
            let b = object_id(&m, MjtObjBase::mjOBJ_BODY, "vw_head")?;
            m.body_mocapid()[b] as usize
        };
        let bodies = (0..nbody)
            .filter_map(|b| m.id_to_name(MjtObjBase::mjOBJ_BODY, b).map(str::to_string))
            .collect();
        let rel = |p: &PathBuf| {
            let p = normalise(p);
            p.strip_prefix(root).unwrap_or(&p).display().to_string()
        };
        let assets = SceneAssets {
            files: layout
                .files
                .iter()
                .map(rel)
                .collect::<BTreeSet<_>>()
                .into_iter()
                .collect(),
            bodies,
            objects: layout.objects,
        };
        let data = MjData::new(Box::new(m.clone()));
        let stand_line = layout.stand_line;
        Ok(Self {
            stand_line,
            model: m,
            data,
            parts,
            hands,
            head,
            assets,
        })
    }

    /// A fresh state for a clip, with the model edited by `edit` (colours, lights).
    pub fn start_clip(&mut self, edit: &dyn Fn(&mut MjModel, &[Hand; 2])) {
        let mut m = self.model.clone();
        edit(&mut m, &self.hands);
        self.data = MjData::new(Box::new(m));
        for h in &self.hands {
            h.hide(&mut self.data);
        }
        self.data.forward();
    }

    /// Moves part `i` to fraction `s` of its motion.
    pub fn set_part(&mut self, i: usize, s: f64) {
        let p = &self.parts[i];
        let q = self.data.qpos_mut();
        match &p.part.motion {
            Motion::Joint { from, to } => q[p.qadr] = from + (to - from) * s,
            Motion::Carry { lift, shift } => {
                q[p.qadr] = p.q0[0] + shift[0] * s;
                q[p.qadr + 1] = p.q0[1] + shift[1] * s;
                q[p.qadr + 2] = p.q0[2] + lift * (std::f64::consts::PI * s).sin();
            }
        }
    }

    /// Recomputes positions after edits.
    pub fn forward(&mut self) {
        self.data.forward();
    }

    /// The world position of part `i`'s grip point.
    pub fn grip_point(&self, i: usize) -> Point3<f64> {
        let p = &self.parts[i];
        let c = Vector3::from(self.data.xpos()[p.body]);
        let r = Matrix3::from_row_slice(&self.data.xmat()[p.body]);
        Point3::from(c + r * Vector3::from(p.part.grip_local))
    }

    /// Places the head (the `ego` camera looks along the body's -z).
    pub fn set_head(&mut self, pose: &Isometry3<f64>) {
        let t = pose.translation.vector;
        let q = pose.rotation.into_inner();
        self.data.mocap_pos_mut()[self.head] = [t.x, t.y, t.z];
        self.data.mocap_quat_mut()[self.head] = [q.w, q.i, q.j, q.k];
    }
}

/// `a/b/../c` as `a/c` (no file-system access).
fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            std::path::Component::ParentDir => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

#[cfg(test)]
mod split_tests {
    use super::{HELD_OUT_KINDS, Split};

    #[test]
    fn each_split_allows_and_targets_its_categories() {
        for k in HELD_OUT_KINDS {
            assert!(!Split::Train.allows(k) && !Split::Train.targets(k), "{k}");
            assert!(Split::HeldOut.targets(k) && Split::All.targets(k), "{k}");
        }
        assert!(Split::Train.targets("drawer") && Split::All.targets("drawer"));
        assert!(Split::HeldOut.allows("drawer") && !Split::HeldOut.targets("drawer"));
        assert_eq!("all".parse::<Split>().unwrap(), Split::All);
        assert!("every".parse::<Split>().is_err());
    }
}
