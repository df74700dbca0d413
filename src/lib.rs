//! openx-sound: Open X-Embodiment RLDS episodes with a generated, synchronized 16 kHz audio track.
//!
//! The flow is one-directional: a [`manifest`] becomes a plan ([`pipeline`]), the plan runs
//! episodes through [`source`] → [`transform`] → sink, and reports read what sinks wrote.
//! [`model`] is the plain data passed between stages and [`time`] holds the time rules.

pub mod atomic;
pub mod audit;
pub mod claim;
pub mod digest;
pub mod error;
pub mod export;
pub mod fetch;
pub mod fonts;
pub mod inspect;
pub mod interval;
pub mod loader;
pub mod manifest;
pub mod measure;
pub mod media;
pub mod model;
pub mod paths;
pub mod pipeline;
pub mod report;
pub mod sample;
pub mod sink;
pub mod skills;
pub mod source;
pub mod state;
pub mod time;
pub mod transform;

pub use error::{Error, Result};
