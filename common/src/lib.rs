//! `himaq-common`: what every HiMAQ process shares.
//!
//! - [`task`]: the four Adroit tasks and their dimensions;
//! - [`config`]: typed run configuration (TOML + `--set` overrides, validated);
//! - [`logging`]: the tracing subscriber every binary installs;
//! - [`torch_runtime`]: libtorch facts and device selection;
//! - [`demos`]: finding and loading demonstration files;
//! - [`reference`]: the Python reference implementations tests compare against.

pub mod config;
pub mod demos;
pub mod logging;
pub mod reference;
pub mod task;
pub mod torch_runtime;

pub use task::Task;
