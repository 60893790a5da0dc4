//! `vrb-host train`: argument parsing and wiring around vrb-model's trainer.

use anyhow::Context;
use std::path::PathBuf;

use clap::Args;
use vrb_model::train::data::{self, SubCrop};
use vrb_model::train::{TrainConfig, train};

/// Train the affordance network on extracted labels.
#[derive(Args)]
pub struct TrainArgs {
    /// Labels folder (an extraction's output: labels.jsonl and crops/).
    #[arg(long)]
    data: PathBuf,
    /// Network configuration.
    #[arg(long, value_enum, default_value = "tiny")]
    config: ConfigChoice,
    /// Run folder: checkpoint/, metrics.jsonl.
    #[arg(long)]
    out: PathBuf,
    /// Epochs in all.
    #[arg(long, default_value_t = 10)]
    epochs: usize,
    /// Batch size.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Initial learning rate (cosine schedule to 0).
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Seed of the split, batches, augmentation and initial weights.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// With `--sub-crop keep-contacts`: the smallest random sub-crop, as a
    /// fraction of the crop's side (0.85: the crop's own scale, give or
    /// take; 0.35: objects up to three times larger than in the videos).
    #[arg(long)]
    zoom_min: Option<f32>,
    /// How augmentation draws its sub-crop: `uniform` (85-100 %, anywhere,
    /// from the network-sized crop: the committed tiny model's recipe) or
    /// `keep-contacts` (side log-uniform from --zoom-min, every contact kept
    /// inside, cut at the stored crop's resolution).
    #[arg(long, default_value = "uniform")]
    sub_crop: SubCrop,
    /// Augmentation also mirrors half the examples left to right (image,
    /// contacts and trajectories); off in the committed tiny model's recipe.
    #[arg(long)]
    mirror: bool,
    /// Trajectory hypotheses: 1 is the paper's single trajectory (L2); M > 1
    /// predicts M trajectories with a score each, trained winner-takes-all,
    /// so motions that go either way are not averaged into a short one
    /// (f32 engine only for now: `quantize` refuses it).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=vrb_model::config::MAX_TRAJ_MODES as i64))]
    traj_modes: u8,
    /// With --traj-modes > 1: weight of the hypotheses' score term against
    /// the L2 terms.
    #[arg(long)]
    mode_weight: Option<f32>,
    /// `cpu` (burn's flex backend), `cpu:N` (N data-parallel CPU workers) or
    /// `cuda:0[,1...]` (data-parallel over those GPUs; a `--features cuda` build).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Continue from RUN/checkpoint (without it, a folder that already
    /// holds a run is refused rather than overwritten).
    #[arg(long)]
    resume: bool,
    /// Print the last epoch's metrics as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `train`.
pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let cfg = train_config(&a)?;
    eprintln!("loading {} ...", a.data.display());
    run_with(a, cfg)
}

/// The trainer's settings from the flags, each checked.
fn train_config(a: &TrainArgs) -> anyhow::Result<TrainConfig> {
    let net = vrb_model::config::NetConfig {
        traj_modes: a.traj_modes as usize,
        ..a.config.net()
    };
    let devices = vrb_model::train::parallel::parse_devices(&a.device)?;
    if a.batch == 0 || a.epochs == 0 {
        return Err(anyhow::anyhow!("--batch and --epochs must be at least 1"));
    }
    if !(a.lr.is_finite() && a.lr > 0.0) {
        anyhow::bail!("--lr {}: must be a positive number", a.lr);
    }
    let mut cfg = TrainConfig::new(net);
    if let Some(z) = a.zoom_min {
        if a.sub_crop != SubCrop::KeepContacts {
            anyhow::bail!("--zoom-min {z}: applies to --sub-crop keep-contacts only");
        }
        if !(z > 0.0 && z <= 1.0) {
            anyhow::bail!("--zoom-min {z}: must be in (0, 1]");
        }
        cfg.zoom_min = z;
    }
    if let Some(w) = a.mode_weight {
        if a.traj_modes < 2 {
            anyhow::bail!("--mode-weight {w}: applies with --traj-modes 2 or more only");
        }
        if !(w.is_finite() && w > 0.0) {
            anyhow::bail!("--mode-weight {w}: must be a positive number");
        }
        cfg.mode_weight = w;
    }
    cfg.sub_crop = a.sub_crop;
    cfg.mirror = a.mirror;
    cfg.epochs = a.epochs;
    cfg.batch = a.batch;
    cfg.lr = a.lr;
    cfg.seed = a.seed;
    cfg.devices = devices;
    Ok(cfg)
}

/// Loads the labels and trains with `cfg`, printing each epoch.
fn run_with(a: TrainArgs, cfg: TrainConfig) -> anyhow::Result<()> {
    let examples = data::load(&a.data, cfg.net.crop)?;
    eprintln!(
        "{} examples (crops); {} config, crop {} px",
        examples.len(),
        cfg.net.name,
        cfg.net.crop
    );
    let pb = crate::progress::bar(0, "epoch", "steps");
    let metrics = train(examples, &a.out, &cfg, a.resume, &mut |p| {
        pb.set_prefix(format!("epoch {}/{}", p.epoch, cfg.epochs));
        pb.set_length(p.steps_per_epoch as u64);
        pb.set_position(p.step_in_epoch as u64);
        pb.set_message(format!(
            "loss {:.4}, {:.1} samples/s",
            p.loss, p.samples_per_s
        ));
    })?;
    pb.finish_and_clear();
    for m in &metrics {
        if !a.json {
            println!(
                "epoch {:3}  train {:.4} (contact {:.4}, waypoints {:.4})  held-out {:.4}: contacts {:.2} px, waypoints {:.2} px{}  {:.1} samples/s",
                m.epoch,
                m.train_loss,
                m.train_contact,
                m.train_waypoint,
                m.heldout_loss,
                m.heldout_contact_px,
                m.heldout_waypoint_px,
                m.heldout_mode_accuracy.map_or(String::new(), |a| format!(
                    ", top hypothesis the closest {:.0} %",
                    100.0 * a
                )),
                m.samples_per_s
            );
        }
    }
    if a.json {
        let last = metrics
            .last()
            .context("nothing to do: the run already reached --epochs")?;
        println!("{}", serde_json::to_string(last)?);
    }
    Ok(())
}

/// Which weights `quantize` and `export` read: a training run or the
/// released checkpoint, exactly one.
#[derive(Args)]
pub struct RunOrCheckpoint {
    /// Run folder (its checkpoint/ is read; the configuration comes from it).
    #[arg(
        long,
        required_unless_present = "checkpoint",
        conflicts_with = "checkpoint"
    )]
    pub run: Option<PathBuf>,
    /// The released VRB checkpoint (`model_checkpoint_1249.pth.tar`) instead of a run.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
}

/// Quantize a trained run to the core's int8 blob and report parity.
#[derive(Args)]
pub struct QuantizeArgs {
    #[command(flatten)]
    weights: RunOrCheckpoint,
    /// With `--run`: the labels folder whose training crops calibrate and whose
    /// held-out crops are compared. With `--checkpoint`: a folder of images
    /// (their centred squares calibrate and are compared).
    #[arg(long)]
    calib: PathBuf,
    /// Output `.vrbq`.
    #[arg(long)]
    out: PathBuf,
    /// Fraction of `--calib`'s segments compared (by a fixed hash of the
    /// segment id; 1.0: all, e.g. a labels folder of held-out objects).
    #[arg(long, default_value_t = 0.1)]
    heldout_fraction: f64,
    /// Print the parity report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// `quantize --checkpoint`: the released network, calibrated on a folder of images.
fn quantize_checkpoint(ck: &std::path::Path, a: &QuantizeArgs) -> anyhow::Result<()> {
    let (blob, r) = vrb_model::official_quant::quantize_checkpoint(ck, &a.calib)?;
    crate::output::write_atomic(&a.out, &blob)?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!("{r}\n  wrote {}", a.out.display());
    }
    Ok(())
}

/// Runs `quantize`.
pub fn quantize(a: QuantizeArgs) -> anyhow::Result<()> {
    if !(a.heldout_fraction > 0.0 && a.heldout_fraction <= 1.0) {
        anyhow::bail!(
            "--heldout-fraction {}: must be in (0, 1]",
            a.heldout_fraction
        );
    }
    let run = match (&a.weights.run, &a.weights.checkpoint) {
        (Some(run), _) => run,
        (None, Some(ck)) => return quantize_checkpoint(ck, &a),
        (None, None) => return Err(anyhow::anyhow!("give --run or --checkpoint")),
    };
    let (blob, p) = vrb_model::train::parity::quantize_run(run, &a.calib, a.heldout_fraction)?;
    crate::output::write_atomic(&a.out, &blob)?;
    if a.json {
        println!("{}", serde_json::to_string(&p)?);
    } else {
        println!(
            "{} ({} config, {} bytes; calibrated on {} crops)",
            a.out.display(),
            p.config,
            p.blob_bytes,
            p.calib_crops
        );
        println!(
            "  on {} held-out crops (medians, crop pixels):",
            p.heldout_crops
        );
        println!(
            "  int8 vs f32      contacts {:.2} px, waypoints {:.2} px",
            p.contact_px_int8_vs_f32, p.waypoint_px_int8_vs_f32
        );
        println!(
            "  f32 vs labels    contacts {:.2} px, waypoints {:.2} px",
            p.contact_px_heldout_f32, p.waypoint_px_heldout_f32
        );
        println!(
            "  int8 vs labels   contacts {:.2} px, waypoints {:.2} px",
            p.contact_px_heldout_int8, p.waypoint_px_heldout_int8
        );
    }
    Ok(())
}

/// `--config`: the network configurations.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum ConfigChoice {
    /// The paper's sizes (ResNet18 at 150 px, 6 transformer layers).
    Paper,
    /// A quarter of the widths at 96 px: weights under 1 MB (tests, firmware).
    Tiny,
}

impl ConfigChoice {
    pub(crate) fn net(self) -> vrb_model::config::NetConfig {
        match self {
            ConfigChoice::Paper => vrb_model::config::NetConfig::paper(),
            ConfigChoice::Tiny => vrb_model::config::NetConfig::tiny(),
        }
    }
}
