//! Planning and running builds: manifest → plan → bounded, ordered execution, with progress.

pub mod cache;
pub mod calibrate;
pub mod cost;
pub mod phases;
pub mod plan;
pub mod progress;
pub mod records;
pub mod resources;
pub mod run;
pub mod units;
