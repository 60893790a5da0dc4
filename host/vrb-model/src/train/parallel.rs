//! One optimiser step's gradients, on one device or data-parallel over
//! several: the batch is split into contiguous shards, each device runs a
//! replica (same parameters, same ids) on its shard in its own thread, and
//! the gradients are averaged on the first device weighted by shard size, so
//! the step equals one on the whole batch up to batch-norm statistics, which
//! stay per shard as in PyTorch's DDP without SyncBatchNorm.
//!
//! The averaging is done here rather than with burn's collective
//! `all_reduce`: burn 0.22's collectives exist only on its CubeCL (GPU)
//! backends, and this path must also run, and be tested, on the CPU.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};

use super::data::Example;
use super::{batch_tensors, loss, scalar};
use crate::TrainError;
use crate::net::AffordanceNet;

/// Gradients and loss terms of one step.
pub struct StepGrads {
    /// Averaged gradients, on the first device.
    pub grads: GradientsParams,
    /// Mean loss over the batch (contact + waypoint + hypothesis scores).
    pub loss: f64,
    /// Mean contact term.
    pub contact: f64,
    /// Mean waypoint term.
    pub waypoint: f64,
}

fn shard_grads(
    model: &AffordanceNet,
    shard: &[Example],
    crop: usize,
    mode_weight: f32,
    device: &Device,
) -> StepGrads {
    let (x, tc, tw) = batch_tensors(shard, crop, device);
    let out = model.forward(x);
    let l = loss::of_output(out, tc, tw, mode_weight);
    let total = l.total();
    let (contact, waypoint, lv) = (scalar(l.contact), scalar(l.waypoint), scalar(total.clone()));
    StepGrads {
        grads: GradientsParams::from_grads(total.backward(), model),
        loss: lv,
        contact,
        waypoint,
    }
}

/// Sums each parameter's gradient over the shards, weighted.
struct Average<'a> {
    shards: &'a mut [(GradientsParams, f64)],
    out: GradientsParams,
}

impl ModuleVisitor for Average<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        let mut sum: Option<Tensor<D>> = None;
        for (g, w) in self.shards.iter_mut() {
            if let Some(t) = g.remove::<D>(p.id) {
                let t = t.mul_scalar(*w);
                sum = Some(match sum {
                    Some(s) => s + t,
                    None => t,
                });
            }
        }
        if let Some(s) = sum {
            self.out.register(p.id, s);
        }
    }
}

/// The step's gradients for `batch` on `devices` (the model lives on the first).
pub fn step_grads(
    model: &AffordanceNet,
    batch: &[Example],
    crop: usize,
    mode_weight: f32,
    devices: &[Device],
) -> Result<StepGrads, TrainError> {
    let n = devices.len().clamp(1, batch.len().max(1));
    if n == 1 {
        return Ok(shard_grads(model, batch, crop, mode_weight, &devices[0]));
    }
    let per = batch.len().div_ceil(n);
    let shards: Vec<&[Example]> = batch.chunks(per).collect();
    let results: Vec<StepGrads> = std::thread::scope(|s| {
        let handles: Vec<_> = shards
            .iter()
            .zip(devices)
            .skip(1)
            .map(|(shard, dev)| {
                let replica = model.clone().fork(dev);
                s.spawn(move || shard_grads(&replica, shard, crop, mode_weight, dev))
            })
            .collect();
        let first = shard_grads(model, shards[0], crop, mode_weight, &devices[0]);
        let mut all = vec![first];
        for h in handles {
            match h.join() {
                Ok(r) => all.push(r),
                Err(_) => return Err(TrainError::Data("a data-parallel worker panicked".into())),
            }
        }
        Ok(all)
    })?;
    let total = batch.len() as f64;
    let (mut loss, mut contact, mut waypoint) = (0.0, 0.0, 0.0);
    let mut weighted = Vec::with_capacity(results.len());
    for (r, shard) in results.into_iter().zip(&shards) {
        let w = shard.len() as f64 / total;
        loss += r.loss * w;
        contact += r.contact * w;
        waypoint += r.waypoint * w;
        weighted.push((r.grads.to_device(&devices[0], model), w));
    }
    let mut avg = Average {
        shards: &mut weighted,
        out: GradientsParams::new(),
    };
    model.visit(&mut avg);
    Ok(StepGrads {
        grads: avg.out,
        loss,
        contact,
        waypoint,
    })
}

/// Parses `--device`: `cpu` (burn's flex backend), `cpu:N` (N data-parallel
/// workers on the CPU), or `cuda:I[,J...]` (those CUDA devices, data-parallel
/// when several; needs a build with the `cuda` feature).
pub fn parse_devices(s: &str) -> Result<Vec<Device>, vrb_choice::InvalidValue> {
    let bad = |why: &str| {
        vrb_choice::InvalidValue::new(
            "--device",
            s,
            format!("{why}; expected cpu, cpu:N or cuda:0[,1...]"),
        )
    };
    let (kind, list) = s.split_once(':').unwrap_or((s, ""));
    match kind {
        "cpu" if list.is_empty() => Ok(vec![Device::flex()]),
        "cpu" => {
            let n: usize = list.parse().map_err(|_| bad("N is not a number"))?;
            if n == 0 || n > 64 {
                return Err(bad("N must be 1 to 64"));
            }
            Ok(vec![Device::flex(); n])
        }
        "cuda" => {
            let ids: Vec<usize> = list
                .split(',')
                .map(|i| i.trim().parse::<usize>())
                .collect::<Result<_, _>>()
                .map_err(|_| bad("device indices are not numbers"))?;
            let mut seen = ids.clone();
            seen.sort_unstable();
            seen.dedup();
            if seen.len() != ids.len() {
                return Err(bad("a device is named twice"));
            }
            cuda_devices(&ids).map_err(|w| bad(&w))
        }
        _ => Err(bad("unknown device kind")),
    }
}

#[cfg(feature = "cuda")]
fn cuda_devices(ids: &[usize]) -> Result<Vec<Device>, String> {
    Ok(ids.iter().map(|&i| Device::cuda(i)).collect())
}

#[cfg(not(feature = "cuda"))]
fn cuda_devices(_: &[usize]) -> Result<Vec<Device>, String> {
    Err("this build has no CUDA (build vrb-host with `--features cuda`)".into())
}

#[cfg(test)]
mod tests {
    use super::parse_devices;

    #[test]
    fn device_lists_parse() {
        assert_eq!(parse_devices("cpu").unwrap().len(), 1);
        assert_eq!(parse_devices("cpu:2").unwrap().len(), 2);
        for bad in ["cpu:0", "cpu:x", "gpu:0", "cuda:", "cuda:0,0", "cuda:a"] {
            let e = parse_devices(bad).unwrap_err();
            assert!(e.to_string().contains(&format!("`{bad}`")), "{e}");
        }
        #[cfg(not(feature = "cuda"))]
        assert!(
            parse_devices("cuda:0,1")
                .unwrap_err()
                .why
                .contains("no CUDA")
        );
    }
}
