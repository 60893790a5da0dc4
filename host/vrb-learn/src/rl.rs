//! Paradigm D, the affordance action space: query the prior q times on the
//! reset scene, fit N_c contact and N_tau trajectory centres
//! ([`crate::action_space`]), then learn which of the N_c x N_tau actions
//! reaches the goal with DQN ([`crate::dqn`]).
//!
//! State: the first frame's pixel features. Reward: the fraction of the
//! first frame's feature distance to the goal image that the episode
//! removed (1 - d(last, goal) / d(first, goal); 0 when nothing moved,
//! negative when the scene moved away from the goal). Each episode is one
//! action, so each transition is terminal.
//!
//! Files: a collection folder ([`crate::collect`]) with `space.json` (the
//! fitted centres, written once, atomically); the records carry the action
//! and reward. On resume the agent is rebuilt by replaying the stored
//! transitions through the same update schedule, then goes on.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::action_space::ActionSpace;
use crate::collect::{CollectError, Record, Target, append, episode_seed, open, run_recorded};
use crate::crop::sub_crop;
use crate::dqn::{Dqn, DqnConfig, Transition};
use crate::episode::{SimWorld, Source};
use crate::knn::{distance, pixel_features};
use crate::prior::{CONTACT_SIGMA, propose};

/// Prior queries q (the paper's).
pub const QUERIES: usize = 2000;
/// Centres per mixture, N_c = N_tau (the paper's).
pub const CENTRES: usize = 4;
/// DQN updates after each episode.
pub const UPDATES_PER_EPISODE: usize = 8;

/// The loop's settings.
#[allow(missing_docs)]
pub struct RlPlan<'a> {
    /// Task, prior, model, scene, seed.
    pub target: Target<'a>,
    /// Prior queries.
    pub queries: usize,
    /// Centres per mixture.
    pub centres: usize,
    pub episodes: u64,
    /// The learner.
    pub dqn: DqnConfig,
}

/// The loop's result.
#[derive(Clone, Debug, Serialize)]
pub struct RlRun {
    /// The action space.
    pub space: ActionSpace,
    /// The greedy action at the end and its Q-values.
    pub greedy: usize,
    /// Q-values of the first frame at the end.
    pub q_values: Vec<f32>,
    /// Every episode.
    #[serde(skip)]
    pub records: Vec<Record>,
}

fn io(path: &Path, e: impl std::fmt::Display) -> CollectError {
    CollectError::Io {
        path: path.to_path_buf(),
        err: e.to_string(),
    }
}

/// The reward of an episode that went from `first` to `last` features.
pub fn reward(first: &[f32], last: &[f32], goal: &[f32]) -> f64 {
    let d0 = distance(first, goal);
    if !d0.is_finite() || d0 <= 1e-9 {
        return 0.0;
    }
    (1.0 - distance(last, goal) / d0).clamp(-1.0, 1.0)
}

/// Builds (or reads back) the action space for the plan's scene.
fn action_space(
    dir: &Path,
    world: &mut SimWorld,
    plan: &RlPlan,
) -> Result<ActionSpace, CollectError> {
    let p = dir.join("space.json");
    if p.exists() {
        let text = std::fs::read_to_string(&p).map_err(|e| io(&p, e))?;
        return serde_json::from_str(&text).map_err(|e| CollectError::Bad {
            path: p.clone(),
            why: e.to_string(),
        });
    }
    let t = &plan.target;
    let (obs, base) = world.observe_view(t.task, t.scene, t.seed, false)?;
    let base = base.ok_or_else(|| CollectError::Bad {
        path: dir.to_path_buf(),
        why: format!("the {} is not in view", plan.target.task.name()),
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(plan.target.seed ^ 0xac7);
    let mut proposals = Vec::with_capacity(plan.queries);
    for _ in 0..plan.queries {
        let crop = sub_crop(base, &mut rng);
        let a = propose(
            plan.target.prior,
            plan.target.engine,
            &obs.rgb,
            crop,
            CONTACT_SIGMA,
            t.travel
                .map(|v| v.pixels_in(crop, &obs.depth, obs.calibration.intrinsics.fx)),
            &mut rng,
        )
        .map_err(|e| CollectError::Bad {
            path: dir.to_path_buf(),
            why: format!("prior: {e}"),
        })?;
        proposals.push(a);
    }
    let mut space = ActionSpace::fit(&proposals, plan.centres, plan.centres, plan.target.seed)
        .map_err(|e| CollectError::Bad {
            path: dir.to_path_buf(),
            why: e.to_string(),
        })?;
    space.crop = [base.x, base.y, base.w, base.h];
    let text = serde_json::to_string_pretty(&space).map_err(|e| io(&p, e))?;
    vrb_durable::write_atomic(&p, text.as_bytes()).map_err(|e| io(&p, e))?;
    // What was written, read back: a resumed run then acts exactly as this one
    // (a float's last digit can change through JSON).
    serde_json::from_str(&text).map_err(|e| CollectError::Bad {
        path: p.clone(),
        why: e.to_string(),
    })
}

fn features_of(dir: &Path, rel: &str) -> Result<Vec<f32>, CollectError> {
    let p = dir.join(rel);
    let img = image::open(&p).map_err(|e| io(&p, e))?.to_rgb8();
    Ok(pixel_features(&img))
}

/// One terminal transition from `state` by action `a`, then the updates.
fn learn(agent: &mut Dqn, state: &[f32], a: usize, reward: f64, next: Vec<f32>) {
    agent.remember(Transition {
        state: state.to_vec(),
        action: a,
        reward: reward as f32,
        next,
        done: true,
    });
    for _ in 0..UPDATES_PER_EPISODE {
        agent.update();
    }
}

/// Episode `index` with action `a` of `space` from `(state, goal)`: its
/// record (action, reward, goal distance filled in) and the last frame's
/// features.
fn rl_episode(
    dir: &Path,
    world: &mut SimWorld,
    plan: &RlPlan,
    space: &ActionSpace,
    index: u64,
    a: usize,
    (state, goal): (&[f32], &[f32]),
) -> Result<(Record, Vec<f32>), CollectError> {
    let [x, y, w, h] = space.crop;
    let affordance = space.action(a).ok_or_else(|| CollectError::Bad {
        path: dir.to_path_buf(),
        why: format!("action {a} is outside the {}-action space", space.len()),
    })?;
    let source = Source::Fixed {
        crop: vrb_model::predict::PixelBox { x, y, w, h },
        affordance,
    };
    let t = &plan.target;
    let seed = episode_seed(t.seed, index);
    let (mut r, ep) = run_recorded(
        dir,
        world,
        index,
        seed,
        t.task,
        t.scene,
        &source,
        &t.choice(),
    )?;
    let first = ep
        .first
        .as_ref()
        .map(pixel_features)
        .unwrap_or(state.to_vec());
    let last = ep
        .last
        .as_ref()
        .map(pixel_features)
        .unwrap_or(first.clone());
    let rew = reward(&first, &last, goal);
    r.action = Some(a);
    r.reward = Some(rew);
    r.goal_distance = Some(distance(&last, goal));
    Ok((r, last))
}

/// Runs (or resumes) the loop in `dir` toward the goal image's pixel
/// features `goal`.
pub fn run_rl(
    dir: &Path,
    world: &mut SimWorld,
    plan: &RlPlan,
    goal: &[f32],
    progress: &mut dyn FnMut(u64, u64),
) -> Result<RlRun, CollectError> {
    let t = &plan.target;
    let mut records = open(
        dir,
        &t.header(Some(format!(
            "dqn q={} centres={} lr={} hidden={}",
            plan.queries, plan.centres, plan.dqn.lr, plan.dqn.hidden
        ))),
    )?;
    let space = action_space(dir, world, plan)?;
    let (rgb, _) = world.view(plan.target.task, plan.target.scene, plan.target.seed, false)?;
    let state = pixel_features(&rgb);
    let mut agent = Dqn::new(
        state.len(),
        space.len(),
        DqnConfig {
            seed: plan.target.seed,
            ..plan.dqn.clone()
        },
    );
    // Rebuild the agent from what was stored.
    for r in &records {
        let _ = agent.act(&state);
        let (Some(a), Some(rew)) = (r.action, r.reward) else {
            return Err(CollectError::Bad {
                path: dir.join("episodes.jsonl"),
                why: format!("episode {} has no action or reward", r.index),
            });
        };
        let next = match &r.last {
            Some(rel) => features_of(dir, rel)?,
            None => state.clone(),
        };
        learn(&mut agent, &state, a, rew, next);
    }
    progress(records.len() as u64, plan.episodes);
    while (records.len() as u64) < plan.episodes {
        let a = agent.act(&state);
        let (r, last) = rl_episode(
            dir,
            world,
            plan,
            &space,
            records.len() as u64,
            a,
            (&state, goal),
        )?;
        learn(&mut agent, &state, a, r.reward.unwrap_or(0.0), last);
        append(dir, &r)?;
        records.push(r);
        progress(records.len() as u64, plan.episodes);
    }
    Ok(RlRun {
        greedy: agent.greedy(&state),
        q_values: agent.q_values(&state),
        space,
        records,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reward_is_the_share_of_the_goal_distance_removed() {
        let (first, goal) = (vec![0.0, 0.0], vec![1.0, 0.0]);
        assert_eq!(reward(&first, &first, &goal), 0.0);
        assert!((reward(&first, &[0.75, 0.0], &goal) - 0.75).abs() < 1e-9);
        assert!(reward(&first, &[-1.0, 0.0], &goal) < 0.0);
        // Already at the goal: nothing to gain.
        assert_eq!(reward(&goal, &first, &goal), 0.0);
    }
}
