//! From a trained run to the core's blob: load the checkpoint, calibrate
//! activation ranges on label crops, write the int8 `.vrbq`, and measure
//! int8 against f32 (and both against the labels) on the held-out split.

use std::path::Path;

use burn::tensor::Device;
use serde::Serialize;
use vrb_core::affordance::Affordance;
use vrb_core::model::Model;
use vrb_core::nn::Isa;
use vrb_core::stats::median;

use super::data::{self, Example};
use super::loss::best_assignment;
use crate::TrainError;
use crate::net::image_tensor;
use crate::quantize::{calibrate_and_build, values};

/// Calibration crops used at most.
pub const MAX_CALIB: usize = 300;

/// The parity report (crop pixels, medians over the held-out examples).
#[derive(Clone, Debug, Serialize)]
pub struct Parity {
    /// Configuration of the run.
    pub config: String,
    /// Crops calibrated on.
    pub calib_crops: usize,
    /// Held-out crops compared.
    pub heldout_crops: usize,
    /// Median |int8 - f32| contact point distance.
    pub contact_px_int8_vs_f32: f64,
    /// Median |int8 - f32| waypoint distance.
    pub waypoint_px_int8_vs_f32: f64,
    /// Median matched contact error of f32 against the labels.
    pub contact_px_heldout_f32: f64,
    /// Median matched contact error of int8 against the labels.
    pub contact_px_heldout_int8: f64,
    /// Median waypoint error of f32 against the labels.
    pub waypoint_px_heldout_f32: f64,
    /// Median waypoint error of int8 against the labels.
    pub waypoint_px_heldout_int8: f64,
    /// Blob size, bytes.
    pub blob_bytes: usize,
}

fn d(a: [f32; 2], b: [f32; 2]) -> f64 {
    (((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)) as f64).sqrt()
}

/// Matched mean contact error (pixels) of predictions against a label.
fn matched(pred: &[[f32; 2]], e: &Example, crop: f32) -> f64 {
    let pv: Vec<f32> = pred.iter().flatten().copied().collect();
    let tv: Vec<f32> = e.contacts.iter().flatten().copied().collect();
    let order = best_assignment(&pv, &tv, 1, pred.len());
    order[0]
        .iter()
        .enumerate()
        .map(|(i, j)| {
            d(
                pred[i],
                [e.contacts[*j][0] * crop, e.contacts[*j][1] * crop],
            ) * 1.0
        })
        .sum::<f64>()
        / pred.len() as f64
}

/// Per point, in crop pixels: int8 against f32, and each against the labels.
#[derive(Default)]
struct Distances {
    contact_int8_vs_f32: Vec<f64>,
    waypoint_int8_vs_f32: Vec<f64>,
    contact_f32: Vec<f64>,
    contact_int8: Vec<f64>,
    waypoint_f32: Vec<f64>,
    waypoint_int8: Vec<f64>,
}

/// Runs the f32 network and the int8 model on every crop of `examples`.
fn distances(
    net: &crate::net::AffordanceNet,
    model: &Model<'_>,
    examples: &[Example],
    crop_px: usize,
    device: &Device,
) -> Result<Distances, TrainError> {
    let mut arena = vec![0u32; model.arena_bytes().div_ceil(4)];
    let arena: &mut [u8] = bytemuck::cast_slice_mut(&mut arena);
    let crop = crop_px as f32;
    let px = |v: &[f32]| -> Vec<[f32; 2]> {
        v.chunks_exact(2)
            .map(|c| [c[0] * crop, c[1] * crop])
            .collect()
    };
    let mut out = Distances::default();
    for e in examples {
        let o = net.forward(image_tensor(&e.rgb, crop_px, crop_px, device));
        let (p32, q32) = (px(&values(o.contacts)), px(&values(o.waypoints)));
        let raw = model
            .run(Isa::detect(), &e.rgb, arena)
            .map_err(|x| TrainError::Checkpoint(format!("int8 run: {x:?}")))?;
        let aff = Affordance::decode(&raw, crop, crop);
        let p8: Vec<[f32; 2]> = aff.contacts.iter().map(|p| [p.x, p.y]).collect();
        let q8: Vec<[f32; 2]> = aff.waypoints.iter().map(|p| [p.dx, p.dy]).collect();
        let lw: Vec<[f32; 2]> = e
            .waypoints
            .iter()
            .map(|w| [w[0] * crop, w[1] * crop])
            .collect();
        let pairs = |a: &[[f32; 2]], b: &[[f32; 2]]| {
            a.iter().zip(b).map(|(a, b)| d(*a, *b)).collect::<Vec<_>>()
        };
        out.contact_int8_vs_f32.extend(pairs(&p32, &p8));
        out.waypoint_int8_vs_f32.extend(pairs(&q32, &q8));
        out.contact_f32.push(matched(&p32, e, crop));
        out.contact_int8.push(matched(&p8, e, crop));
        out.waypoint_f32.extend(pairs(&q32, &lw));
        out.waypoint_int8.extend(pairs(&q8, &lw));
    }
    Ok(out)
}

/// Quantizes a run's checkpoint and reports parity; the blob is returned.
pub fn quantize_run(
    run: &Path,
    calib_dir: &Path,
    heldout_fraction: f64,
) -> Result<(Vec<u8>, Parity), TrainError> {
    let device = Device::flex();
    let (net, cfg) = super::load_run(run, &device)?;
    let examples = data::load(calib_dir, cfg.crop)?;
    let (heldout, train): (Vec<Example>, Vec<Example>) = examples
        .into_iter()
        .partition(|e| data::held_out(&e.segment, heldout_fraction));
    // Too few segments for a split: calibrate and compare on what there is.
    let source = if train.is_empty() { &heldout } else { &train };
    let calib: Vec<Vec<u8>> = source
        .iter()
        .take(MAX_CALIB)
        .map(|e| e.rgb.clone())
        .collect();
    if calib.is_empty() {
        return Err(TrainError::Data(format!(
            "{}: no training crops to calibrate on",
            calib_dir.display()
        )));
    }
    let blob = calibrate_and_build(&net, &cfg, &calib, &device)
        .map_err(|e| TrainError::Checkpoint(format!("quantizing: {e}")))?;
    let model = Model::load(&blob).map_err(|e| {
        TrainError::Checkpoint(format!("the blob just written does not load: {e:?}"))
    })?;
    let compare = if heldout.is_empty() { &train } else { &heldout };
    let mut p = distances(&net, &model, compare, cfg.crop, &device)?;
    let blob_bytes = blob.len();
    Ok((
        blob,
        Parity {
            config: cfg.name.clone(),
            calib_crops: calib.len(),
            heldout_crops: compare.len(),
            contact_px_int8_vs_f32: median(&mut p.contact_int8_vs_f32).unwrap_or(f64::NAN),
            waypoint_px_int8_vs_f32: median(&mut p.waypoint_int8_vs_f32).unwrap_or(f64::NAN),
            contact_px_heldout_f32: median(&mut p.contact_f32).unwrap_or(f64::NAN),
            contact_px_heldout_int8: median(&mut p.contact_int8).unwrap_or(f64::NAN),
            waypoint_px_heldout_f32: median(&mut p.waypoint_f32).unwrap_or(f64::NAN),
            waypoint_px_heldout_int8: median(&mut p.waypoint_int8).unwrap_or(f64::NAN),
            blob_bytes,
        },
    ))
}
