//! `vrb-host extract ...` and `bench extract`: argument parsing and wiring around vrb-extract.

use anyhow::Context;
use std::path::PathBuf;

use clap::{Args, Subcommand};
use vrb_extract::pipeline::{Config, Summary};

/// `extract`: the pipeline, or one of its helpers.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct ExtractCmd {
    #[command(subcommand)]
    sub: Option<ExtractSub>,
    #[command(flatten)]
    run: RunArgs,
}

/// The inputs and settings of an extraction run.
#[derive(Args)]
pub struct RunArgs {
    /// EPIC frames root (holds PXX/rgb_frames/PXX_YY/frame_%010d.jpg).
    #[arg(long)]
    pub(crate) frames: Option<PathBuf>,
    /// 100DOH detections root (holds PXX/PXX_YY.pkl).
    #[arg(long)]
    detections: Option<PathBuf>,
    /// Annotations CSV (EPIC_100_train.csv layout).
    #[arg(long)]
    annotations: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Process shard I of N (by video id), e.g. 3/16.
    #[arg(long, default_value = "0/1")]
    shard: vrb_extract::Shard,
    /// Worker threads (videos in parallel).
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Seconds after contact the waypoints span.
    #[arg(long, default_value_t = 1.0)]
    horizon_s: f64,
    /// Crops per sample.
    #[arg(long, default_value_t = 3)]
    crops: usize,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum ExtractSub {
    /// Join the finished videos of every shard in OUT into labels.jsonl and summary.json.
    Merge {
        /// The shared output folder.
        #[arg(long)]
        out: PathBuf,
        /// Print the summary as one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Score labels against the synthetic videos' ground truth.
    Score {
        /// Labels folder (holds labels.jsonl).
        #[arg(long)]
        labels: PathBuf,
        /// ground_truth.jsonl of the synthetic run.
        #[arg(long)]
        truth: PathBuf,
        /// Also score a model's contacts on every label crop against the
        /// true contact region (`.vrbq` or `.safetensors`): the affordance
        /// quality on these videos (e.g. a held-out object split).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn need(v: Option<PathBuf>, flag: &str) -> anyhow::Result<PathBuf> {
    v.ok_or_else(|| anyhow::anyhow!("extract needs --{flag}"))
}

fn config(a: &RunArgs, out: PathBuf) -> anyhow::Result<Config> {
    let mut c = Config::new(
        need(a.frames.clone(), "frames")?,
        need(a.detections.clone(), "detections")?,
        need(a.annotations.clone(), "annotations")?,
        out,
    );
    c.shard = a.shard;
    if a.workers == 0 || a.workers > 256 {
        anyhow::bail!("--workers {}: must be 1..=256", a.workers);
    }
    c.workers = a.workers;
    if !(0.04..=30.0).contains(&a.horizon_s) {
        anyhow::bail!("--horizon-s {}: must be 0.04..=30", a.horizon_s);
    }
    c.horizon_s = a.horizon_s;
    c.crops = a.crops;
    Ok(c)
}

fn print_summary(s: &Summary, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    println!(
        "{} videos ({} failed), {} segments: {} samples kept",
        s.videos, s.videos_failed, s.segments, s.kept
    );
    for (k, v) in &s.dropped {
        println!("  dropped {k:24} {v}");
    }
    for f in &s.failures {
        println!(
            "  bad input: {} {} {}: {}",
            f.video_id,
            f.segment_id.as_deref().unwrap_or(""),
            f.reason,
            f.file
        );
    }
    let stages: Vec<String> = s
        .stage_s
        .iter()
        .map(|(k, v)| format!("{k} {v:.1}s"))
        .collect();
    println!("  time by stage: {}", stages.join(", "));
    Ok(())
}

/// A model's contacts on every crop of `labels` against the truth.
fn score_model(
    model: &std::path::Path,
    labels: &std::path::Path,
    truth: &std::path::Path,
) -> anyhow::Result<vrb_extract::score::PredictionScore> {
    let engine = vrb_model::predict::Engine::open(model)?;
    let mut predict = |crop: &std::path::Path| {
        let bad = |e: vrb_model::TrainError| {
            vrb_extract::ExtractError::from(vrb_durable::FileError::format(crop, e.to_string()))
        };
        let img = vrb_model::predict::read_image(crop).map_err(bad)?;
        let p = vrb_model::predict::predict(&engine, &img, None).map_err(bad)?;
        Ok(p.contacts
            .iter()
            .map(|c| [c[0] as f64, c[1] as f64])
            .collect())
    };
    Ok(vrb_extract::score::score_predictions(
        labels,
        truth,
        &mut predict,
    )?)
}

/// Runs an `extract` command.
pub fn run(cmd: ExtractCmd) -> anyhow::Result<()> {
    match cmd.sub {
        Some(ExtractSub::Merge { out, json }) => {
            let s = vrb_extract::pipeline::merge(&out)?;
            print_summary(&s, json)
        }
        Some(ExtractSub::Score {
            labels,
            truth,
            model,
            json,
        }) => {
            let mut s = vrb_extract::score::score(&labels, &truth)?;
            if let Some(m) = model {
                s.model = Some(score_model(&m, &labels, &truth)?);
            }
            crate::output::emit(&s, json)
        }
        None => {
            let out = need(cmd.run.out.clone(), "out")?;
            let cfg = config(&cmd.run, out)?;
            let pb = crate::progress::bar(0, "extract", "videos");
            let s = vrb_extract::pipeline::run(&cfg, &|p| {
                pb.set_length(p.total as u64);
                pb.set_position(p.done as u64);
                pb.set_message(format!("{} samples", p.kept));
            })?;
            pb.finish_and_clear();
            print_summary(&s, cmd.run.json)
        }
    }
}

/// `bench extract`: the whole pipeline's frames/s and the homography stage's pairs/s per core.
pub fn bench(a: RunArgs) -> anyhow::Result<()> {
    // Removed when the guard drops, whatever happens.
    let guard = tempfile::Builder::new()
        .prefix("vrb-bench-extract-")
        .tempdir()
        .with_context(|| std::env::temp_dir().display().to_string())?;
    let cfg = config(&a, guard.path().join("out"))?;
    let t = std::time::Instant::now();
    let s = vrb_extract::pipeline::run(&cfg, &|_| {});
    let wall = t.elapsed().as_secs_f64();
    let s = s?;
    let stage = |k: &str| s.stage_s.get(k).copied().unwrap_or(0.0);
    let h_s = stage("features") + stage("homography");
    let report = serde_json::json!({
        "frames_per_s": s.frames_decoded as f64 / wall,
        "homography_pairs_per_s_per_core": if h_s > 0.0 { s.homography_pairs as f64 / h_s } else { 0.0 },
        "frames_decoded": s.frames_decoded,
        "homography_pairs": s.homography_pairs,
        "workers": cfg.workers,
        "wall_s": wall,
        "stage_s": s.stage_s,
        "kept": s.kept,
        "segments": s.segments,
    });
    if a.json {
        println!("{report}");
    } else {
        println!(
            "bench extract ({} workers, {} segments, {} kept)",
            cfg.workers, s.segments, s.kept
        );
        println!(
            "  whole pipeline   {:8.1} frames/s ({} frames in {:.1} s)",
            report["frames_per_s"].as_f64().unwrap_or(0.0),
            s.frames_decoded,
            wall
        );
        println!(
            "  homography stage {:8.1} pairs/s per core (features + matching + RANSAC)",
            report["homography_pairs_per_s_per_core"]
                .as_f64()
                .unwrap_or(0.0)
        );
        let stages: Vec<String> = s
            .stage_s
            .iter()
            .map(|(k, v)| format!("{k} {v:.2}s"))
            .collect();
        println!("  core-seconds by stage: {}", stages.join(", "));
    }
    Ok(())
}
