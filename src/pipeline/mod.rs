//! Planning and running builds: manifest → plan → bounded, ordered execution, with progress.

pub mod cache;
pub mod phases;
pub mod plan;
pub mod progress;
pub mod records;
pub mod run;
pub mod units;
