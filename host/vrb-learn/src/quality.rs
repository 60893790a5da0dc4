//! Affordance quality without a robot: a prior's contact points on the
//! evaluation kitchen's rig images (sensor noise, the detector's crop, the
//! held-out scene or a development one, a fresh trial each time) against the handle's true
//! region from the simulator. Two figures per task: how many contacts land
//! on the handle's region, and their median pixel distance to the handle.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vrb_core::stats::median;
use vrb_model::predict::Engine;
use vrb_sim::{SceneId, Task};

use crate::crop::CropRule;
use crate::episode::{SimWorld, WorldError};
use crate::prior::{PriorKind, propose};
use crate::table::Rate;

/// Radius around the handle site that counts as the handle's region, metres
/// (a hand-width: the handle and the door just around it).
pub const HANDLE_RADIUS_M: f64 = 0.05;

/// One task's figures for one prior.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct TaskQuality {
    pub task: String,
    /// Trials run.
    pub trials: usize,
    /// Trials whose object the detector stand-in found (the rest are skipped).
    pub in_view: usize,
    /// Contact points proposed.
    pub contacts: usize,
    /// Of them, on the handle's region.
    pub hits: usize,
    /// `hits / contacts`.
    pub hit_rate: f64,
    /// Trials whose first (highest-ranked) contact is on the region, of
    /// the trials in view, with its Wilson interval.
    pub first_contact: Rate,
    /// Median pixel distance from a contact to the handle site's pixel.
    pub median_px: f64,
}

/// The figures of one prior over the tasks.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct QualityReport {
    pub prior: String,
    /// The model file, if the prior uses one.
    pub model: Option<String>,
    /// Per task.
    pub tasks: Vec<TaskQuality>,
    /// The handle region's radius, metres.
    pub radius_m: f64,
    /// The kitchen scene of the trials.
    pub scene: String,
    /// How the detector's box became the crop.
    pub crop: CropRule,
}

impl std::fmt::Display for QualityReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "affordance quality, {} prior{} (kitchen scene `{}`, rig cameras, `{}` crops, contacts within {:.0} cm of the handle):",
            self.prior,
            self.model
                .as_ref()
                .map(|m| format!(" ({m})"))
                .unwrap_or_default(),
            self.scene,
            self.crop.name(),
            self.radius_m * 100.0
        )?;
        writeln!(
            f,
            "  {:<14} {:>7} {:>9} {:>19} {:>24} {:>10}",
            "task", "in view", "contacts", "on handle", "first contact on handle", "median px"
        )?;
        for t in &self.tasks {
            writeln!(
                f,
                "  {:<14} {:>7} {:>9} {:>8} ({:>5.1} %) {:>6}/{:<3} [{:.2}, {:.2}] {:>10.1}",
                t.task,
                t.in_view,
                t.contacts,
                t.hits,
                100.0 * t.hit_rate,
                t.first_contact.successes,
                t.first_contact.n,
                t.first_contact.low,
                t.first_contact.high,
                t.median_px
            )?;
        }
        Ok(())
    }
}

/// What `bench affordance` prints: one report per prior.
#[derive(Clone, Debug, Default, Serialize)]
pub struct AffordanceRun {
    /// Per prior.
    pub reports: Vec<QualityReport>,
}

impl std::fmt::Display for AffordanceRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for r in &self.reports {
            write!(f, "{r}")?;
        }
        Ok(())
    }
}

/// Which trials `bench affordance` scores.
#[derive(Clone, Debug)]
pub struct QualityTrials {
    /// The tasks, each scored on its own.
    pub tasks: Vec<Task>,
    /// Fresh trials per task.
    pub trials: usize,
    /// The trial seeds derive from it.
    pub seed: u64,
    /// The kitchen scene (the held-out one for reported figures; a
    /// training seed or `default` to develop on).
    pub scene: SceneId,
}

/// Scores `kind` (with `engine` for the model's priors) on fresh trials of
/// each task, with the world's crop rule.
pub fn affordance_quality(
    world: &mut SimWorld,
    kind: PriorKind,
    engine: Option<&Engine>,
    t: &QualityTrials,
) -> Result<Vec<TaskQuality>, WorldError> {
    let (tasks, trials, seed) = (&t.tasks, t.trials, t.seed);
    let mut out = Vec::new();
    for &task in tasks {
        let mut q = TaskQuality {
            task: task.name().into(),
            trials,
            in_view: 0,
            contacts: 0,
            hits: 0,
            hit_rate: 0.0,
            first_contact: Rate::new(0, 0),
            median_px: f64::NAN,
        };
        let mut first_hits = 0;
        let mut dists = Vec::new();
        for i in 0..trials {
            let ti = Task::ALL.iter().position(|x| *x == task).unwrap_or(0) as u64;
            let trial = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (i as u64) ^ (ti << 56);
            let (rgb, crop, truth) = world.scored_view(task, t.scene, trial, HANDLE_RADIUS_M)?;
            let Some(crop) = crop else { continue };
            q.in_view += 1;
            let mut rng = ChaCha8Rng::seed_from_u64(trial ^ 0xaffd);
            let a = propose(kind, engine, &rgb, crop, 0.0, None, &mut rng).map_err(WorldError)?;
            for (k, c) in a.contacts.iter().enumerate() {
                let (u, v) = (c.u.floor(), c.v.floor());
                let inside =
                    u >= 0.0 && v >= 0.0 && (u as u32) < truth.width && (v as u32) < truth.height;
                let hit = inside && truth.region[(v as u32 * truth.width + u as u32) as usize];
                q.contacts += 1;
                q.hits += hit as usize;
                if k == 0 {
                    first_hits += hit as u32;
                }
                if let Some(s) = truth.site_px {
                    dists.push(((c.u - s[0]).powi(2) + (c.v - s[1]).powi(2)).sqrt());
                }
            }
        }
        q.hit_rate = q.hits as f64 / q.contacts.max(1) as f64;
        q.first_contact = Rate::new(first_hits, q.in_view as u32);
        q.median_px = median(&mut dists).unwrap_or(f64::NAN);
        out.push(q);
    }
    Ok(out)
}
