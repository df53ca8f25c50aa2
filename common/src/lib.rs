//! `himaq-common`: what every HiMAQ process shares.
//!
//! - [`codebook`]: the macro-action VQ-VAE (HiMAQ's two levels, MAQ's one);
//! - [`task`]: the four Adroit tasks and their dimensions;
//! - [`config`]: typed run configuration (TOML + `--set` overrides, validated);
//! - [`cpu`]: this process's CPU time;
//! - [`logging`]: the tracing subscriber every binary installs;
//! - [`transport`]: the run's iceoryx2 services;
//! - [`torch_runtime`]: libtorch facts and device selection;
//! - [`demos`]: finding and loading demonstration files;
//! - [`digest`]: sha256 of files' contents;
//! - [`expert_policy`]: DAPG's expert policies, read and run;
//! - [`metrics`]: human-likeness distances (DTW today);
//! - [`messages`]: what crosses process boundaries, and its wire layouts;
//! - [`policy`]: the policy over codes and its flat parameters;
//! - [`plot`]: SVG line plots for run folders;
//! - [`run_dir`]: run folders and their metrics log;
//! - [`seeds`]: reproducible seeds and evaluation episodes' seed ranges;
//! - [`reference`]: the Python reference implementations tests compare against.

pub mod codebook;
pub mod config;
pub mod cpu;
pub mod demos;
pub mod digest;
pub mod expert_policy;
pub mod logging;
pub mod messages;
pub mod metrics;
pub mod nets;
pub mod plot;
pub mod policy;
pub mod reference;
pub mod run_dir;
pub mod seeds;
pub mod task;
pub mod testing;
pub mod torch_runtime;
pub mod transport;

pub use task::Task;
