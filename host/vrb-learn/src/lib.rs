//! vrb-learn: robot learning with the affordance prior in the simulated
//! Franka Kitchen. [`prior`] proposes contacts and trajectories (VRB and the
//! baselines), [`episode`] runs one look-propose-plan-execute episode,
//! [`collect`] keeps episodes on disk (paradigm A, resumable),
//! [`table`] turns counts into success rates with confidence intervals,
//! [`action_space`] and [`dqn`] are paradigm D's discrete affordance actions
//! and the Q-learner over them.

pub mod action_space;
pub mod bench;
pub mod change;
pub mod collect;
pub mod dqn;
pub mod elite;
pub mod episode;
pub mod explore;
pub mod knn;
pub mod prior;
pub mod rl;
pub mod table;
