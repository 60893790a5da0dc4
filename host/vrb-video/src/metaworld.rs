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

/// The objects used, facing -y (toward the person) as in metaworld's scenes.
pub const ENTRIES: [Entry; 9] = [
    Entry {
        kind: "drawer",
        deps: "drawer_dependencies",
        body_file: "drawer",
        moving: "drawer_link",
        grip_local: [0.0, -0.15, 0.0],
        grip: Grip::HorizontalBar,
        travel: (0.0, -0.13),
        verb: "open",
        noun: "drawer",
    },
    Entry {
        kind: "faucet",
        deps: "faucet_dependencies",
        body_file: "faucet",
        moving: "faucet_link2",
        grip_local: [0.0, -0.17, 0.0],
        grip: Grip::Knob,
        travel: (0.0, 1.0),
        verb: "turn-on",
        noun: "tap",
    },
    Entry {
        kind: "sliding-window",
        deps: "window_dependencies",
        body_file: "window_horiz",
        moving: "windowb_a",
        grip_local: [-0.014, -0.095, 0.0],
        grip: Grip::VerticalBar,
        travel: (0.0, 0.15),
        verb: "open",
        noun: "window",
    },
    Entry {
        kind: "lever",
        deps: "lever_dependencies",
        body_file: "lever",
        moving: "lever_link1",
        grip_local: [0.0, -0.2, 0.0],
        grip: Grip::Knob,
        travel: (0.0, 1.1),
        verb: "pull",
        noun: "lever",
    },
    Entry {
        kind: "handle-press",
        deps: "handle_press_dependencies",
        body_file: "handle_press",
        moving: "handle_link",
        grip_local: [0.0, -0.166, 0.01],
        grip: Grip::HorizontalBar,
        travel: (0.0, -0.08),
        verb: "press",
        noun: "handle",
    },
    Entry {
        kind: "button-box",
        deps: "buttonbox_dependencies",
        body_file: "buttonbox",
        moving: "button",
        grip_local: [0.0, -0.19, 0.0],
        grip: Grip::Press,
        travel: (0.0, -0.04),
        verb: "press",
        noun: "button",
    },
    Entry {
        kind: "coffee-machine",
        deps: "coffeemachine_dependencies",
        body_file: "coffeemachine",
        moving: "cmbutton",
        grip_local: [0.0, -0.22, 0.3],
        grip: Grip::Press,
        travel: (0.0, 0.025),
        verb: "press",
        noun: "coffee-machine",
    },
    Entry {
        kind: "laptop",
        deps: "laptop_dependencies",
        body_file: "laptop",
        moving: "laptoplid_link",
        grip_local: [0.0, 0.0, 0.29],
        grip: Grip::HorizontalBar,
        travel: (0.0, 1.2),
        verb: "close",
        noun: "laptop",
    },
    Entry {
        kind: "door-lock",
        deps: "doorlock_dependencies",
        body_file: "doorlockA",
        moving: "lock_link",
        grip_local: [0.09, -0.04, 0.0],
        grip: Grip::Pinch,
        travel: (0.0, 1.2),
        verb: "turn",
        noun: "lock",
    },
];

impl Entry {
    /// The dependency file (meshes, materials, defaults).
    pub fn deps_path(&self, root: &Path) -> PathBuf {
        root.join("objects/assets")
            .join(format!("{}.xml", self.deps))
    }

    /// The body file.
    pub fn body_path(&self, root: &Path) -> PathBuf {
        root.join("objects/assets")
            .join(format!("{}.xml", self.body_file))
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
        for f in [self.deps_path(root), self.body_path(root)] {
            let text = std::fs::read_to_string(&f).map_err(|e| {
                SimError::Assets(format!(
                    "{}: {e} (run `make setup`, or set {})",
                    f.display(),
                    crate::ASSETS_ENV
                ))
            })?;
            for rel in attribute_values(&text, "file") {
                out.push(root.join("objects").join(rel));
            }
        }
        Ok(out)
    }
}

impl Entry {
    /// Every `name` its two files define: two objects can share a scene
    /// only when these are disjoint (MuJoCo names are global).
    pub fn names(&self, root: &Path) -> Result<Vec<String>, SimError> {
        let mut out = Vec::new();
        for f in [self.deps_path(root), self.body_path(root)] {
            let text = std::fs::read_to_string(&f).map_err(|e| {
                SimError::Assets(format!("{}: {e} (run `make setup`)", f.display()))
            })?;
            out.extend(
                attribute_values(&text, "name")
                    .into_iter()
                    .map(str::to_string),
            );
        }
        Ok(out)
    }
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
