//! The `.vrbq` model blob: format, validation, execution (and, with `alloc`,
//! the writer and arena planner used by host tools).

pub mod bind;
pub mod card;
pub mod exec;
pub mod format;
pub mod load;
pub mod prepared;
pub mod workers;
#[cfg(feature = "alloc")]
pub mod write;

pub use exec::{MAX_CONTACTS, MAX_WAYPOINTS, RawOutputs, RunError};
pub use load::{LoadError, MAX_MACS, Model};
pub use prepared::{Prepared, PreparedSizes};
