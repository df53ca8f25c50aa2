//! `himaq-learner`: the learner process's parts: the offline stage that learns the
//! codebooks ([`pretrain`]), the human data of the RL stage ([`human_data`]),
//! replay, the RL algorithms ([`algos`]), the receive-update-broadcast loop
//! ([`runtime`]) with its checkpoints ([`checkpoint`]) and evaluation rounds
//! ([`evaluation`]).

pub mod algos;
pub mod bench;
pub mod checkpoint;
pub mod curves;
pub mod evaluation;
pub mod fused;
pub mod human_data;
pub mod optim;
pub mod parallel;
pub mod pretrain;
pub mod replay;
pub mod runtime;
pub mod update_bench;

/// libtorch's random generator is global to the process: the tests that seed it
/// or draw from it (every network's initialisation does) take this lock, so that
/// a test comparing two seeded runs sees no other test's draws in between.
#[cfg(test)]
pub(crate) fn torch_rng_lock() -> std::sync::MutexGuard<'static, ()> {
    static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}
