//! Paradigm A's first half: run N episodes with a prior and keep them on
//! disk, appendable and resumable.
//!
//! A collection is a folder:
//! - `collection.json`: `{"version": 3, "task", "prior", "scene", "seed", "grasps", "crop"}`
//!   (and, when set, `"travel"`, the prior's `"model"`, and `"paradigm"`
//!   with its settings for the exploration, goal-reaching and action-space
//!   loops), fixed when the folder is made; resuming with other settings is
//!   refused by field.
//! - `episodes.jsonl`: one [`Record`] per line, `index` 0, 1, 2, ... in order.
//! - `frames/NNNNNN_first.png` (what the prior saw, I_0) and
//!   `frames/NNNNNN_last.png` (after the motion, O_k), written atomically
//!   before their line.
//!
//! An episode counts once its line is complete. On resume a trailing
//! partial line (an interrupted write) is cut off and the collection goes on
//! from the next index; each episode's seed derives from the collection's
//! seed and its index, so an interrupted and resumed collection holds the
//! same episodes as an uninterrupted one.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use vrb_extract::shard::Shard;
use vrb_model::predict::Engine;
use vrb_robot::act::{Choice, Grasps};
use vrb_robot::camera::TrajectoryPlane;
use vrb_robot::primitive::PrimitiveConfig;
use vrb_sim::{SceneId, Task};

use crate::crop::CropRule;
use crate::episode::{Episode, EpisodeSpec, SimWorld, Source, run_source};
use crate::prior::{CONTACT_SIGMA, PriorKind, Travel};

/// Collection format version (3: the crop rule in the header, boxes
/// squared to their shorter side; 2: rig cameras, sensor noise, detector
/// crops, the grasp set; older collections are refused).
pub const VERSION: u32 = 3;

/// What a collection holds (its `collection.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    /// Format version.
    pub version: u32,
    /// Task name.
    pub task: String,
    /// Prior name.
    pub prior: String,
    /// Scene (`default`, `heldout` or a seed).
    pub scene: String,
    /// Collection seed.
    pub seed: u64,
    /// The grasp set (`paper`, `facing`, `all`).
    pub grasps: Grasps,
    /// How the detector's box became the crop (`box`, `metric`; absent in
    /// older versions, which the version check then refuses by name).
    #[serde(default)]
    pub crop: CropRule,
    /// The trajectories' travel, a fraction of a training crop's side
    /// (absent: as predicted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub travel: Option<Travel>,
    /// The model the prior ran, by [`model_id`] (absent for the random
    /// prior, and in collections made before 2026-12-24, which are not
    /// checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// The loop that made it and its settings (none: paradigm A's collection).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paradigm: Option<String>,
}

/// One stored episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    /// Position in the collection.
    pub index: u64,
    /// The episode's seed.
    pub seed: u64,
    /// Crop `[x, y, w, h]`.
    pub crop: [u32; 4],
    /// Proposed contacts (image pixels).
    pub contacts: Vec<[f64; 2]>,
    /// Proposed waypoints (image pixels).
    pub waypoints: Vec<[f64; 2]>,
    /// The contact index the plan used (none when no plan was found).
    #[serde(default)]
    pub contact_index: Option<usize>,
    /// The gripper rotation the plan used.
    #[serde(default)]
    pub rotation: Option<String>,
    /// The plane the plan lifted the trajectory onto (older records: the image plane).
    #[serde(default)]
    pub plane: TrajectoryPlane,
    /// Task success.
    pub success: bool,
    /// Whether the task already counted as a success when the arm reached
    /// the contact, before the fingers closed ([`Episode::success_at_grasp`];
    /// truth, scoring only; absent in older collections).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success_at_grasp: Option<bool>,
    /// Distance to the goal before.
    pub distance_before: f64,
    /// And after.
    pub distance_after: f64,
    /// Why it did not run to the end, or what of it was not measured (the
    /// last frame, the environment change), if anything.
    pub failure: Option<String>,
    /// I_0, relative to the collection folder.
    pub first: String,
    /// O_k, relative to the collection folder (none when nothing moved).
    pub last: Option<String>,
    /// Wall seconds the episode took.
    pub seconds: f64,
    /// Environment change, first to last frame, robot masked (when the plan ran).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub change: Option<f64>,
    /// Feature distance of the last frame to the goal image (goal-driven loops).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_distance: Option<f64>,
    /// Cosine between the proposed trajectory's image motion and the
    /// handle's motion to the goal ([`Episode::toward_goal`]; truth, scoring only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub toward_goal: Option<f64>,
    /// The loop's iteration (0: the initial collection).
    #[serde(default)]
    pub iteration: u32,
    /// Whether the affordance came from the elite fit rather than the prior.
    #[serde(default)]
    pub from_fit: bool,
    /// The discrete action taken (the action-space loop).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action: Option<usize>,
    /// The reward given (the action-space loop).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward: Option<f64>,
}

impl Record {
    /// The episode's crop as a box.
    pub fn crop_box(&self) -> vrb_model::predict::PixelBox {
        let [x, y, w, h] = self.crop;
        vrb_model::predict::PixelBox { x, y, w, h }
    }
}

/// Collection trouble.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum CollectError {
    /// A file could not be read or written.
    #[error("{path}: {err}")]
    Io { path: PathBuf, err: String },
    /// The folder holds another collection or a damaged one.
    #[error("{path}: {why}")]
    Bad {
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// The simulator failed as a whole (not one episode).
    #[error(transparent)]
    World(#[from] crate::episode::WorldError),
}

fn io(path: &Path, e: impl std::fmt::Display) -> CollectError {
    CollectError::Io {
        path: path.to_path_buf(),
        err: e.to_string(),
    }
}

/// The seed of episode `index` of a collection seeded `seed`.
pub fn episode_seed(seed: u64, index: u64) -> u64 {
    // SplitMix64 of the pair: neighbouring indices get unrelated seeds.
    let mut z = seed.wrapping_add(index.wrapping_add(1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Opens (or creates) the collection in `dir` for `header`; returns the
/// complete records already there (a partial last line is cut off).
pub fn open(dir: &Path, header: &Header) -> Result<Vec<Record>, CollectError> {
    open_shard(dir, header, Shard::ALL)
}

/// Refuses to resume a collection whose header `have` differs from
/// `header` in any setting, naming the field.
fn check_resume(hp: &Path, have: &Header, header: &Header) -> Result<(), CollectError> {
    let none = String::from("none");
    for (field, a, b) in [
        ("task", &have.task, &header.task),
        ("prior", &have.prior, &header.prior),
        ("scene", &have.scene, &header.scene),
        (
            "grasps",
            &have.grasps.name().to_string(),
            &header.grasps.name().to_string(),
        ),
        (
            "crop",
            &have.crop.name().to_string(),
            &header.crop.name().to_string(),
        ),
        (
            "paradigm",
            have.paradigm.as_ref().unwrap_or(&none),
            header.paradigm.as_ref().unwrap_or(&none),
        ),
    ] {
        if a != b {
            return Err(CollectError::Bad {
                path: hp.to_path_buf(),
                why: format!("this collection has {field} `{a}`, not `{b}`: use another folder"),
            });
        }
    }
    // To 12 digits: serde_json may parse a float back one ulp off.
    let key = |t: Option<Travel>| t.map(|t| format!("{:.12e}", t.fraction()));
    if key(have.travel) != key(header.travel) {
        let (a, b) = (Travel::name(have.travel), Travel::name(header.travel));
        return Err(CollectError::Bad {
            path: hp.to_path_buf(),
            why: format!("this collection has travel `{a}`, not `{b}`: use another folder"),
        });
    }
    if let (Some(a), Some(b)) = (&have.model, &header.model)
        && a != b
    {
        return Err(CollectError::Bad {
            path: hp.to_path_buf(),
            why: format!("this collection has model `{a}`, not `{b}`: use another folder"),
        });
    }
    if have.seed != header.seed || have.version != header.version {
        return Err(CollectError::Bad {
            path: hp.to_path_buf(),
            why: format!(
                "this collection has seed {} (version {}), not seed {} (version {})",
                have.seed, have.version, header.seed, header.version
            ),
        });
    }
    Ok(())
}

/// [`open`] for a shard's folder, whose lines hold the episodes
/// `shard.index`, `shard.index + shard.count`, ...
pub fn open_shard(dir: &Path, header: &Header, shard: Shard) -> Result<Vec<Record>, CollectError> {
    std::fs::create_dir_all(dir.join("frames")).map_err(|e| io(dir, e))?;
    let hp = dir.join("collection.json");
    if hp.exists() {
        let text = std::fs::read_to_string(&hp).map_err(|e| io(&hp, e))?;
        let have: Header = serde_json::from_str(&text).map_err(|e| CollectError::Bad {
            path: hp.clone(),
            why: e.to_string(),
        })?;
        check_resume(&hp, &have, header)?;
    } else {
        let text = serde_json::to_string_pretty(header).map_err(|e| io(&hp, e))?;
        vrb_durable::write_atomic(&hp, text.as_bytes()).map_err(|e| io(&hp, e))?;
    }
    let ep = dir.join("episodes.jsonl");
    if !ep.exists() {
        return Ok(Vec::new());
    }
    // An interrupted append: keep the complete lines only.
    vrb_durable::cut_torn_tail(&ep).map_err(|e| io(&ep, e))?;
    let text = std::fs::read_to_string(&ep).map_err(|e| io(&ep, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let r: Record = serde_json::from_str(line).map_err(|e| CollectError::Bad {
            path: ep.clone(),
            why: format!("line {}: {e}", i + 1),
        })?;
        let want = shard.index as u64 + i as u64 * shard.count as u64;
        if r.index != want {
            return Err(CollectError::Bad {
                path: ep.clone(),
                why: format!("line {} holds episode {}, expected {want}", i + 1, r.index),
            });
        }
        out.push(r);
    }
    Ok(out)
}

/// Appends one complete record line (synced).
pub fn append(dir: &Path, r: &Record) -> Result<(), CollectError> {
    let ep = dir.join("episodes.jsonl");
    let line = serde_json::to_string(r).map_err(|e| io(&ep, e))?;
    vrb_durable::append_line(&ep, &line).map_err(|e| io(&ep, e))
}

/// Writes `img` as PNG at `dir/rel`, atomically.
pub(crate) fn save_png(dir: &Path, rel: &str, img: &image::RgbImage) -> Result<(), CollectError> {
    let p = dir.join(rel);
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| io(&p, e))?;
    vrb_durable::write_atomic(&p, &bytes).map_err(|e| io(&p, e))
}

/// Runs episode `index` (seed `seed`) from `source`, writes its frames and
/// returns its record, not yet appended (the caller may add the loop's
/// fields), with the episode itself.
#[allow(clippy::too_many_arguments)]
pub fn run_recorded(
    dir: &Path,
    world: &mut SimWorld,
    index: u64,
    seed: u64,
    task: Task,
    scene: SceneId,
    source: &Source,
    choice: &Choice,
) -> Result<(Record, Episode), CollectError> {
    let t0 = std::time::Instant::now();
    let spec = EpisodeSpec::trial(task, scene, seed, CONTACT_SIGMA);
    let ep = run_source(
        world,
        source,
        &spec,
        &PrimitiveConfig::default(),
        choice,
        true,
    )?;
    let first = format!("frames/{index:06}_first.png");
    if let Some(img) = &ep.first {
        save_png(dir, &first, img)?;
    }
    let last = match &ep.last {
        Some(img) => {
            let rel = format!("frames/{index:06}_last.png");
            save_png(dir, &rel, img)?;
            Some(rel)
        }
        None => None,
    };
    let pts = |v: &[vrb_robot::camera::Pixel]| v.iter().map(|p| [p.u, p.v]).collect::<Vec<_>>();
    let r = Record {
        index,
        seed,
        crop: [ep.crop.x, ep.crop.y, ep.crop.w, ep.crop.h],
        contacts: pts(&ep.affordance.contacts),
        waypoints: pts(&ep.affordance.waypoints),
        contact_index: ep.chosen.as_ref().map(|c| c.contact),
        rotation: ep.chosen.as_ref().map(|c| c.plan.rotation.label.clone()),
        plane: ep.chosen.as_ref().map(|c| c.plane).unwrap_or_default(),
        success: ep.success,
        success_at_grasp: ep.success_at_grasp,
        distance_before: ep.distance_before,
        distance_after: ep.distance_after,
        failure: ep.failure.clone(),
        first,
        last,
        seconds: t0.elapsed().as_secs_f64(),
        change: ep.change,
        goal_distance: None,
        toward_goal: ep.toward_goal(),
        iteration: 0,
        from_fit: false,
        action: None,
        reward: None,
    };
    Ok((r, ep))
}

/// What every collection runs with: task, prior, model, scene and seed.
#[derive(Clone)]
#[allow(missing_docs)]
pub struct Target<'a> {
    pub task: Task,
    pub prior: PriorKind,
    /// The model (every prior but random).
    pub engine: Option<&'a Engine>,
    pub scene: SceneId,
    /// Its name for the header.
    pub scene_name: String,
    /// Collection seed.
    pub seed: u64,
    /// The grasps every plan may use.
    pub grasps: Grasps,
    /// How the detector's box becomes the crop (the world applies it; the
    /// header records it).
    pub crop: CropRule,
    /// The model's trajectories' length (none: as predicted).
    pub travel: Option<Travel>,
    /// The model's [`model_id`], recorded in the header of the priors
    /// that use it.
    pub model: Option<String>,
}

/// A model file's identity for a collection's header: its name and the
/// CRC-32 of its bytes, so a folder is not resumed with another model.
pub fn model_id(path: &Path) -> Result<String, CollectError> {
    let bytes = std::fs::read(path).map_err(|e| io(path, e))?;
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let crc = vrb_core::model::load::CRC32.checksum(&bytes);
    Ok(format!("{name} crc32 {crc:08x}"))
}

impl Target<'static> {
    /// `prior` on `task` in the default scene with every grasp, no model
    /// (set `engine` for the priors that need one).
    pub fn new(task: Task, prior: PriorKind, seed: u64) -> Self {
        Target {
            task,
            prior,
            engine: None,
            scene: SceneId::Default,
            scene_name: SceneId::Default.name(),
            seed,
            grasps: Grasps::All,
            crop: CropRule::Box,
            travel: None,
            model: None,
        }
    }
}

impl Target<'_> {
    /// How plans are chosen: for handles, with this target's grasps.
    pub fn choice(&self) -> Choice {
        Choice::handles_with(self.grasps)
    }

    /// The folder's header, for the loop `paradigm` names (none: paradigm A).
    pub fn header(&self, paradigm: Option<String>) -> Header {
        Header {
            version: VERSION,
            task: self.task.name().to_string(),
            prior: self.prior.name().to_string(),
            scene: self.scene_name.clone(),
            seed: self.seed,
            grasps: self.grasps,
            crop: self.crop,
            travel: self.travel,
            model: self.model.clone().filter(|_| self.prior.needs_model()),
            paradigm,
        }
    }

    /// The prior as an episode source.
    pub fn prior_source(&self) -> Source<'_> {
        Source::Prior {
            kind: self.prior,
            engine: self.engine,
            travel: self.travel,
        }
    }
}

/// What to collect.
pub struct CollectPlan<'a> {
    /// Task, prior, model, scene, seed.
    pub target: Target<'a>,
    /// Episodes wanted in total (those already there count).
    pub episodes: u64,
}

/// Where shard `s` of the collection in `dir` is collected.
pub fn shard_dir(dir: &Path, s: Shard) -> PathBuf {
    dir.join("shards").join(s.tag())
}

/// Moves what the shards under `dir/shards/` hold past `records` into the
/// collection itself (frames copied, lines appended in index order), as
/// long as the indices follow on: the union of the shards of one seed is
/// the collection an unsharded run makes.
fn merge_shards(
    dir: &Path,
    header: &Header,
    records: &mut Vec<Record>,
    episodes: u64,
) -> Result<(), CollectError> {
    let root = dir.join("shards");
    let Ok(entries) = std::fs::read_dir(&root) else {
        return Ok(());
    };
    let mut found = std::collections::BTreeMap::new();
    for e in entries {
        let e = e.map_err(|e| io(&root, e))?;
        let Some(s) = e.file_name().to_str().and_then(Shard::from_tag) else {
            continue;
        };
        for r in open_shard(&e.path(), header, s)? {
            found.insert(r.index, (e.path(), r));
        }
    }
    while (records.len() as u64) < episodes {
        let Some((from, r)) = found.remove(&(records.len() as u64)) else {
            break;
        };
        for rel in std::iter::once(&r.first).chain(r.last.as_ref()) {
            let (src, dst) = (from.join(rel), dir.join(rel));
            let bytes = std::fs::read(&src).map_err(|e| io(&src, e))?;
            vrb_durable::write_atomic(&dst, &bytes).map_err(|e| io(&dst, e))?;
        }
        append(dir, &r)?;
        records.push(r);
    }
    Ok(())
}

/// Runs and appends the episodes `indices` (seeded by index) to the
/// collection in `dir` that holds `records`.
fn collect_into(
    dir: &Path,
    world: &mut SimWorld,
    t: &Target,
    indices: &[u64],
    records: &mut Vec<Record>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<(), CollectError> {
    let choice = t.choice();
    let total = (records.len() + indices.len()) as u64;
    progress(records.len() as u64, total);
    for &index in indices {
        let seed = episode_seed(t.seed, index);
        let source = t.prior_source();
        let (r, _) = run_recorded(dir, world, index, seed, t.task, t.scene, &source, &choice)?;
        append(dir, &r)?;
        records.push(r);
        progress(records.len() as u64, total);
    }
    Ok(())
}

/// Collects shard `shard` of the episodes `0..plan.episodes` (those whose
/// index it holds) into [`shard_dir`]; a later [`collect`] of the same
/// folder merges the shards. Returns the shard's records.
pub fn collect_shard(
    dir: &Path,
    world: &mut SimWorld,
    plan: &CollectPlan,
    shard: Shard,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Vec<Record>, CollectError> {
    let t = &plan.target;
    let sd = shard_dir(dir, shard);
    let mut records = open_shard(&sd, &t.header(None), shard)?;
    let mine: Vec<u64> = (0..plan.episodes)
        .filter(|&i| shard.contains_index(i))
        .collect();
    let rest = mine[records.len().min(mine.len())..].to_vec();
    collect_into(&sd, world, t, &rest, &mut records, progress)?;
    Ok(records)
}

/// Collects until the folder holds `plan.episodes` episodes (first taking
/// in what its shards collected); calls `progress(done, total)` after each.
/// Returns every record.
pub fn collect(
    dir: &Path,
    world: &mut SimWorld,
    plan: &CollectPlan,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Vec<Record>, CollectError> {
    let t = &plan.target;
    let header = t.header(None);
    let mut records = open(dir, &header)?;
    merge_shards(dir, &header, &mut records, plan.episodes)?;
    let rest: Vec<u64> = (records.len() as u64..plan.episodes).collect();
    collect_into(dir, world, t, &rest, &mut records, progress)?;
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            version: VERSION,
            task: "light".into(),
            prior: "random".into(),
            scene: "default".into(),
            seed: 7,
            grasps: Grasps::All,
            crop: CropRule::Box,
            travel: None,
            model: None,
            paradigm: None,
        }
    }

    fn record(i: u64) -> Record {
        Record {
            index: i,
            seed: episode_seed(7, i),
            crop: [0, 0, 150, 150],
            contacts: vec![[1.0, 2.0]],
            waypoints: vec![[1.0, 2.0]],
            contact_index: Some(0),
            rotation: Some("joint5 0 deg, joint6 0 deg".into()),
            plane: TrajectoryPlane::Horizontal,
            success: i.is_multiple_of(2),
            success_at_grasp: None,
            distance_before: 1.0,
            distance_after: 0.5,
            failure: None,
            first: format!("frames/{i:06}_first.png"),
            last: None,
            seconds: 0.1,
            change: Some(0.25),
            goal_distance: None,
            toward_goal: None,
            iteration: 1,
            from_fit: true,
            action: None,
            reward: None,
        }
    }

    #[test]
    fn a_partial_line_is_cut_and_other_settings_are_refused() {
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().join("dir");
        assert!(open(&dir, &header()).unwrap().is_empty());
        append(&dir, &record(0)).unwrap();
        append(&dir, &record(1)).unwrap();
        // An interrupted third append.
        let ep = dir.join("episodes.jsonl");
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new().append(true).open(&ep).unwrap();
        f.write_all(b"{\"index\": 2, \"seed\"").unwrap();
        drop(f);
        let got = open(&dir, &header()).unwrap();
        assert_eq!(got, vec![record(0), record(1)]);
        assert!(std::fs::read_to_string(&ep).unwrap().ends_with("}\n"));
        // Another prior in the same folder is refused by field.
        let mut h = header();
        h.prior = "vrb".into();
        let e = open(&dir, &h).unwrap_err().to_string();
        assert!(
            e.contains("prior `random`") && e.contains("collection.json"),
            "{e}"
        );
        // A gap in the indices is named by line.
        append(&dir, &record(5)).unwrap();
        let e = open(&dir, &header()).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("episode 5"), "{e}");
    }

    #[test]
    fn a_collection_as_predicted_refuses_a_set_trajectory_length_and_keeps_its_header() {
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().join("dir");
        open(&dir, &header()).unwrap();
        // As predicted, the header has no `travel`: older collections read the same.
        let text = std::fs::read_to_string(dir.join("collection.json")).unwrap();
        assert!(!text.contains("travel"), "{text}");
        let mut h = header();
        h.travel = Some(Travel::new(0.22).unwrap());
        let e = open(&dir, &h).unwrap_err().to_string();
        assert!(e.contains("travel `predicted`, not `0.22`"), "{e}");
        // One ulp off, as a float may come back through JSON: the same travel.
        let mut close = h.clone();
        close.travel = Some(Travel::new(f64::from_bits(0.22f64.to_bits() + 1)).unwrap());
        let other = dir_guard.path().join("set");
        open(&other, &h).unwrap();
        assert!(open(&other, &h).unwrap().is_empty());
        assert!(open(&other, &close).unwrap().is_empty());
        assert!(open(&other, &header()).is_err());
        close.travel = Some(Travel::new(0.2201).unwrap());
        let e = open(&other, &close).unwrap_err().to_string();
        assert!(e.contains("travel `0.22`, not `0.2201`"), "{e}");
    }

    #[test]
    fn a_collection_refuses_another_model_and_the_random_prior_records_none() {
        let dir_guard = tempfile::tempdir().unwrap();
        let a = dir_guard.path().join("a.vrbq");
        std::fs::write(&a, b"one model").unwrap();
        let b = dir_guard.path().join("b.vrbq");
        std::fs::write(&b, b"another model").unwrap();
        let (ia, ib) = (model_id(&a).unwrap(), model_id(&b).unwrap());
        assert!(ia.starts_with("a.vrbq crc32 ") && ia != ib, "{ia} {ib}");
        assert!(model_id(&dir_guard.path().join("none.vrbq")).is_err());
        let vrb = |model: &str| Target {
            model: Some(model.to_string()),
            ..Target::new(Task::Light, PriorKind::Vrb, 7)
        };
        let dir = dir_guard.path().join("c");
        open(&dir, &vrb(&ia).header(None)).unwrap();
        let e = open(&dir, &vrb(&ib).header(None)).unwrap_err().to_string();
        assert!(e.contains(&format!("model `{ia}`, not `{ib}`")), "{e}");
        assert!(open(&dir, &vrb(&ia).header(None)).unwrap().is_empty());
        // A header from before the field resumes with any model.
        let mut old = vrb(&ia).header(None);
        old.model = None;
        let dir = dir_guard.path().join("old");
        open(&dir, &old).unwrap();
        open(&dir, &vrb(&ib).header(None)).unwrap();
        // The random prior uses no model: its collections do not name one.
        let random = Target {
            model: Some(ia.clone()),
            ..Target::new(Task::Light, PriorKind::Random, 7)
        };
        assert_eq!(random.header(None).model, None);
    }

    #[test]
    fn a_version_2_collection_is_refused_by_its_version() {
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().join("old");
        assert!(open(&dir, &header()).unwrap().is_empty());
        // What version 2 wrote: the same header without the crop rule.
        let hp = dir.join("collection.json");
        let mut old: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&hp).unwrap()).unwrap();
        old.as_object_mut().unwrap().remove("crop");
        old["version"] = 2.into();
        std::fs::write(&hp, old.to_string()).unwrap();
        let e = open(&dir, &header()).unwrap_err().to_string();
        assert!(
            e.contains("(version 2)") && e.contains(&format!("(version {VERSION})")),
            "{e}"
        );
        assert!(e.contains("collection.json"), "{e}");
    }

    #[test]
    fn shards_merge_into_one_collection_in_index_order() {
        let base = tempfile::tempdir().unwrap();
        let dir = base.path().join("c");
        let h = header();
        for s in [0u32, 1] {
            let shard = Shard { index: s, count: 2 };
            let sd = shard_dir(&dir, shard);
            assert!(open_shard(&sd, &h, shard).unwrap().is_empty());
            for i in [s as u64, s as u64 + 2] {
                let r = record(i);
                std::fs::write(sd.join(&r.first), format!("frame {i}")).unwrap();
                append(&sd, &r).unwrap();
            }
            // A shard's lines are its own indices: another stride is refused.
            let wrong = Shard {
                index: 1 - s,
                count: 2,
            };
            assert!(
                open_shard(&sd, &h, wrong)
                    .unwrap_err()
                    .to_string()
                    .contains("expected")
            );
        }
        let mut records = open(&dir, &h).unwrap();
        merge_shards(&dir, &h, &mut records, 3).unwrap();
        assert_eq!(records, vec![record(0), record(1), record(2)]);
        assert_eq!(
            std::fs::read_to_string(dir.join(&record(1).first)).unwrap(),
            "frame 1"
        );
        // Merging again takes the rest, once.
        let mut again = open(&dir, &h).unwrap();
        merge_shards(&dir, &h, &mut again, 10).unwrap();
        assert_eq!(again.len(), 4);
        assert_eq!(open(&dir, &h).unwrap(), again);
    }

    #[test]
    fn episode_seeds_differ_and_repeat() {
        assert_eq!(episode_seed(1, 5), episode_seed(1, 5));
        assert_ne!(episode_seed(1, 5), episode_seed(1, 6));
        assert_ne!(episode_seed(1, 5), episode_seed(2, 5));
    }
}
