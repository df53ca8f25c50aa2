//! `himaq-learner`: the learner process's parts: the offline stage that learns the
//! codebooks ([`pretrain`]), replay, the receive-update-broadcast loop
//! ([`runtime`]) and its pluggable update step ([`update`]).

pub mod bench;
pub mod pretrain;
pub mod replay;
pub mod runtime;
pub mod update;
