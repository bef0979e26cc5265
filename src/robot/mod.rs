//! Robot data in and out. [`msgs`] decodes (and encodes) the ROS 2 messages a robot publishes —
//! images, camera info, odometry — from CDR ([`cdr`]), with no dependencies, so an app that gets
//! raw CDR from its ROS 2 client can feed [`crate::Navigator`] directly. With feature `mcap`,
//! `replay` reads ROS 2 bags (MCAP) and `record` writes runs that open in Foxglove; with `live`,
//! `live` streams the same topics to the Foxglove app while a run goes. `hub`
//! resolves `hf:owner/name` weights in the Hugging Face cache (feature `hf`). See
//! `docs/ROBOT.md`.

pub mod cdr;
pub mod hub;
#[cfg(feature = "live")]
pub mod live;
pub mod msgs;
#[cfg(feature = "mcap")]
pub mod record;
#[cfg(feature = "mcap")]
pub mod replay;
