//! Articulated objects of the metaworld wheel (metaworld==3.1.1, MIT),
//! included as their own MJCF files from `.deps/videoworld/metaworld/`,
//! each with its moving part, grip point and motion.

use std::path::{Path, PathBuf};

use vrb_sim::SimError;

use crate::hand::Grip;
use crate::part::{Motion, Part, Source};

/// One metaworld object: its files and its part.
#[derive(Clone, Copy, Debug)]
pub struct Entry {
    /// The category, as in [`Part::kind`].
    pub kind: &'static str,
    /// `objects/assets/<deps>.xml`: meshes, materials, defaults.
    pub deps: &'static str,
    /// `objects/assets/<body>.xml`: the body tree.
    pub body_file: &'static str,
    /// The moving body's name in that file.
    pub moving: &'static str,
    /// The grip point in the moving body's frame (the file's handle site).
    pub grip_local: [f64; 3],
    /// How the hand holds it.
    pub grip: Grip,
    /// The joint's travel (start, end).
    pub travel: (f64, f64),
    /// Narration verb and noun.
    pub verb: &'static str,
    /// Narration noun.
    pub noun: &'static str,
}

/// The objects used, facing -y (toward the person) as in metaworld's scenes:
/// kind, [dependency file, body file, moving body], grip point, grip,
/// travel, narration.
#[rustfmt::skip]
pub const ENTRIES: [Entry; 9] = [
    entry("drawer", ["drawer_dependencies", "drawer", "drawer_link"], [0.0, -0.15, 0.0], Grip::HorizontalBar, (0.0, -0.13), ("open", "drawer")),
    entry("faucet", ["faucet_dependencies", "faucet", "faucet_link2"], [0.0, -0.17, 0.0], Grip::Knob, (0.0, 1.0), ("turn-on", "tap")),
    entry("sliding-window", ["window_dependencies", "window_horiz", "windowb_a"], [-0.014, -0.095, 0.0], Grip::VerticalBar, (0.0, 0.15), ("open", "window")),
    entry("lever", ["lever_dependencies", "lever", "lever_link1"], [0.0, -0.2, 0.0], Grip::Knob, (0.0, 1.1), ("pull", "lever")),
    entry("handle-press", ["handle_press_dependencies", "handle_press", "handle_link"], [0.0, -0.166, 0.01], Grip::HorizontalBar, (0.0, -0.08), ("press", "handle")),
    entry("button-box", ["buttonbox_dependencies", "buttonbox", "button"], [0.0, -0.19, 0.0], Grip::Press, (0.0, -0.04), ("press", "button")),
    entry("coffee-machine", ["coffeemachine_dependencies", "coffeemachine", "cmbutton"], [0.0, -0.22, 0.3], Grip::Press, (0.0, 0.025), ("press", "coffee-machine")),
    entry("laptop", ["laptop_dependencies", "laptop", "laptoplid_link"], [0.0, 0.0, 0.29], Grip::HorizontalBar, (0.0, 1.2), ("close", "laptop")),
    entry("door-lock", ["doorlock_dependencies", "doorlockA", "lock_link"], [0.09, -0.04, 0.0], Grip::Pinch, (0.0, 1.2), ("turn", "lock")),
];

/// One row of [`ENTRIES`].
const fn entry(
    kind: &'static str,
    [deps, body_file, moving]: [&'static str; 3],
    grip_local: [f64; 3],
    grip: Grip,
    travel: (f64, f64),
    (verb, noun): (&'static str, &'static str),
) -> Entry {
    Entry {
        kind,
        deps,
        body_file,
        moving,
        grip_local,
        grip,
        travel,
        verb,
        noun,
    }
}

impl Entry {
    /// The dependency file (meshes, materials, defaults).
    pub fn deps_path(&self, root: &Path) -> PathBuf {
        asset(root, self.deps)
    }

    /// The body file.
    pub fn body_path(&self, root: &Path) -> PathBuf {
        asset(root, self.body_file)
    }

    /// The body of the object placed at `pos` with yaw `yaw` (rad), wrapped
    /// in a root body named `mw_<kind>`, for a `<worldbody>`.
    pub fn mjcf(&self, root: &Path, pos: [f64; 3], yaw: f64) -> String {
        format!(
            "<body name='{}' pos='{} {} {}' euler='0 0 {yaw}'>\n<include file='{}'/>\n</body>\n",
            self.root_body(),
            pos[0],
            pos[1],
            pos[2],
            self.body_path(root).display()
        )
    }

    /// The wrapper body's name.
    pub fn root_body(&self) -> String {
        format!("mw_{}", self.kind)
    }

    /// The part a person acts on.
    pub fn part(&self) -> Part {
        Part {
            kind: self.kind,
            source: Source::Metaworld,
            root: self.root_body(),
            body: self.moving.into(),
            grip_local: self.grip_local,
            grip: self.grip,
            motion: Motion::Joint {
                from: self.travel.0,
                to: self.travel.1,
            },
            verb: self.verb,
            noun: self.noun,
        }
    }

    /// Every file the object loads: its two MJCF files and each `file=`
    /// they name (meshes, textures), resolved as MuJoCo resolves them
    /// (relative to `objects/`).
    pub fn files(&self, root: &Path) -> Result<Vec<PathBuf>, SimError> {
        let mut out = vec![self.deps_path(root), self.body_path(root)];
        for text in self.texts(root)? {
            for rel in attribute_values(&text, "file") {
                out.push(root.join("objects").join(rel));
            }
        }
        Ok(out)
    }

    /// Every `name` its two files define: two objects can share a scene
    /// only when these are disjoint (MuJoCo names are global).
    pub fn names(&self, root: &Path) -> Result<Vec<String>, SimError> {
        let mut out = Vec::new();
        for text in self.texts(root)? {
            out.extend(
                attribute_values(&text, "name")
                    .into_iter()
                    .map(str::to_string),
            );
        }
        Ok(out)
    }

    /// The texts of its two MJCF files.
    fn texts(&self, root: &Path) -> Result<[String; 2], SimError> {
        let read = |f: PathBuf| {
            std::fs::read_to_string(&f).map_err(|e| {
                SimError::Assets(format!(
                    "{}: {e} (run `make setup`, or set {})",
                    f.display(),
                    crate::ASSETS_ENV
                ))
            })
        };
        Ok([read(self.deps_path(root))?, read(self.body_path(root))?])
    }
}

/// `objects/assets/<name>.xml` under the metaworld root.
fn asset(root: &Path, name: &str) -> PathBuf {
    root.join("objects/assets").join(format!("{name}.xml"))
}

/// The values of every `name="..."` attribute in an XML text.
pub fn attribute_values<'a>(text: &'a str, name: &str) -> Vec<&'a str> {
    let key = format!("{name}=\"");
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find(&key) {
        // Only whole attribute names: `file=` not `profile=`.
        let whole = i == 0 || !rest.as_bytes()[i - 1].is_ascii_alphanumeric();
        let start = i + key.len();
        let Some(len) = rest[start..].find('"') else {
            break;
        };
        if whole {
            out.push(&rest[start..start + len]);
        }
        rest = &rest[start + len..];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attribute_values_reads_whole_names_only() {
        let t = r#"<mesh file="a/b.stl" name="x"/><t profile="no" file="c.png"/>"#;
        assert_eq!(attribute_values(t, "file"), vec!["a/b.stl", "c.png"]);
        assert_eq!(attribute_values(t, "name"), vec!["x"]);
    }
}
