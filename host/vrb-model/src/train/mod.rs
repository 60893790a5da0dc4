//! Training the affordance network with burn: Adam, lr 1e-4 on a cosine
//! schedule, matched contact L2 + waypoint L2, a held-out split by segment,
//! a checkpoint every epoch (model, optimizer, counters; written to a
//! temporary folder and renamed), resume, `metrics.jsonl` and `loss.png`.
//!
//! Batches are drawn from (seed, epoch), augmentation from (seed, epoch,
//! batch), so a resumed run takes exactly the steps an uninterrupted one would.

pub mod data;
pub mod loss;
pub mod parallel;
pub mod parity;
pub mod plot;

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::AdamConfig;
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::config::NetConfig;
use crate::net::{AffordanceNet, IMAGENET_MEAN, IMAGENET_STD};
use data::Example;

/// How to train.
#[derive(Clone, Debug)]
pub struct TrainConfig {
    /// The network's size.
    pub net: NetConfig,
    /// Epochs in all (a resumed run continues to this).
    pub epochs: usize,
    /// Batch size.
    pub batch: usize,
    /// Initial learning rate (cosine to 0 over all steps).
    pub lr: f64,
    /// Fraction of segments held out.
    pub heldout: f64,
    /// Seed of the split, batches and augmentation.
    pub seed: u64,
    /// Augment training examples.
    pub augment: bool,
    /// The smallest sub-crop augmentation takes, as a fraction of the crop's
    /// side (smaller zooms further in: objects fill more of the crop).
    pub zoom_min: f32,
    /// How augmentation draws its sub-crop.
    pub sub_crop: data::SubCrop,
    /// Augmentation also mirrors half the examples ([`data::mirror`]).
    pub mirror: bool,
    /// Weight of the trajectory hypotheses' score term (acts with
    /// `net.traj_modes` > 1 only).
    pub mode_weight: f32,
    /// Stop after this many epochs in this call (a time box; resume continues).
    pub stop_after: Option<usize>,
    /// Devices: one, or several for data-parallel training (the model and
    /// optimiser live on the first).
    pub devices: Vec<Device>,
}

impl TrainConfig {
    /// The paper's optimiser settings for a network size.
    pub fn new(net: NetConfig) -> Self {
        Self {
            net,
            epochs: 10,
            batch: 8,
            lr: 1e-4,
            heldout: 0.1,
            seed: 0,
            augment: true,
            zoom_min: 0.85,
            sub_crop: data::SubCrop::Uniform,
            mirror: false,
            mode_weight: loss::MODE_WEIGHT,
            stop_after: None,
            devices: vec![Device::flex()],
        }
    }
}

/// What a checkpoint records besides the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct RunState {
    /// Network configuration name.
    pub config: String,
    /// Epochs finished.
    pub epoch: usize,
    /// Optimiser steps taken.
    pub step: usize,
    pub seed: u64,
    /// Batch size.
    pub batch: usize,
    /// The optimiser and augmentation settings (absent in checkpoints
    /// written before 2026-12-24).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recipe: Option<Recipe>,
    /// The network's trajectory hypotheses (absent, 1, before they existed).
    #[serde(default = "one_mode", skip_serializing_if = "is_one_mode")]
    pub traj_modes: usize,
}

fn one_mode() -> usize {
    1
}

fn is_one_mode(m: &usize) -> bool {
    *m == 1
}

/// The settings every step depends on besides seed and batch: a resumed
/// run must keep them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Recipe {
    pub lr: f64,
    pub augment: bool,
    /// [`data::SubCrop`]'s name.
    pub sub_crop: String,
    pub zoom_min: f32,
    /// Absent (false) in checkpoints written before `--mirror` existed.
    #[serde(default)]
    pub mirror: bool,
    /// Absent (the default) in checkpoints written before `--mode-weight`.
    #[serde(default = "default_mode_weight")]
    pub mode_weight: f32,
}

fn default_mode_weight() -> f32 {
    loss::MODE_WEIGHT
}

impl Recipe {
    /// `cfg`'s recipe.
    pub fn of(cfg: &TrainConfig) -> Self {
        Self {
            lr: cfg.lr,
            augment: cfg.augment,
            sub_crop: cfg.sub_crop.name().to_string(),
            zoom_min: cfg.zoom_min,
            mirror: cfg.mirror,
            mode_weight: cfg.mode_weight,
        }
    }
}

impl RunState {
    /// Refuses to continue this run with settings other than its own,
    /// naming the first that differs.
    fn check_resumable(&self, cfg: &TrainConfig) -> Result<(), TrainError> {
        let mut kept = vec![
            ("--seed", self.seed.to_string(), cfg.seed.to_string()),
            ("--batch", self.batch.to_string(), cfg.batch.to_string()),
        ];
        if let Some(was) = &self.recipe {
            let now = Recipe::of(cfg);
            kept.extend([
                ("--sub-crop", was.sub_crop.clone(), now.sub_crop),
                (
                    "--zoom-min",
                    was.zoom_min.to_string(),
                    now.zoom_min.to_string(),
                ),
                ("--lr", was.lr.to_string(), now.lr.to_string()),
                ("--mirror", was.mirror.to_string(), now.mirror.to_string()),
                (
                    "--mode-weight",
                    was.mode_weight.to_string(),
                    now.mode_weight.to_string(),
                ),
                (
                    "augmentation",
                    was.augment.to_string(),
                    now.augment.to_string(),
                ),
            ]);
        }
        match kept.into_iter().find(|(_, was, now)| was != now) {
            Some((what, was, now)) => Err(TrainError::Checkpoint(format!(
                "the run was started with {what} {was}, not {now}: resume it with the same"
            ))),
            None => Ok(()),
        }
    }
}

/// JSON has no NaN (serde_json writes it as `null`, e.g. the held-out
/// figures of a run without a held-out split): read `null` back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Steps so far.
    pub step: usize,
    /// Learning rate at the end of the epoch.
    #[serde(deserialize_with = "nan_if_null")]
    pub lr: f64,
    /// Mean training loss (contact + waypoint).
    #[serde(deserialize_with = "nan_if_null")]
    pub train_loss: f64,
    /// Mean training contact term.
    #[serde(deserialize_with = "nan_if_null")]
    pub train_contact: f64,
    /// Mean training waypoint term.
    #[serde(deserialize_with = "nan_if_null")]
    pub train_waypoint: f64,
    /// Held-out loss (no augmentation).
    #[serde(deserialize_with = "nan_if_null")]
    pub heldout_loss: f64,
    /// Held-out mean matched contact error, crop pixels.
    #[serde(deserialize_with = "nan_if_null")]
    pub heldout_contact_px: f64,
    /// Held-out mean waypoint error, crop pixels.
    #[serde(deserialize_with = "nan_if_null")]
    pub heldout_waypoint_px: f64,
    /// Held-out share of examples whose most probable trajectory hypothesis
    /// is the closest to the label (with `--traj-modes` > 1 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heldout_mode_accuracy: Option<f64>,
    /// Training throughput.
    #[serde(deserialize_with = "nan_if_null")]
    pub samples_per_s: f64,
}

/// The checkpoint folder of a run.
pub fn checkpoint_dir(run: &Path) -> PathBuf {
    run.join("checkpoint")
}

/// Serialises seeding and initialisation: the backend's generator is
/// shared by every run in the process.
static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Fresh weights drawn from `seed`: the same seed gives the same network,
/// even with other runs in the same process.
fn seeded_init(cfg: &NetConfig, seed: u64, device: &Device) -> AffordanceNet {
    let _guard = INIT.lock().unwrap_or_else(|p| p.into_inner());
    device.seed(seed);
    AffordanceNet::new(cfg, device)
}

fn lr_at(cfg: &TrainConfig, step: usize, total: usize) -> f64 {
    let t = (step as f64 / total.max(1) as f64).min(1.0);
    0.5 * cfg.lr * (1.0 + (std::f64::consts::PI * t).cos())
}

/// A batch as tensors: images `[b, 3, c, c]`, contacts `[b, K, 2]`, waypoints `[b, 2N]`.
pub fn batch_tensors(
    ex: &[Example],
    crop: usize,
    device: &Device,
) -> (Tensor<4>, Tensor<3>, Tensor<2>) {
    let b = ex.len();
    let plane = crop * crop;
    let mut img = vec![0f32; b * 3 * plane];
    for (s, e) in ex.iter().enumerate() {
        for (i, px) in e.rgb.chunks_exact(3).enumerate() {
            for c in 0..3 {
                img[(s * 3 + c) * plane + i] =
                    (px[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            }
        }
    }
    let k = ex[0].contacts.len();
    let n = ex[0].waypoints.len();
    let c: Vec<f32> = ex
        .iter()
        .flat_map(|e| e.contacts.iter().flatten().copied())
        .collect();
    let w: Vec<f32> = ex
        .iter()
        .flat_map(|e| e.waypoints.iter().flatten().copied())
        .collect();
    (
        Tensor::from_data(TensorData::new(img, [b, 3, crop, crop]), device),
        Tensor::from_data(TensorData::new(c, [b, k, 2]), device),
        Tensor::from_data(TensorData::new(w, [b, 2 * n]), device),
    )
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f32::NAN) as f64
}

/// Held-out figures of an epoch.
#[derive(Clone, Copy, Debug)]
pub struct Heldout {
    /// Mean loss (every term).
    pub loss: f64,
    /// Mean matched contact error, crop pixels.
    pub contact_px: f64,
    /// Mean waypoint error of the most probable hypothesis, crop pixels.
    pub waypoint_px: f64,
    /// With several hypotheses: how often the most probable one is the
    /// label's closest (chance is 1 / M).
    pub mode_accuracy: Option<f64>,
}

fn host_vec<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
}

/// Summed waypoint error (crop pixels) of each sample's chosen hypothesis
/// in `pw` (`[b, M 2N]` fractions) and how many chosen were the closest.
fn trajectory_errors(
    pw: &[f32],
    chosen: Option<&[usize]>,
    ex: &[Example],
    crop: f64,
) -> (f64, usize) {
    let per_sample = pw.len() / ex.len().max(1);
    let (mut wpx, mut hits) = (0.0, 0);
    for (s, e) in ex.iter().enumerate() {
        let nw = e.waypoints.len();
        let row = &pw[s * per_sample..(s + 1) * per_sample];
        let sq = |h: &[f32]| -> f32 {
            e.waypoints
                .iter()
                .enumerate()
                .map(|(i, t)| (h[2 * i] - t[0]).powi(2) + (h[2 * i + 1] - t[1]).powi(2))
                .sum()
        };
        let errs: Vec<f32> = row.chunks_exact(2 * nw).map(sq).collect();
        let pick = chosen.map_or(0, |c| c[s]);
        hits += usize::from(loss::row_argmin(&errs, errs.len()).first() == Some(&pick));
        let h = &row[pick * 2 * nw..(pick + 1) * 2 * nw];
        for (i, t) in e.waypoints.iter().enumerate() {
            let d = ((h[2 * i] - t[0]).powi(2) + (h[2 * i + 1] - t[1]).powi(2)).sqrt();
            wpx += d as f64 * crop / nw as f64;
        }
    }
    (wpx, hits)
}

/// Held-out loss and mean pixel errors, inference mode.
pub fn evaluate(
    model: &AffordanceNet,
    ex: &[Example],
    cfg: &TrainConfig,
    device: &Device,
) -> Heldout {
    let m = model.valid();
    let crop = cfg.net.crop as f64;
    let (mut loss, mut cpx, mut wpx, mut hits) = (0.0, 0.0, 0.0, 0usize);
    for chunk in ex.chunks(cfg.batch.max(1)) {
        let (x, tc, tw) = batch_tensors(chunk, cfg.net.crop, device);
        let out = m.forward(x);
        let (pc, pw) = (host_vec(&out.contacts), host_vec(&out.waypoints));
        // The highest score: argmin of the negated logits.
        let chosen = out.mode_logits.as_ref().map(|l| {
            let neg: Vec<f32> = host_vec(l).iter().map(|x| -x).collect();
            loss::row_argmin(&neg, l.dims()[1])
        });
        let l = loss::of_output(out, tc, tw, cfg.mode_weight);
        loss += scalar(l.total()) * chunk.len() as f64;
        let k = chunk[0].contacts.len();
        let tcv: Vec<f32> = chunk
            .iter()
            .flat_map(|e| e.contacts.iter().flatten().copied())
            .collect();
        let order = loss::best_assignment(&pc, &tcv, chunk.len(), k);
        for (s, e) in chunk.iter().enumerate() {
            for (i, j) in order[s].iter().enumerate() {
                let p = &pc[(s * k + i) * 2..(s * k + i) * 2 + 2];
                let t = e.contacts[*j];
                cpx += (((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt() as f64) * crop
                    / k as f64;
            }
        }
        let (w, h) = trajectory_errors(&pw, chosen.as_deref(), chunk, crop);
        (wpx, hits) = (wpx + w, hits + h);
    }
    let n = ex.len() as f64;
    // No held-out split: NaN figures (0 / 0).
    Heldout {
        loss: loss / n,
        contact_px: cpx / n,
        waypoint_px: wpx / n,
        mode_accuracy: (cfg.net.traj_modes > 1).then(|| hits as f64 / n),
    }
}

fn write_checkpoint(
    run: &Path,
    model: &AffordanceNet,
    optim: &burn::optim::ModuleOptimizer,
    state: &RunState,
) -> Result<(), TrainError> {
    let dir = checkpoint_dir(run);
    let tmp = run.join("checkpoint.partial");
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
    let mb = model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| TrainError::Checkpoint(format!("model: {e:?}")))?;
    std::fs::write(tmp.join("model.bpk"), &mb[..]).map_err(|e| TrainError::io(&tmp, e))?;
    let ob = optim
        .into_bytes()
        .map_err(|e| TrainError::Checkpoint(format!("optimizer: {e:?}")))?;
    std::fs::write(tmp.join("optim.bpk"), &ob[..]).map_err(|e| TrainError::io(&tmp, e))?;
    let st =
        serde_json::to_string_pretty(state).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
    std::fs::write(tmp.join("state.json"), st).map_err(|e| TrainError::io(&tmp, e))?;
    vrb_durable::replace_dir(&tmp, &dir, &previous_checkpoint_dir(run))
        .map_err(|e| TrainError::io(&dir, e))
}

/// Where the checkpoint before the latest waits while the latest is renamed in.
fn previous_checkpoint_dir(run: &Path) -> PathBuf {
    run.join("checkpoint.old")
}

/// The run's complete checkpoint: `checkpoint/`, or `checkpoint.old/` when a
/// kill came between a save's two renames.
fn complete_checkpoint(run: &Path) -> Option<PathBuf> {
    let (dir, old) = (checkpoint_dir(run), previous_checkpoint_dir(run));
    vrb_durable::pick_complete(&dir, &old).map(Path::to_path_buf)
}

/// [`complete_checkpoint`], or an error naming the missing folder.
fn existing_checkpoint(run: &Path) -> Result<PathBuf, TrainError> {
    complete_checkpoint(run).ok_or_else(|| {
        let dir = checkpoint_dir(run);
        TrainError::io(&dir, std::io::Error::from(std::io::ErrorKind::NotFound))
    })
}

/// Loads a run's checkpoint for a network configuration; an error names
/// the file and says when the configuration differs.
pub fn load_checkpoint(
    run: &Path,
    cfg: &NetConfig,
    device: &Device,
) -> Result<(AffordanceNet, RunState, Vec<u8>), TrainError> {
    let dir = existing_checkpoint(run)?;
    let sp = dir.join("state.json");
    let text = std::fs::read_to_string(&sp).map_err(|e| TrainError::io(&sp, e))?;
    let state: RunState = serde_json::from_str(&text)
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e}", sp.display())))?;
    if state.config != cfg.name {
        return Err(TrainError::Checkpoint(format!(
            "{}: a `{}` checkpoint, not `{}`",
            sp.display(),
            state.config,
            cfg.name
        )));
    }
    if state.traj_modes != cfg.traj_modes.max(1) {
        return Err(TrainError::Checkpoint(format!(
            "{}: the run predicts {} trajectory hypotheses, not {}: resume it with --traj-modes {}",
            sp.display(),
            state.traj_modes,
            cfg.traj_modes.max(1),
            state.traj_modes
        )));
    }
    let mp = dir.join("model.bpk");
    let mb = std::fs::read(&mp).map_err(|e| TrainError::io(&mp, e))?;
    let rec = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(mb))
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e:?}", mp.display())))?;
    let model = AffordanceNet::new(cfg, device)
        .try_load_record(rec)
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e:?}", mp.display())))?;
    let op = dir.join("optim.bpk");
    let ob = std::fs::read(&op).map_err(|e| TrainError::io(&op, e))?;
    Ok((model, state, ob))
}

/// Loads a run's latest checkpoint with the configuration it records.
pub fn load_run(run: &Path, device: &Device) -> Result<(AffordanceNet, NetConfig), TrainError> {
    let sp = existing_checkpoint(run)?.join("state.json");
    let text = std::fs::read_to_string(&sp).map_err(|e| TrainError::io(&sp, e))?;
    let state: RunState = serde_json::from_str(&text)
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e}", sp.display())))?;
    let cfg = NetConfig::by_name(&state.config).ok_or_else(|| {
        TrainError::Checkpoint(format!(
            "{}: unknown configuration `{}`",
            sp.display(),
            state.config
        ))
    })?;
    let cfg = NetConfig {
        traj_modes: state.traj_modes,
        ..cfg
    };
    let (net, _, _) = load_checkpoint(run, &cfg, device)?;
    Ok((net, cfg))
}

/// Progress during an epoch.
#[derive(Clone, Copy, Debug)]
#[allow(missing_docs)]
pub struct StepProgress {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Steps done in the epoch.
    pub step_in_epoch: usize,
    pub steps_per_epoch: usize,
    /// Last batch loss.
    pub loss: f64,
    /// Samples per second so far this epoch.
    pub samples_per_s: f64,
}

/// Trains (or resumes) a run in `run`; returns the metrics of the epochs run now.
pub fn train(
    examples: Vec<Example>,
    run: &Path,
    cfg: &TrainConfig,
    resume: bool,
    progress: &mut dyn FnMut(StepProgress),
) -> Result<Vec<EpochMetrics>, TrainError> {
    if cfg.devices.is_empty() {
        return Err(TrainError::Data("no device to train on".into()));
    }
    let devices: Vec<Device> = cfg.devices.iter().map(|d| d.clone().autodiff()).collect();
    let device = devices[0].clone();
    let (train_set, heldout): (Vec<Example>, Vec<Example>) = examples
        .into_iter()
        .partition(|e| !data::held_out(&e.segment, cfg.heldout));
    // With very few segments the split can hold every one out: then train on
    // all of them and report no held-out figures (NaN).
    let (train_set, heldout) = if train_set.is_empty() {
        (heldout, Vec::new())
    } else {
        (train_set, heldout)
    };
    if !resume {
        refuse_to_overwrite(run)?;
    }
    std::fs::create_dir_all(run).map_err(|e| TrainError::io(run, e))?;
    let (mut model, mut optim, mut state) = start_or_resume(run, cfg, resume, &device)?;
    let steps_per_epoch = train_set.len().div_ceil(cfg.batch.max(1));
    let total = steps_per_epoch * cfg.epochs;
    let mut metrics = Vec::new();
    let last = cfg
        .stop_after
        .map_or(cfg.epochs, |n| (state.epoch + n).min(cfg.epochs));
    while state.epoch < last {
        let epoch = state.epoch + 1;
        let t0 = Instant::now();
        let pass = Epoch {
            epoch,
            steps_per_epoch,
            total,
            devices: &devices,
        };
        let (m, sums) = run_epoch(
            model, &mut optim, &mut state, &train_set, cfg, &pass, progress,
        )?;
        model = m;
        let EpochSums {
            loss: sum,
            contact: sc,
            waypoint: sw,
            seen,
        } = sums;
        let sps = seen as f64 / t0.elapsed().as_secs_f64().max(1e-9);
        let held = evaluate(&model, &heldout, cfg, &device);
        state.epoch = epoch;
        write_checkpoint(run, &model, &optim, &state)?;
        let m = EpochMetrics {
            epoch,
            step: state.step,
            lr: lr_at(cfg, state.step, total),
            train_loss: sum / seen as f64,
            train_contact: sc / seen as f64,
            train_waypoint: sw / seen as f64,
            heldout_loss: held.loss,
            heldout_contact_px: held.contact_px,
            heldout_waypoint_px: held.waypoint_px,
            heldout_mode_accuracy: held.mode_accuracy,
            samples_per_s: sps,
        };
        append_metrics(run, &m)?;
        // The plot is a convenience: a failure to draw it must not stop training.
        if let Err(e) = plot::plot_losses(run) {
            eprintln!("warning: loss plot not written: {e}");
        }
        metrics.push(m);
    }
    Ok(metrics)
}

/// A new run must not overwrite the checkpoint or append to the metrics of
/// one already in `run`: that run's epochs would be lost or mixed in.
fn refuse_to_overwrite(run: &Path) -> Result<(), TrainError> {
    let metrics = run.join("metrics.jsonl");
    if complete_checkpoint(run).is_some() || metrics.exists() {
        return Err(TrainError::Input(format!(
            "{}: already holds a run (checkpoint or metrics.jsonl); continue it with \
             --resume or train into another folder",
            run.display()
        )));
    }
    Ok(())
}

/// The model, optimizer and state of a new run, or of the last complete
/// checkpoint when resuming.
fn start_or_resume(
    run: &Path,
    cfg: &TrainConfig,
    resume: bool,
    device: &Device,
) -> Result<(AffordanceNet, burn::optim::ModuleOptimizer, RunState), TrainError> {
    let optim = AdamConfig::new().init();
    if resume && complete_checkpoint(run).is_some() {
        let (m, mut s, ob) = load_checkpoint(run, &cfg.net, device)?;
        s.check_resumable(cfg)?;
        s.recipe = Some(Recipe::of(cfg));
        let optim = optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(ob))
            .map_err(|e| TrainError::Checkpoint(format!("optimizer: {e:?}")))?;
        return Ok((m, optim, s));
    }
    let state = RunState {
        config: cfg.net.name.clone(),
        epoch: 0,
        step: 0,
        seed: cfg.seed,
        batch: cfg.batch,
        recipe: Some(Recipe::of(cfg)),
        traj_modes: cfg.net.traj_modes.max(1),
    };
    Ok((seeded_init(&cfg.net, cfg.seed, device), optim, state))
}

/// Where an epoch sits in the run.
struct Epoch<'d> {
    /// 1-based.
    epoch: usize,
    steps_per_epoch: usize,
    /// Steps in the whole run (the learning-rate schedule's length).
    total: usize,
    devices: &'d [Device],
}

/// An epoch's loss terms summed over its samples.
struct EpochSums {
    loss: f64,
    contact: f64,
    waypoint: f64,
    seen: usize,
}

/// One pass over `train_set` in the epoch's seeded order; returns the model
/// and the epoch's sums.
fn run_epoch(
    mut model: AffordanceNet,
    optim: &mut burn::optim::ModuleOptimizer,
    state: &mut RunState,
    train_set: &[Example],
    cfg: &TrainConfig,
    pass: &Epoch<'_>,
    progress: &mut dyn FnMut(StepProgress),
) -> Result<(AffordanceNet, EpochSums), TrainError> {
    let epoch = pass.epoch;
    let mut order: Vec<usize> = (0..train_set.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(
        cfg.seed ^ ((epoch as u64) << 32),
    ));
    let t0 = Instant::now();
    let (mut sum, mut sc, mut sw, mut seen) = (0.0, 0.0, 0.0, 0usize);
    for (bi, idx) in order.chunks(cfg.batch.max(1)).enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(
            cfg.seed ^ ((epoch as u64) << 32) ^ ((bi as u64) << 8) ^ 0xa5,
        );
        // Mirror coins from a stream of their own: without --mirror every
        // other draw stays the one earlier runs made.
        let mut coins = ChaCha8Rng::seed_from_u64(
            cfg.seed ^ ((epoch as u64) << 32) ^ ((bi as u64) << 8) ^ 0x3c,
        );
        let batch: Vec<Example> = idx
            .iter()
            .map(|i| match cfg.augment {
                true => {
                    let e = &train_set[*i];
                    let a = data::augment_by(e, cfg.net.crop, cfg.sub_crop, cfg.zoom_min, &mut rng);
                    match cfg.mirror && coins.random_bool(0.5) {
                        true => data::mirror(&a, cfg.net.crop),
                        false => a,
                    }
                }
                false => train_set[*i].clone(),
            })
            .collect();
        let g = parallel::step_grads(&model, &batch, cfg.net.crop, cfg.mode_weight, pass.devices)?;
        let lv = g.loss;
        if !lv.is_finite() {
            return Err(TrainError::Diverged {
                epoch,
                step: state.step,
            });
        }
        let lr = lr_at(cfg, state.step, pass.total);
        model = optim.step(lr, model, g.grads);
        state.step += 1;
        let n = batch.len() as f64;
        (sum, sc, sw) = (sum + lv * n, sc + g.contact * n, sw + g.waypoint * n);
        seen += batch.len();
        progress(StepProgress {
            epoch,
            step_in_epoch: bi + 1,
            steps_per_epoch: pass.steps_per_epoch,
            loss: lv,
            samples_per_s: seen as f64 / t0.elapsed().as_secs_f64().max(1e-9),
        });
    }
    let sums = EpochSums {
        loss: sum,
        contact: sc,
        waypoint: sw,
        seen,
    };
    Ok((model, sums))
}

fn append_metrics(run: &Path, m: &EpochMetrics) -> Result<(), TrainError> {
    let p = run.join("metrics.jsonl");
    let line = serde_json::to_string(m).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
    vrb_durable::append_line(&p, &line).map_err(|e| TrainError::io(&p, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_held_out_error_is_the_chosen_hypothesis_and_a_hit_when_it_is_the_closest() {
        let e = Example {
            rgb: Vec::new(),
            contacts: Vec::new(),
            waypoints: vec![[0.0, 0.0], [0.1, 0.0]],
            segment: "P01_01_0".into(),
            source: None,
        };
        // Two hypotheses: the first goes left (error 0.2 at its second
        // waypoint), the second matches the label.
        let pw = [0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.1, 0.0];
        let ex = [e];
        let (w, hits) = trajectory_errors(&pw, Some(&[1]), &ex, 100.0);
        assert_eq!((w, hits), (0.0, 1));
        let (w, hits) = trajectory_errors(&pw, Some(&[0]), &ex, 100.0);
        assert_eq!(hits, 0);
        // 20 px at one of two waypoints: 10 px mean.
        assert!((w - 10.0).abs() < 1e-4, "{w}");
        // One hypothesis: the first is always chosen and the closest.
        assert_eq!(trajectory_errors(&pw[..4], None, &ex, 100.0).1, 1);
    }
}
