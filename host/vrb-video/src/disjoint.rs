//! The two worlds share no object instance: no asset file of the Franka
//! Kitchen (compared by content, not name) and no body of its task objects
//! appears in any human-video scene.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use mujoco_rs::prelude::*;
use serde::Serialize;
use vrb_sim::{Kitchen, SimError, Task};

use crate::RunAssets;

/// What the check found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DisjointReport {
    /// Scenes checked.
    pub scenes: usize,
    /// Distinct asset files the scenes loaded.
    pub files: usize,
    /// Files of the kitchen compared against.
    pub kitchen_files: usize,
    /// Bodies of the kitchen's task objects compared against.
    pub kitchen_bodies: usize,
    /// Video-world files whose content equals a kitchen file (and which).
    pub shared_files: BTreeMap<String, String>,
    /// Kitchen task-object body names found in a video scene.
    pub shared_bodies: BTreeSet<String>,
}

impl DisjointReport {
    /// Whether the worlds are disjoint.
    pub fn disjoint(&self) -> bool {
        self.shared_files.is_empty() && self.shared_bodies.is_empty()
    }
}

impl std::fmt::Display for DisjointReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} scenes, {} asset files against {} kitchen files and {} task-object bodies: {}",
            self.scenes,
            self.files,
            self.kitchen_files,
            self.kitchen_bodies,
            if self.disjoint() {
                "disjoint"
            } else {
                "NOT disjoint"
            }
        )?;
        for (v, k) in &self.shared_files {
            writeln!(f, "  same content: {v} = kitchen {k}")?;
        }
        for b in &self.shared_bodies {
            writeln!(f, "  kitchen body in a video scene: {b}")?;
        }
        Ok(())
    }
}

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), SimError> {
    let rd = std::fs::read_dir(dir).map_err(|source| SimError::io(dir, source))?;
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            files_under(&p, out)?;
        } else {
            out.push(p);
        }
    }
    Ok(())
}

fn content_key(p: &Path) -> Result<(u64, u64), SimError> {
    let bytes = std::fs::read(p).map_err(|source| SimError::io(p, source))?;
    // FNV-1a 64 and the length: equal files collide by construction; a
    // false match would need both to agree.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in &bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    Ok((h, bytes.len() as u64))
}

/// The names of every body under the kitchen's task objects' roots.
pub fn kitchen_task_bodies(k: &Kitchen) -> Result<BTreeSet<String>, SimError> {
    let m = k.data().model();
    let nbody = m.ffi().nbody as usize;
    let parent: Vec<usize> = m.body_parentid().iter().map(|&p| p as usize).collect();
    let mut out = BTreeSet::new();
    for t in Task::ALL {
        for root_name in [t.detector_root(), t.object_body()] {
            let root = vrb_sim::kitchen::object_id(m, MjtObjBase::mjOBJ_BODY, root_name)?;
            for b in 0..nbody {
                let mut x = b;
                while x != 0 && x != root {
                    x = parent[x];
                }
                if x == root
                    && let Some(n) = m.id_to_name(MjtObjBase::mjOBJ_BODY, b)
                {
                    out.insert(n.to_string());
                }
            }
        }
    }
    Ok(out)
}

/// Checks a run's assets (`OUT/assets.json`, files relative to
/// `video_root`) against the kitchen assets in `kitchen_root`.
pub fn check(
    assets: &RunAssets,
    video_root: &Path,
    kitchen_root: &Path,
) -> Result<DisjointReport, SimError> {
    let mut kitchen_files = Vec::new();
    files_under(kitchen_root, &mut kitchen_files)?;
    let mut by_key: HashMap<(u64, u64), PathBuf> = HashMap::new();
    for f in &kitchen_files {
        by_key.insert(content_key(f)?, f.clone());
    }
    let files: BTreeSet<&String> = assets.scenes.values().flat_map(|s| &s.files).collect();
    let mut report = DisjointReport {
        scenes: assets.scenes.len(),
        files: files.len(),
        kitchen_files: kitchen_files.len(),
        ..Default::default()
    };
    for f in files {
        if let Some(k) = by_key.get(&content_key(&video_root.join(f))?) {
            let rel = k.strip_prefix(kitchen_root).unwrap_or(k);
            report
                .shared_files
                .insert(f.clone(), rel.display().to_string());
        }
    }
    let kitchen = Kitchen::load(kitchen_root)?;
    let bodies = kitchen_task_bodies(&kitchen)?;
    report.kitchen_bodies = bodies.len();
    for s in assets.scenes.values() {
        for b in &s.bodies {
            if bodies.contains(b) {
                report.shared_bodies.insert(b.clone());
            }
        }
    }
    Ok(report)
}
