//! `vrb-host sim ...`, `fixtures human-videos`, `bench sim-speed`: argument
//! parsing and wiring around vrb-sim.

use anyhow::Context;
use std::path::PathBuf;

use clap::Subcommand;
use vrb_sim::snapshot::SnapshotSpec;
use vrb_sim::{SceneId, Task, TrainSeed};

/// The simulator's commands.
#[derive(Subcommand)]
pub enum SimCmd {
    /// Render a named camera of the kitchen (RGB, and depth / robot mask on request).
    Render {
        /// The task whose state to show and report: light, slide-cabinet,
        /// hinge-cabinet, microwave, kettle.
        #[arg(long, default_value = "microwave")]
        task: Task,
        /// RGB output (.png or .jpg).
        #[arg(long)]
        out: PathBuf,
        /// Depth output: 16-bit PNG in millimetres.
        #[arg(long)]
        depth: Option<PathBuf>,
        /// Robot mask output: 8-bit PNG, 255 = robot.
        #[arg(long)]
        mask: Option<PathBuf>,
        /// Training-scene seed (scene variation); default: the shipped scene.
        #[arg(long, conflicts_with = "scene")]
        seed: Option<u64>,
        /// `default`, `heldout` (the evaluation scene) or a seed.
        #[arg(long)]
        scene: Option<SceneId>,
        /// Camera: a rig camera of `fixtures/kitchen/cameras.json` (`left`,
        /// `right`: what `vrb-host run` and the benchmarks look through, at
        /// the rig's image size, the arm at the camera's observation
        /// posture) or a scene camera (front, left_cap, right_cap, ego).
        #[arg(long, default_value = "front")]
        camera: String,
        /// Image width, pixels (scene cameras).
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// Image height, pixels (scene cameras).
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Put the task's joints at its goal first (what success looks like).
        #[arg(long)]
        goal: bool,
        /// Simulated seconds to step the torque-controlled arm before rendering.
        #[arg(long, default_value_t = 0.0)]
        settle: f64,
        /// The kitchen's own visual settings (shadows, reflections, multisampling; slow).
        #[arg(long)]
        full_quality: bool,
        /// Leave the arm out of the picture (what `vrb-host run` looks at).
        #[arg(long)]
        no_robot: bool,
        /// Also write the camera's calibration (intrinsics, pose in the robot
        /// base frame, depth in mm) as the JSON `vrb-host run --camera` reads.
        #[arg(long)]
        calib: Option<PathBuf>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// `fixtures human-videos`.
#[derive(clap::Args)]
pub struct HumanVideosArgs {
    /// Run folder.
    #[arg(long)]
    out: PathBuf,
    /// Number of clips (one video, one action segment each).
    #[arg(long, default_value_t = 10)]
    clips: usize,
    /// Seed of tasks, scenes, motion and detector noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frames per second (EPIC-KITCHENS-100: 50).
    #[arg(long, default_value_t = 50.0)]
    fps: f64,
    /// A fixed JPEG quality (default: drawn per clip, 60-95, as cameras differ).
    #[arg(long)]
    quality: Option<u8>,
    /// Object categories: `train` (all but the held-out ones),
    /// `held-out` (only those, as targets) or `all` (every one).
    #[arg(long, default_value = "train")]
    split: vrb_video::Split,
    /// Render only shard I of N (0-based, by video id); shards share `--out`.
    #[arg(long, default_value = "0/1")]
    shard: vrb_extract::shard::Shard,
    /// Share of clips without contact (idle hands, or a reach that stops
    /// short), 0-1; the extraction should drop them.
    #[arg(long, default_value_t = vrb_video::NO_CONTACT_SHARE)]
    no_contact: f64,
    /// Share of clips whose part moves backwards where people do that
    /// (close what opens, turn off, put back what is taken), 0-1.
    #[arg(long, default_value_t = 0.0)]
    reverse: f64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Synthetic data generators.
#[derive(Subcommand)]
pub enum FixturesCmd {
    /// Egocentric human videos in the EPIC-KITCHENS-100 layout, with 100DOH
    /// detections, annotations and ground truth (resumable).
    HumanVideos(HumanVideosArgs),
    /// Checks a human-video run against the evaluation kitchen: no asset
    /// file with a kitchen file's content, no kitchen task-object body
    /// (exit status 1 when they share one).
    CheckDisjoint {
        /// The run folder (its `assets.json`).
        #[arg(long)]
        run: PathBuf,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// Runs a `sim` command.
pub fn run_sim(cmd: SimCmd) -> anyhow::Result<()> {
    let SimCmd::Render {
        task,
        out,
        depth,
        mask,
        seed,
        scene,
        camera,
        width,
        height,
        goal,
        settle,
        full_quality,
        no_robot,
        calib,
        json,
    } = cmd;
    let spec = SnapshotSpec {
        task,
        scene: seed
            .map(|s| SceneId::Train(TrainSeed(s)))
            .or(scene)
            .unwrap_or(SceneId::Default),
        camera,
        size: (width, height),
        goal,
        settle_s: settle,
        full_quality,
        robot: !no_robot,
        depth: depth.is_some(),
        mask: mask.is_some(),
    };
    let shot = vrb_sim::snapshot::take(&spec)?;
    let files = shot.save(&out, depth.as_deref(), mask.as_deref(), calib.as_deref())?;
    let report = shot.report(&spec, files);
    if json {
        println!("{}", serde_json::json!(report));
    } else {
        print!("{report}");
    }
    Ok(())
}

/// Runs a `fixtures` command.
pub fn run_fixtures(cmd: FixturesCmd) -> anyhow::Result<()> {
    let a = match cmd {
        FixturesCmd::CheckDisjoint { run, json } => return check_disjoint(&run, json),
        FixturesCmd::HumanVideos(a) => a,
    };
    let (out, clips, json) = (a.out, a.clips, a.json);
    let cfg = vrb_video::HumanVideoConfig {
        clips,
        seed: a.seed,
        fps: a.fps,
        split: a.split,
        shard: a.shard,
        jpeg_quality: a.quality,
        no_contact: a.no_contact,
        reverse: a.reverse,
    };
    let pb = crate::progress::bar(clips as u64, "human-videos", "");
    let s = vrb_video::generate(&out, &cfg, &mut |p| {
        pb.set_length(p.total as u64);
        pb.set_position(p.done as u64);
        pb.set_message(format!("videos, {} frames rendered", p.frames));
    })?;
    pb.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        let paths = vrb_video::RunPaths { root: out.clone() };
        println!("{}: {s}", out.display());
        println!("  frames       {}", paths.frames_root().display());
        println!("  detections   {}", paths.detections_root().display());
        println!("  annotations  {}", paths.annotations().display());
        println!("  ground truth {}", paths.truth().display());
        println!("  assets       {}", paths.assets().display());
    }
    Ok(())
}

/// `fixtures check-disjoint`.
fn check_disjoint(run: &std::path::Path, json: bool) -> anyhow::Result<()> {
    let paths = vrb_video::RunPaths {
        root: run.to_path_buf(),
    };
    let file = paths.assets();
    let text = std::fs::read_to_string(&file).with_context(|| format!("{}", file.display()))?;
    let assets: vrb_video::RunAssets =
        serde_json::from_str(&text).with_context(|| format!("{}", file.display()))?;
    let r = vrb_video::disjoint::check(
        &assets,
        &vrb_video::assets_dir(),
        &vrb_sim::assets::assets_dir(),
    )?;
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{r}");
    }
    if r.disjoint() {
        Ok(())
    } else {
        Err(anyhow::anyhow!(
            "{}: the human videos share assets with the evaluation kitchen",
            run.display()
        ))
    }
}

/// `bench sim-speed`: the simulator's steps and renders per second.
pub fn bench_sim_speed(scale: f64, json: bool) -> anyhow::Result<()> {
    let b = vrb_sim::bench::sim_speed(scale, &|s| eprintln!("[bench sim-speed] {s}"))?;
    eprintln!("[bench sim-speed] human-video generator");
    let clips = (2.0 * scale.clamp(0.05, 100.0)).ceil() as usize;
    let generator_fps = vrb_video::bench::generator_fps(clips)?;
    if json {
        let mut v = serde_json::to_value(&b)?;
        v["generator_fps"] = serde_json::json!(generator_fps);
        println!("{v}");
    } else {
        println!("bench sim-speed (Franka Kitchen, MuJoCo 3.17.0, 1 kHz, one thread)");
        println!(
            "  physics            {:10.0} steps/s ({:.1}x real time)",
            b.physics_steps_per_s, b.physics_realtime_factor
        );
        println!(
            "  physics + control  {:10.0} steps/s",
            b.control_steps_per_s
        );
        println!(
            "  env steps          {:10.1} /s ({} control cycles + one 128x128 RGB-D render, {:.1} ms)",
            b.env_steps_per_s,
            vrb_sim::bench::CYCLES_PER_ENV_STEP,
            b.render_128_ms
        );
        println!(
            "  human-video frames {:10.1} /s (456x256: scene, render, camera pipeline, detections, JPEG)",
            generator_fps
        );
    }
    Ok(())
}
