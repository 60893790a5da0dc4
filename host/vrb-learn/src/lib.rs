//! vrb-learn: robot learning with the affordance prior in the simulated
//! Franka Kitchen. [`prior`] proposes contacts and trajectories (VRB and the
//! baselines), [`episode`] runs one look-propose-plan-execute episode,
//! [`collect`] keeps episodes on disk (paradigm A, resumable),
//! [`table`] turns counts into success rates with confidence intervals.

pub mod bench;
pub mod collect;
pub mod episode;
pub mod knn;
pub mod prior;
pub mod table;
