//! What `vrb-host run` reports in the simulator: one record per attempt
//! and the run's totals, each `Serialize` (the `--json` object) with a
//! `Display` (the text).

use std::fmt;

use serde::Serialize;
use vrb_robot::act::{PlanSummary, Rejected};
use vrb_robot::camera::Pixel;

use crate::episode::Episode;

/// One attempt of a run.
#[derive(Clone, Debug, Serialize)]
pub struct AttemptReport {
    /// Attempt index.
    pub attempt: u32,
    /// The crop `[x, y, w, h]` (pixels).
    pub crop_box: [u32; 4],
    /// The prior's contacts (image pixels).
    pub contacts: Vec<[f64; 2]>,
    /// The prior's waypoints (image pixels).
    pub waypoints: Vec<[f64; 2]>,
    /// The task's distance to its goal before the attempt.
    pub task_distance_before: f64,
    /// The handle's true position (diagnostics only; never read by the policy).
    pub handle_base_m: Option<[f64; 3]>,
    /// The refused tries.
    pub rejected: Vec<Rejected>,
    /// The plan, when one was found.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan: Option<PlanSummary>,
    /// Why no plan was found, or why execution stopped.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Tracking error at each stop, metres (executed without error).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracking_error_m: Option<Vec<f64>>,
    /// The task's distance to its goal after execution.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task_distance_after: Option<f64>,
    /// Whether the task reached its goal (executed attempts).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub success: Option<bool>,
    /// The task's name (for the text).
    #[serde(skip)]
    pub task: &'static str,
}

impl AttemptReport {
    /// The report of attempt `attempt`'s episode; `executed`: the plan ran
    /// (not a dry run).
    pub fn new(attempt: u32, ep: &Episode, task: &'static str, executed: bool) -> Self {
        let pts = |v: &[Pixel]| v.iter().map(|p| [p.u, p.v]).collect::<Vec<_>>();
        let c = ep.crop;
        let plan = ep.chosen.as_ref().map(PlanSummary::from);
        let ran = executed && plan.is_some();
        let error = match (&plan, ran) {
            (None, _) => Some(ep.failure.clone().unwrap_or_default()),
            (Some(_), true) => ep.failure.clone(),
            (Some(_), false) => None,
        };
        AttemptReport {
            attempt,
            crop_box: [c.x, c.y, c.w, c.h],
            contacts: pts(&ep.affordance.contacts),
            waypoints: pts(&ep.affordance.waypoints),
            task_distance_before: ep.distance_before,
            handle_base_m: ep.handle_base_m,
            rejected: ep.rejected.clone(),
            tracking_error_m: (ran && ep.failure.is_none()).then(|| ep.tracking_error_m.clone()),
            task_distance_after: ran.then_some(ep.distance_after),
            success: ran.then_some(ep.success),
            plan,
            error,
            task,
        }
    }
}

impl fmt::Display for AttemptReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let i = self.attempt;
        let Some(plan) = &self.plan else {
            return writeln!(f, "attempt {i}: {}", self.error.as_deref().unwrap_or(""));
        };
        let [x, y, w, h] = self.crop_box;
        let [u, v] = self
            .contacts
            .get(plan.contact_index)
            .copied()
            .unwrap_or([f64::NAN; 2]);
        writeln!(
            f,
            "attempt {i}: crop {x},{y},{w},{h}; contact ({u:.1}, {v:.1}) px"
        )?;
        write!(f, "{plan}")?;
        let (Some(after), Some(success)) = (self.task_distance_after, self.success) else {
            return Ok(());
        };
        match (&self.error, &self.tracking_error_m) {
            (Some(e), _) => writeln!(f, "  execution stopped: {e}")?,
            (None, Some(t)) => {
                let mm: Vec<i64> = t.iter().map(|e| (e * 1000.0).round() as i64).collect();
                writeln!(f, "  executed: tracking error at each stop {mm:?} mm")?
            }
            (None, None) => {}
        }
        let verdict = if success { "success" } else { "not reached" };
        writeln!(
            f,
            "  {}: distance to goal {:.3} -> {after:.3}: {verdict}",
            self.task, self.task_distance_before
        )
    }
}

/// A run's attempts and totals.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct RunReport {
    /// The link (`sim`).
    pub link: String,
    /// The arm.
    pub robot: &'static str,
    pub task: &'static str,
    /// The model's path.
    pub model: String,
    /// The engine (`int8`, `f32`, ...).
    pub engine: String,
    /// Planned only.
    pub dry_run: bool,
    /// Every attempt.
    pub attempts: Vec<AttemptReport>,
    /// Attempts that reached the goal.
    pub successes: usize,
    /// successes / attempts (none for a dry run).
    pub success_rate: Option<f64>,
    /// Wall time, seconds.
    pub seconds: f64,
}

impl fmt::Display for RunReport {
    /// The totals line (each attempt prints its own as it ends).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.dry_run {
            return Ok(());
        }
        let n = self.attempts.len();
        writeln!(
            f,
            "{}: {}/{n} attempts succeeded ({:.0} s)",
            self.task, self.successes, self.seconds
        )
    }
}
