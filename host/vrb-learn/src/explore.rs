//! Paradigms B (reward-free exploration) and C (goal reaching): collect N0
//! episodes with the prior, rank everything collected so far (B: by
//! environment change with the robot masked, most first; C: by the last
//! frame's feature distance to the goal image, nearest first), fit the top
//! K ([`crate::elite`]), and run J iterations of Ns episodes that sample the
//! fit with probability 1 - p and the prior with p.
//!
//! The episodes go into a collection folder ([`crate::collect`]) whose
//! header names the loop and its settings; each record carries its
//! iteration, whether it came from the fit, its change and goal distance.
//! The fit for an iteration is recomputed from the records before it, so an
//! interrupted loop resumes to the same episodes.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vrb_model::predict::PixelBox;
use vrb_robot::act::Choice;

use crate::collect::{CollectError, Record, Target, append, episode_seed, open, run_recorded};
use crate::elite;
use crate::episode::{SimWorld, Source};
use crate::knn::{distance, pixel_features};
use crate::table::Rate;

/// Elite size K (the paper's).
pub const ELITE_K: usize = 10;
/// Probability p of asking the prior rather than the fit (the paper's).
pub const P_PRIOR: f64 = 0.35;
/// Fitting iterations J (the paper's).
pub const ITERATIONS: u32 = 2;

/// What the loop ranks by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Ranking {
    /// Paradigm B: environment change, most first.
    Change,
    /// Paradigm C: distance of the last frame to the goal image, nearest first.
    Goal,
}

impl Ranking {
    /// The paradigm's name (`explore`, `goal`).
    pub fn name(self) -> &'static str {
        match self {
            Ranking::Change => "explore",
            Ranking::Goal => "goal",
        }
    }

    /// Higher is better.
    fn score(self, r: &Record) -> f64 {
        match self {
            Ranking::Change => r.change.unwrap_or(0.0),
            Ranking::Goal => -r.goal_distance.unwrap_or(f64::INFINITY),
        }
    }
}

/// The loop's settings.
#[allow(missing_docs)]
pub struct LoopPlan<'a> {
    /// Task, prior, model, scene, seed.
    pub target: Target<'a>,
    /// Initial episodes N0.
    pub n0: u64,
    /// Episodes per iteration Ns.
    pub ns: u64,
    /// Iterations J.
    pub iterations: u32,
    /// Elite size K.
    pub k: usize,
    /// Probability of the prior in the iterations.
    pub p_prior: f64,
    pub ranking: Ranking,
}

impl LoopPlan<'_> {
    /// Episodes in all.
    pub fn total(&self) -> u64 {
        self.n0 + self.ns * self.iterations as u64
    }

    /// The iteration of episode `index` (0: the initial collection).
    pub fn iteration_of(&self, index: u64) -> u32 {
        if index < self.n0 || self.ns == 0 {
            0
        } else {
            (1 + (index - self.n0) / self.ns).min(self.iterations as u64) as u32
        }
    }

    fn settings(&self) -> String {
        format!(
            "{} n0={} ns={} j={} k={} p={}",
            self.ranking.name(),
            self.n0,
            self.ns,
            self.iterations,
            self.k,
            self.p_prior
        )
    }
}

/// One iteration's figures.
#[derive(Clone, Debug, Serialize)]
pub struct IterationStats {
    /// Iteration (0: initial).
    pub iteration: u32,
    /// Task successes (for B: coincidental) among its episodes.
    pub success: Rate,
    /// Episodes that sampled the fit.
    pub from_fit: u64,
    /// Mean environment change.
    pub mean_change: f64,
    /// Mean goal distance (when known).
    pub mean_goal_distance: Option<f64>,
}

/// The loop's result.
#[derive(Clone, Debug, Serialize)]
pub struct LoopRun {
    /// Paradigm name.
    pub paradigm: &'static str,
    /// Per iteration.
    pub iterations: Vec<IterationStats>,
    /// Every episode.
    #[serde(skip)]
    pub records: Vec<Record>,
}

/// `records` ranked best first by `ranking` (ties: earlier first).
pub fn rank(records: &[Record], ranking: Ranking) -> Vec<&Record> {
    let mut v: Vec<&Record> = records.iter().collect();
    v.sort_by(|a, b| {
        ranking
            .score(b)
            .total_cmp(&ranking.score(a))
            .then(a.index.cmp(&b.index))
    });
    v
}

/// Runs (or resumes) the loop in `dir`. `goal` is the goal image's pixel
/// features (needed by C; B records the distance when given it).
pub fn run_loop(
    dir: &Path,
    world: &mut SimWorld,
    plan: &LoopPlan,
    goal: Option<&[f32]>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<LoopRun, CollectError> {
    if plan.ranking == Ranking::Goal && goal.is_none() {
        return Err(CollectError::Bad {
            path: dir.to_path_buf(),
            why: "goal reaching needs a goal image".into(),
        });
    }
    let t = &plan.target;
    let mut records = open(dir, &t.header(Some(plan.settings())))?;
    let total = plan.total();
    progress(records.len() as u64, total);
    while (records.len() as u64) < total {
        let index = records.len() as u64;
        let seed = episode_seed(t.seed, index);
        let iteration = plan.iteration_of(index);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0e11_7e00);
        let fit = if iteration > 0 && rng.random::<f64>() >= plan.p_prior {
            let start = (plan.n0 + plan.ns * (iteration as u64 - 1)) as usize;
            elite::fit(&rank(&records[..start], plan.ranking), plan.k)
        } else {
            None
        };
        let (source, choice) = match &fit {
            Some(f) => {
                let (m, affordance, replay) = elite::sample(f, &mut rng);
                let [x, y, w, h] = m.crop;
                (
                    Source::Fixed {
                        crop: PixelBox { x, y, w, h },
                        affordance,
                    },
                    Choice {
                        only: replay,
                        ..t.choice()
                    },
                )
            }
            None => (t.prior_source(), t.choice()),
        };
        let (mut r, ep) = run_recorded(dir, world, index, seed, t.task, t.scene, &source, &choice)?;
        r.iteration = iteration;
        r.from_fit = fit.is_some();
        r.goal_distance = goal.and_then(|g| {
            ep.last
                .as_ref()
                .map(|img| distance(&pixel_features(img), g))
        });
        append(dir, &r)?;
        records.push(r);
        progress(records.len() as u64, total);
    }
    Ok(LoopRun {
        paradigm: plan.ranking.name(),
        iterations: iteration_stats(&records, plan),
        records,
    })
}

fn iteration_stats(records: &[Record], plan: &LoopPlan) -> Vec<IterationStats> {
    (0..=plan.iterations)
        .map(|it| {
            let rs: Vec<&Record> = records.iter().filter(|r| r.iteration == it).collect();
            let n = rs.len().max(1) as f64;
            let goals: Vec<f64> = rs.iter().filter_map(|r| r.goal_distance).collect();
            IterationStats {
                iteration: it,
                success: Rate::new(
                    rs.iter().filter(|r| r.success).count() as u32,
                    rs.len() as u32,
                ),
                from_fit: rs.iter().filter(|r| r.from_fit).count() as u64,
                mean_change: rs.iter().filter_map(|r| r.change).sum::<f64>() / n,
                mean_goal_distance: (!goals.is_empty())
                    .then(|| goals.iter().sum::<f64>() / goals.len() as f64),
            }
        })
        .collect()
}

/// Cumulative successes after each episode: the learning curve's points.
pub fn cumulative_successes(records: &[Record]) -> Vec<(f64, f64)> {
    let mut n = 0.0;
    records
        .iter()
        .enumerate()
        .map(|(i, r)| {
            if r.success {
                n += 1.0;
            }
            ((i + 1) as f64, n)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prior::PriorKind;
    use vrb_sim::Task;

    fn rec(index: u64, change: f64, goal: f64) -> Record {
        let mut r: Record = serde_json::from_str(&format!(
            r#"{{"index": {index}, "seed": 0, "crop": [0, 0, 150, 150],
            "contacts": [[1, 2]], "waypoints": [[1, 2]], "success": {},
            "distance_before": 1, "distance_after": 1, "failure": null,
            "first": "f.png", "last": null, "seconds": 1}}"#,
            index.is_multiple_of(3)
        ))
        .unwrap();
        r.change = Some(change);
        r.goal_distance = Some(goal);
        r
    }

    #[test]
    fn rankings_order_by_change_or_goal_and_iterations_follow_the_counts() {
        let rs = vec![rec(0, 0.1, 5.0), rec(1, 0.5, 9.0), rec(2, 0.5, 1.0)];
        let by_change: Vec<u64> = rank(&rs, Ranking::Change).iter().map(|r| r.index).collect();
        assert_eq!(by_change, vec![1, 2, 0]);
        let by_goal: Vec<u64> = rank(&rs, Ranking::Goal).iter().map(|r| r.index).collect();
        assert_eq!(by_goal, vec![2, 0, 1]);
        let plan = LoopPlan {
            target: Target::new(Task::Light, PriorKind::Random, 0),
            n0: 4,
            ns: 3,
            iterations: 2,
            k: 2,
            p_prior: 0.35,
            ranking: Ranking::Change,
        };
        assert_eq!(plan.total(), 10);
        let its: Vec<u32> = (0..10).map(|i| plan.iteration_of(i)).collect();
        assert_eq!(its, vec![0, 0, 0, 0, 1, 1, 1, 2, 2, 2]);
        assert_eq!(
            cumulative_successes(&rs),
            vec![(1.0, 1.0), (2.0, 1.0), (3.0, 1.0)]
        );
    }
}
