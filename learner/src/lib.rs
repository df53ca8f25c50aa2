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
