//! vrb-video: the human-video source of the data path. Synthetic egocentric
//! videos of a person using articulated things, in the EPIC-KITCHENS-100
//! layout, rendered in rooms that share no object, mesh or texture with the
//! Franka Kitchen the robot is evaluated in: third-party objects
//! (metaworld) and procedural furniture under photographic textures
//! (robosuite), a jointed hand of either side, a head camera that looks
//! around, and a camera pipeline (exposure, blur, noise, JPEG).
//!
//! Written per run folder `OUT`:
//! - `OUT/EPIC-KITCHENS/PXX/rgb_frames/PXX_YY/frame_0000000001.jpg` (456 x 256),
//! - `OUT/hand-objects/PXX/PXX_YY.pkl`: 100DOH-style detections,
//! - `OUT/annotations/EPIC_100_train.csv`: one action segment per video,
//! - `OUT/ground_truth.jsonl`: the true contact points, hand trajectory and
//!   camera motion of each segment,
//! - `OUT/assets.json`: the assets each clip's scene loaded.
//!
//! A video is finished when its record under `OUT/.vrb-gen/` exists; a rerun
//! skips finished videos (resume), and `--shard I/N` renders only the videos
//! whose id hashes to shard I, so N machines fill one folder together.

pub mod bench;
pub mod clip;
pub mod detector;
pub mod disjoint;
pub mod furniture;
pub mod hand;
pub mod libero;
pub mod metaworld;
pub mod motion;
pub mod part;
pub mod scene;
pub mod truth;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use vrb_epic::annotations::Annotation;
use vrb_epic::layout::VideoId;
use vrb_epic::truth::SegmentTruth;
use vrb_epic::{FRAME_HEIGHT, FRAME_WIDTH};
use vrb_extract::shard::Shard;
use vrb_sim::{Renderer, SimError};

pub use scene::Split;

use crate::clip::{ClipJob, draw_target, render_clip};
use crate::scene::{Scene, SceneAssets, draw_layout};

/// Environment variable that points at the video world's assets
/// (`make setup` fills `.deps/videoworld`).
pub const ASSETS_ENV: &str = "VRB_VIDEO_ASSETS";

/// Where the video world's assets are: `$VRB_VIDEO_ASSETS` at run time, else
/// the folder `make setup` filled when this crate was built.
pub fn assets_dir() -> PathBuf {
    std::env::var_os(ASSETS_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("VRB_VIDEO_ASSETS")))
}

/// Frames-root folder name inside a run folder.
pub const FRAMES_DIR: &str = "EPIC-KITCHENS";
/// Detections-root folder name inside a run folder.
pub const DETECTIONS_DIR: &str = "hand-objects";
/// The annotation file inside a run folder.
pub const ANNOTATIONS_FILE: &str = "annotations/EPIC_100_train.csv";
/// The ground-truth file inside a run folder.
pub const TRUTH_FILE: &str = "ground_truth.jsonl";
/// The per-clip asset list inside a run folder.
pub const ASSETS_FILE: &str = "assets.json";
const RECORDS_DIR: &str = ".vrb-gen";
/// Clips rendered in one compiled scene (each with its own target, stance,
/// hands, colours and lighting gain).
pub const CLIPS_PER_SCENE: usize = 6;

/// How many videos, from which seed, at what frame rate.
#[derive(Clone, Debug)]
pub struct HumanVideoConfig {
    /// Number of clips (one video with one action segment each).
    pub clips: usize,
    /// Seed of everything: scenes, motion, detector noise.
    pub seed: u64,
    /// Frames per second (EPIC-KITCHENS-100: 50).
    pub fps: f64,
    /// Which object categories (training, or the held-out split).
    pub split: Split,
    /// Which clips this process renders.
    pub shard: Shard,
    /// A fixed JPEG quality for every clip (else drawn per clip, 60-95).
    pub jpeg_quality: Option<u8>,
    /// Share of clips without contact (idle hands or a missed reach), 0-1.
    pub no_contact: f64,
    /// Share of clips whose part moves backwards where people do that
    /// (close, turn off, put back: [`part::Part::reverse_verb`]), 0-1.
    pub reverse: f64,
}

/// The default share of clips without contact: EPIC's segments include
/// hands that never touch what the narration names, and the extraction
/// must drop them.
pub const NO_CONTACT_SHARE: f64 = 0.1;

impl Default for HumanVideoConfig {
    fn default() -> Self {
        Self {
            clips: 10,
            seed: 0,
            fps: 50.0,
            split: Split::Train,
            shard: Shard::ALL,
            jpeg_quality: None,
            no_contact: NO_CONTACT_SHARE,
            reverse: 0.0,
        }
    }
}

/// The paths of a run folder.
#[derive(Clone, Debug)]
pub struct RunPaths {
    /// The run folder.
    pub root: PathBuf,
}

impl RunPaths {
    /// The EPIC frames root (`--frames` of the extraction).
    pub fn frames_root(&self) -> PathBuf {
        self.root.join(FRAMES_DIR)
    }
    /// The detections root (`--detections`).
    pub fn detections_root(&self) -> PathBuf {
        self.root.join(DETECTIONS_DIR)
    }
    /// The annotations CSV (`--annotations`).
    pub fn annotations(&self) -> PathBuf {
        self.root.join(ANNOTATIONS_FILE)
    }
    /// The ground truth.
    pub fn truth(&self) -> PathBuf {
        self.root.join(TRUTH_FILE)
    }
    /// The per-clip assets.
    pub fn assets(&self) -> PathBuf {
        self.root.join(ASSETS_FILE)
    }
}

/// Which scene and target a clip used.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[allow(missing_docs)]
pub struct ClipUse {
    pub video_id: String,
    /// The scene's index in the run.
    pub scene: usize,
    /// The target's category.
    pub target: String,
    /// The target's source (`metaworld` or `procedural`).
    pub source: String,
    /// Whether the hand touched it.
    pub outcome: vrb_epic::truth::Outcome,
    /// Whether its part moved backwards (absent in records written before
    /// reversals existed: false).
    #[serde(default)]
    pub reversed: bool,
}

/// The assets of a run: per scene, and which scene each clip used.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunAssets {
    /// Per scene index, what it loaded.
    pub scenes: BTreeMap<usize, SceneAssets>,
    /// Per clip.
    pub clips: Vec<ClipUse>,
}

/// What a run produced.
#[derive(Clone, Debug, Default, Serialize)]
pub struct GenerateSummary {
    /// Videos in the run.
    pub videos: usize,
    /// Videos of this shard.
    pub in_shard: usize,
    /// Videos generated by this call (the rest were already finished).
    pub generated: usize,
    /// Videos of other shards not yet finished (the run's files are written
    /// once this is 0).
    pub waiting_for_other_shards: usize,
    /// Frames rendered by this call.
    pub frames: u64,
    /// Seconds spent by this call.
    pub seconds: f64,
    /// Target categories and their clip counts.
    pub targets: BTreeMap<String, usize>,
    /// Clips per outcome (`contact`, `idle`, `missed`).
    pub outcomes: BTreeMap<String, usize>,
    /// The assets each clip's scene loaded (also in `OUT/assets.json`).
    pub assets: RunAssets,
}

impl std::fmt::Display for GenerateSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let fps = if self.seconds > 0.0 {
            self.frames as f64 / self.seconds
        } else {
            0.0
        };
        writeln!(
            f,
            "{} videos ({} in this shard, {} generated now, {} frames, {fps:.1} frames/s)",
            self.videos, self.in_shard, self.generated, self.frames
        )?;
        if self.waiting_for_other_shards > 0 {
            writeln!(
                f,
                "  waiting for {} videos of other shards: the run's files are written by the last shard",
                self.waiting_for_other_shards
            )?;
        }
        let files: std::collections::BTreeSet<&String> =
            self.assets.scenes.values().flat_map(|s| &s.files).collect();
        writeln!(
            f,
            "  {} scenes, {} distinct asset files",
            self.assets.scenes.len(),
            files.len()
        )?;
        writeln!(f, "  targets: {}", counts(&self.targets))?;
        write!(f, "  outcomes: {}", counts(&self.outcomes))
    }
}

/// `a 3, b 1`.
fn counts(m: &BTreeMap<String, usize>) -> String {
    let parts: Vec<String> = m.iter().map(|(k, n)| format!("{k} {n}")).collect();
    parts.join(", ")
}

/// Progress of a run: videos of this shard done (before or now) of all.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Videos finished.
    pub done: usize,
    /// Videos in this shard.
    pub total: usize,
    /// Frames rendered by this call so far.
    pub frames: u64,
}

/// The record of a finished video.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct VideoRecord {
    annotation: Annotation,
    truth: SegmentTruth,
    clip: ClipUse,
    assets: SceneAssets,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::io(path, source)
}

fn rng(seed: u64, stream: u64, what: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed ^ (what << 48));
    r.set_stream(stream);
    r
}

/// The video id of clip `i`: four videos per participant.
pub fn video_of_clip(i: usize) -> VideoId {
    VideoId::new(1 + (i / 4) as u16, 1 + (i % 4) as u16)
}

fn check(cfg: &HumanVideoConfig) -> Result<(), SimError> {
    if cfg.clips == 0 || cfg.clips > 4 * 99 * 99 {
        return Err(SimError::Input(format!(
            "--clips {}: must be 1..={}",
            cfg.clips,
            4 * 99 * 99
        )));
    }
    if !(1.0..=120.0).contains(&cfg.fps) {
        return Err(SimError::Input(format!(
            "--fps {}: must be 1..=120",
            cfg.fps
        )));
    }
    if let Some(q) = cfg.jpeg_quality
        && !(1..=100).contains(&q)
    {
        return Err(SimError::Input(format!("--quality {q}: must be 1..=100")));
    }
    for (flag, v) in [("--no-contact", cfg.no_contact), ("--reverse", cfg.reverse)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(SimError::Input(format!("{flag} {v}: must be 0..=1")));
        }
    }
    Ok(())
}

/// A compiled scene with its renderer.
struct Live {
    index: usize,
    seed: u64,
    scene: Scene,
    renderer: Renderer,
}

/// The scene of index `i`: drawn until it holds a target the split allows.
fn build_scene(cfg: &HumanVideoConfig, root: &Path, i: usize) -> Result<Live, SimError> {
    for attempt in 0..64u64 {
        let seed = cfg.seed ^ ((i as u64) << 20) ^ (attempt << 40);
        let mut r = rng(seed, i as u64, 3);
        let layout = draw_layout(&mut r, root, cfg.split)?;
        if !layout.parts.iter().any(|p| cfg.split.targets(p.kind)) {
            continue;
        }
        let scene = Scene::compile(layout, root)?;
        let renderer = Renderer::for_model(&scene.model, FRAME_WIDTH, FRAME_HEIGHT)?;
        return Ok(Live {
            index: i,
            seed,
            scene,
            renderer,
        });
    }
    Err(SimError::Input(format!(
        "scene {i}: no layout with a target of the {:?} split in 64 draws",
        cfg.split
    )))
}

fn fingerprint(cfg: &HumanVideoConfig) -> String {
    let fp = format!(
        "world=elsewhere-v2 seed={} fps={} split={:?} q={:?} no_contact={}",
        cfg.seed, cfg.fps, cfg.split, cfg.jpeg_quality, cfg.no_contact
    );
    // Runs without reversals keep the records they wrote before it existed.
    match cfg.reverse > 0.0 {
        true => format!("{fp} reverse={}", cfg.reverse),
        false => fp,
    }
}

fn read_record(path: &Path, fp: &str) -> Option<VideoRecord> {
    let text = std::fs::read_to_string(path).ok()?;
    let (f, rec) = serde_json::from_str::<(String, VideoRecord)>(&text).ok()?;
    (f == fp).then_some(rec)
}

/// Renders one clip into the run folder and returns its record.
fn make_clip(
    live: &mut Live,
    cfg: &HumanVideoConfig,
    paths: &RunPaths,
    clip: usize,
) -> Result<(VideoRecord, u64), SimError> {
    let video = video_of_clip(clip);
    let mut r = rng(cfg.seed, clip as u64, 1);
    let mut plan = motion::draw(&mut r);
    motion::draw_outcome(
        &mut rng(cfg.seed, clip as u64, 4),
        cfg.no_contact,
        &mut plan,
    );
    if let Some(q) = cfg.jpeg_quality {
        plan.look.jpeg_quality = q;
    }
    let split = cfg.split;
    let target = draw_target(&live.scene, &mut r, &|k| split.targets(k))
        .ok_or_else(|| SimError::Input(format!("clip {clip}: its scene has no target")))?;
    let reversible = live.scene.parts[target].part.reverse_verb().is_some();
    motion::draw_reversal(
        &mut rng(cfg.seed, clip as u64, 5),
        cfg.reverse,
        reversible,
        &mut plan,
    );
    let tmp = video
        .frames_dir(&paths.frames_root())
        .with_extension("partial");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let job = ClipJob {
        video: video.clone(),
        plan: &plan,
        target,
        fps: cfg.fps,
        frames_dir: &tmp,
    };
    let out = render_clip(&mut live.scene, &mut live.renderer, &job, live.seed)?;
    let final_dir = video.frames_dir(&paths.frames_root());
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).map_err(io(&final_dir))?;
    }
    std::fs::rename(&tmp, &final_dir).map_err(io(&final_dir))?;
    let pkl = video.detections_path(&paths.detections_root());
    vrb_epic::detections::write_pickle(&pkl, &out.detections)?;
    let part = &live.scene.parts[target].part;
    let source = part.source.name();
    let frames = out.detections.len() as u64;
    let rec = VideoRecord {
        annotation: out.annotation,
        truth: out.truth,
        clip: ClipUse {
            video_id: video.to_string(),
            scene: live.index,
            target: part.kind.into(),
            source: source.into(),
            outcome: plan.outcome,
            reversed: plan.reversed,
        },
        assets: live.scene.assets.clone(),
    };
    Ok((rec, frames))
}

/// Generates (or finishes) this shard's videos of a run folder; once every
/// video of the run is finished, writes the run's annotation, truth and
/// asset files.
pub fn generate(
    out: &Path,
    cfg: &HumanVideoConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<GenerateSummary, SimError> {
    check(cfg)?;
    let root = assets_dir();
    let paths = RunPaths {
        root: out.to_path_buf(),
    };
    let records = out.join(RECORDS_DIR);
    std::fs::create_dir_all(&records).map_err(io(&records))?;
    let t0 = std::time::Instant::now();
    let fp = fingerprint(cfg);
    let mine: Vec<usize> = (0..cfg.clips)
        .filter(|c| cfg.shard.contains(&video_of_clip(*c).to_string()))
        .collect();
    let mut summary = GenerateSummary {
        videos: cfg.clips,
        in_shard: mine.len(),
        ..Default::default()
    };
    let mut live: Option<Live> = None;
    for (done, &clip) in mine.iter().enumerate() {
        let rec_path = records.join(format!("{}.json", video_of_clip(clip)));
        if read_record(&rec_path, &fp).is_none() {
            let scene = clip / CLIPS_PER_SCENE;
            if live.as_ref().is_none_or(|l| l.index != scene) {
                // The old scene's renderer goes before the new one's starts.
                drop(live.take());
                live = Some(build_scene(cfg, &root, scene)?);
            }
            let Some(l) = live.as_mut() else {
                unreachable!()
            };
            let (rec, frames) = make_clip(l, cfg, &paths, clip)?;
            let text =
                serde_json::to_string(&(&fp, &rec)).map_err(|e| SimError::Input(e.to_string()))?;
            vrb_epic::write_atomic(&rec_path, text.as_bytes())?;
            summary.generated += 1;
            summary.frames += frames;
        }
        progress(Progress {
            done: done + 1,
            total: mine.len(),
            frames: summary.frames,
        });
    }
    finish(&paths, cfg, &records, &fp, &mut summary)?;
    summary.seconds = t0.elapsed().as_secs_f64();
    Ok(summary)
}

/// Writes the run's files when every video is finished; else counts the missing.
fn finish(
    paths: &RunPaths,
    cfg: &HumanVideoConfig,
    records: &Path,
    fp: &str,
    summary: &mut GenerateSummary,
) -> Result<(), SimError> {
    let mut all = Vec::with_capacity(cfg.clips);
    for clip in 0..cfg.clips {
        match read_record(&records.join(format!("{}.json", video_of_clip(clip))), fp) {
            Some(r) => all.push(r),
            None => summary.waiting_for_other_shards += 1,
        }
    }
    for r in &all {
        *summary.targets.entry(r.clip.target.clone()).or_default() += 1;
        *summary
            .outcomes
            .entry(r.clip.outcome.name().into())
            .or_default() += 1;
        summary
            .assets
            .scenes
            .entry(r.clip.scene)
            .or_insert_with(|| r.assets.clone());
        summary.assets.clips.push(r.clip.clone());
    }
    if summary.waiting_for_other_shards > 0 {
        return Ok(());
    }
    let annotations: Vec<Annotation> = all.iter().map(|r| r.annotation.clone()).collect();
    vrb_epic::annotations::write_csv(&paths.annotations(), &annotations)?;
    let truths: Vec<SegmentTruth> = all.into_iter().map(|r| r.truth).collect();
    vrb_epic::truth::write_jsonl(&paths.truth(), &truths)?;
    let text = serde_json::to_string_pretty(&summary.assets)
        .map_err(|e| SimError::Input(e.to_string()))?;
    vrb_epic::write_atomic(&paths.assets(), text.as_bytes())?;
    Ok(())
}
