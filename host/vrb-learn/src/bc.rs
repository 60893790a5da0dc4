//! Paradigm A's behaviour cloning: a conditional VAE over (c, tau) given the
//! image, trained on the top 20 collected episodes (ranked as k-NN ranks
//! them) and sampled 10 times on the scene (the paper's settings).
//!
//! The action is the contact used and its 4 waypoint offsets, in units of
//! the crop side with the contact relative to the crop's corner; the
//! context is the first frame's features (as ranked: pixels or the VRB
//! encoder's). Encoder and decoder are
//! 2-layer MLPs (64 hidden, ReLU), latent 4; the loss is the reconstruction
//! MSE plus `beta` times the KL divergence to N(0, I); full-batch Adam.
//! A sample is decoded from z ~ N(0, I) and executed with the crop, gripper
//! rotation and trajectory plane of a training episode drawn at random (the
//! paper samples the rotation per trajectory; these are the ones that
//! worked).

use std::path::Path;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vrb_model::predict::PixelBox;
use vrb_robot::act::{Choice, ImageAffordance, Replay};
use vrb_robot::camera::Pixel;
use vrb_robot::primitive::PrimitiveConfig;
use vrb_sim::{SceneId, Task};

use crate::collect::{CollectError, Record};
use crate::elite::action_vector;
use crate::episode::{EpisodeSpec, SimWorld, Source, run_source};
use crate::knn::{Features, ReRuns, rank_records};
use crate::prior::gaussian;

/// Training episodes (the paper's).
pub const TOP: usize = 20;
/// Samples executed (the paper's).
pub const SAMPLES: usize = 10;

/// Two linear layers with ReLU between and after the first: `in -> h -> h -> out`.
#[derive(Module, Debug)]
struct Mlp {
    a: Linear,
    b: Linear,
    out: Linear,
}

impl Mlp {
    fn new(inputs: usize, hidden: usize, outputs: usize, d: &Device) -> Self {
        Self {
            a: LinearConfig::new(inputs, hidden).init(d),
            b: LinearConfig::new(hidden, hidden).init(d),
            out: LinearConfig::new(hidden, outputs).init(d),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.out
            .forward(relu(self.b.forward(relu(self.a.forward(x)))))
    }
}

/// The conditional VAE.
#[derive(Module, Debug)]
pub struct Cvae {
    encoder: Mlp,
    decoder: Mlp,
}

/// CVAE settings.
#[derive(Clone, Debug, Serialize)]
pub struct CvaeConfig {
    /// Hidden width.
    pub hidden: usize,
    /// Latent size.
    pub latent: usize,
    /// KL weight.
    pub beta: f64,
    /// Full-batch Adam steps.
    pub steps: usize,
    /// Learning rate.
    pub lr: f64,
    /// Seed of the weights and the noise.
    pub seed: u64,
}

impl Default for CvaeConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            latent: 4,
            beta: 0.05,
            steps: 400,
            lr: 2e-3,
            seed: 0,
        }
    }
}

/// A trained CVAE and what it needs to decode.
pub struct Policy {
    cvae: Cvae,
    cfg: CvaeConfig,
    ctx_dim: usize,
    act_dim: usize,
    device: Device,
}

fn tensor(data: Vec<f32>, rows: usize, cols: usize, d: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), d)
}

fn to_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
}

/// Trains on `(context, action)` pairs (all contexts one length, all actions
/// one length); returns the policy and the final loss. `None` without data.
pub fn train(pairs: &[(Vec<f32>, Vec<f32>)], cfg: &CvaeConfig) -> Option<(Policy, f64)> {
    let (c0, a0) = pairs.first()?;
    let (ctx_dim, act_dim, n) = (c0.len(), a0.len(), pairs.len());
    if pairs
        .iter()
        .any(|(c, a)| c.len() != ctx_dim || a.len() != act_dim)
    {
        return None;
    }
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let mut cvae = Cvae {
        encoder: Mlp::new(act_dim + ctx_dim, cfg.hidden, 2 * cfg.latent, &device),
        decoder: Mlp::new(cfg.latent + ctx_dim, cfg.hidden, act_dim, &device),
    };
    let ctx = tensor(
        pairs.iter().flat_map(|(c, _)| c.clone()).collect(),
        n,
        ctx_dim,
        &device,
    );
    let act = tensor(
        pairs.iter().flat_map(|(_, a)| a.clone()).collect(),
        n,
        act_dim,
        &device,
    );
    let mut optim = AdamConfig::new().init();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xcae);
    let mut last = f64::NAN;
    for _ in 0..cfg.steps {
        let h = cvae
            .encoder
            .forward(Tensor::cat(vec![act.clone(), ctx.clone()], 1));
        let mu = h.clone().slice([0..n, 0..cfg.latent]);
        let logvar = h.slice([0..n, cfg.latent..2 * cfg.latent]).clamp(-8.0, 8.0);
        let eps = tensor(
            (0..n * cfg.latent)
                .map(|_| gaussian(&mut rng) as f32)
                .collect(),
            n,
            cfg.latent,
            &device,
        );
        let z = mu.clone() + (logvar.clone() * 0.5).exp() * eps;
        let recon = cvae.decoder.forward(Tensor::cat(vec![z, ctx.clone()], 1));
        let mse = (recon - act.clone()).powf_scalar(2.0).mean();
        let kl =
            ((mu.powf_scalar(2.0) + logvar.clone().exp() - logvar - 1.0).sum_dim(1) * 0.5).mean();
        let loss = mse + kl * cfg.beta;
        last = to_vec(loss.clone().reshape([1, 1]).detach())
            .first()
            .copied()
            .unwrap_or(f32::NAN) as f64;
        let grads = GradientsParams::from_grads(loss.backward(), &cvae);
        cvae = optim.step(cfg.lr, cvae, grads);
    }
    Some((
        Policy {
            cvae,
            cfg: cfg.clone(),
            ctx_dim,
            act_dim,
            device,
        },
        last,
    ))
}

impl Policy {
    /// Decodes one action for `ctx` from z ~ N(0, I).
    pub fn sample(&self, ctx: &[f32], rng: &mut impl Rng) -> Vec<f32> {
        let z: Vec<f32> = (0..self.cfg.latent).map(|_| gaussian(rng) as f32).collect();
        let mut input = z;
        input.extend(ctx.iter().copied().take(self.ctx_dim));
        input.resize(self.cfg.latent + self.ctx_dim, 0.0);
        let x = tensor(input, 1, self.cfg.latent + self.ctx_dim, &self.device);
        let mut out = to_vec(self.cvae.decoder.forward(x).detach());
        out.resize(self.act_dim, 0.0);
        out
    }
}

/// An episode's action in crop units (see the module docs).
pub fn crop_action(r: &Record) -> Option<Vec<f32>> {
    let v = action_vector(r)?;
    let side = r.crop[2].min(r.crop[3]).max(1) as f64;
    let (x0, y0) = (r.crop[0] as f64, r.crop[1] as f64);
    Some(
        v.iter()
            .enumerate()
            .map(|(i, x)| match i {
                0 => ((x - x0) / side) as f32,
                1 => ((x - y0) / side) as f32,
                _ => (x / side) as f32,
            })
            .collect(),
    )
}

/// Back from crop units to an image affordance in `crop`.
pub fn affordance_in(action: &[f32], crop: [u32; 4]) -> ImageAffordance {
    let side = crop[2].min(crop[3]).max(1) as f64;
    let contact = Pixel {
        u: crop[0] as f64 + action.first().copied().unwrap_or(0.5) as f64 * side,
        v: crop[1] as f64 + action.get(1).copied().unwrap_or(0.5) as f64 * side,
    };
    let mut waypoints = vec![contact];
    waypoints.extend(action.get(2..).unwrap_or(&[]).chunks(2).map(|d| Pixel {
        u: contact.u + d[0] as f64 * side,
        v: contact.v + d.get(1).copied().unwrap_or(0.0) as f64 * side,
    }));
    ImageAffordance {
        contacts: vec![contact],
        waypoints,
    }
}

/// What behaviour cloning did.
#[derive(Clone, Debug, Serialize)]
pub struct BcRun {
    /// The training episodes' indices, nearest the goal first.
    pub trained_on: Vec<u64>,
    /// The final training loss.
    pub loss: f64,
    /// Success of each executed sample.
    pub success: Vec<bool>,
}

/// Executes a sampled `action` in a new trial `(task, scene, seed)` with
/// the crop, rotation and plane of the training episode `member`; whether
/// it succeeded.
fn run_sample(
    world: &mut SimWorld,
    action: &[f32],
    member: &Record,
    (task, scene, seed): (Task, SceneId, u64),
    grasps: vrb_robot::act::Grasps,
) -> Result<bool, CollectError> {
    let [x, y, w, h] = member.crop;
    let source = Source::Fixed {
        crop: PixelBox { x, y, w, h },
        affordance: affordance_in(action, member.crop),
    };
    let choice = Choice {
        only: member.rotation.clone().map(|rotation| Replay {
            contact: 0,
            rotation,
            plane: member.plane,
        }),
        ..Choice::handles_with(grasps)
    };
    let spec = EpisodeSpec::trial(task, scene, seed, 0.0);
    let cfg = PrimitiveConfig::default();
    Ok(run_source(world, &source, &spec, &cfg, &choice, true)?.success)
}

/// Trains on the top [`TOP`] of `records` (ranked against the goal image)
/// and executes `samples` samples on the scene (the paper: [`SAMPLES`]).
#[allow(clippy::too_many_arguments)]
pub fn behaviour_cloning(
    dir: &Path,
    world: &mut SimWorld,
    records: &[Record],
    task: Task,
    scene: SceneId,
    samples: usize,
    features: Features,
    reruns: &ReRuns,
) -> Result<BcRun, CollectError> {
    let seed = reruns.seed;
    let (ranked, frames) = rank_records(dir, world, records, task, scene, features)?;
    let top: Vec<&Record> = ranked
        .into_iter()
        .filter_map(|r| records.get(r.index as usize))
        .filter(|r| r.contact_index.is_some())
        .take(TOP)
        .collect();
    let mut pairs = Vec::new();
    for r in &top {
        let ctx = frames
            .iter()
            .find(|(i, _)| *i == r.index)
            .and_then(|(_, f)| f.first().cloned());
        if let (Some(c), Some(a)) = (ctx, crop_action(r)) {
            pairs.push((c, a));
        }
    }
    let bad = |why: String| CollectError::Bad {
        path: dir.to_path_buf(),
        why,
    };
    let cfg = CvaeConfig {
        seed,
        ..CvaeConfig::default()
    };
    let (policy, loss) = train(&pairs, &cfg).ok_or_else(|| {
        bad("behaviour cloning: no collected episode had a plan to learn from".into())
    })?;
    let (now, now_box) = world.view(task, scene, seed ^ 0x5ce0e, false)?;
    let crop = now_box.unwrap_or(PixelBox::centre_square(now.width(), now.height()));
    let ctx = features
        .of(&now, crop)
        .map_err(|e| bad(format!("the scene's features: {e}")))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xbc);
    let mut success = Vec::new();
    for s in 0..samples {
        let action = policy.sample(&ctx, &mut rng);
        let member = top
            .choose(&mut rng)
            .ok_or_else(|| bad("behaviour cloning: nothing to sample a grasp from".into()))?;
        let trial = (task, scene, reruns.trial_seed(member.index, 1 + s as u64));
        success.push(run_sample(world, &action, member, trial, reruns.grasps)?);
    }
    Ok(BcRun {
        trained_on: top.iter().map(|r| r.index).collect(),
        loss,
        success,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cvae_clones_actions_by_context() {
        // Two scenes (contexts), each with its own action cluster.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let means = [[0.2f32, 0.3, 0.1, 0.0], [0.8, 0.7, -0.1, 0.05]];
        let ctxs = [vec![1.0f32, 0.0, 0.0], vec![0.0, 1.0, 0.0]];
        let pairs: Vec<(Vec<f32>, Vec<f32>)> = (0..40)
            .map(|i| {
                let m = means[i % 2];
                let a = m
                    .iter()
                    .map(|x| x + 0.02 * gaussian(&mut rng) as f32)
                    .collect();
                (ctxs[i % 2].clone(), a)
            })
            .collect();
        let (policy, loss) = train(&pairs, &CvaeConfig::default()).unwrap();
        assert!(loss.is_finite() && loss < 0.05, "{loss}");
        for (ctx, m) in ctxs.iter().zip(means) {
            let samples: Vec<Vec<f32>> = (0..50).map(|_| policy.sample(ctx, &mut rng)).collect();
            for j in 0..4 {
                let mean = samples.iter().map(|s| s[j]).sum::<f32>() / 50.0;
                assert!((mean - m[j]).abs() < 0.08, "dim {j}: {mean} vs {}", m[j]);
            }
        }
        assert!(train(&[], &CvaeConfig::default()).is_none());
    }

    #[test]
    fn crop_units_round_trip() {
        let r: Record = serde_json::from_str(
            r#"{"index": 0, "seed": 0, "crop": [100, 20, 150, 150],
            "contacts": [[0, 0], [175, 95]], "waypoints": [[0, 0], [15, 0], [30, 0], [45, 0], [60, 0]],
            "contact_index": 1, "success": false, "distance_before": 1, "distance_after": 1,
            "failure": null, "first": "f.png", "last": null, "seconds": 1}"#,
        )
        .unwrap();
        let a = crop_action(&r).unwrap();
        assert!(
            (a[0] - 0.5).abs() < 1e-6 && (a[1] - 0.5).abs() < 1e-6 && (a[2] - 0.1).abs() < 1e-6
        );
        let back = affordance_in(&a, r.crop);
        assert!((back.contacts[0].u - 175.0).abs() < 1e-3);
        assert!((back.waypoints[4].u - 235.0).abs() < 1e-3);
    }
}
