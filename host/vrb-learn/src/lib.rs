//! vrb-learn: robot learning with the affordance prior in the simulated
//! Franka Kitchen, the paper's four paradigms.
//!
//! - [`prior`] proposes contacts and trajectories (VRB and the baselines);
//!   [`episode`] runs one look-propose-plan-execute episode.
//! - A: [`collect`] keeps episodes on disk (resumable), [`knn`] re-runs the
//!   nearest to a goal image, [`bc`] clones the nearest with a CVAE.
//! - B, C: [`explore`] runs the elite loop ranked by [`change`]
//!   (environment change, robot masked) or by goal distance, fitting
//!   [`elite`].
//! - D: [`action_space`] turns prior queries into 16 discrete actions,
//!   [`rl`] learns over them with [`dqn`].
//! - [`table`] turns counts into success rates with confidence intervals;
//!   [`bench`] is the simulation table and its learning curves.

pub mod action_space;
pub mod bc;
pub mod bench;
pub mod change;
pub mod collect;
pub mod crop;
pub mod dqn;
pub mod elite;
pub mod episode;
pub mod explore;
pub mod knn;
pub mod prior;
pub mod quality;
pub mod report;
pub mod rl;
pub mod table;
