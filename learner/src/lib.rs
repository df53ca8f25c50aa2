//! `himaq-learner`: the learner process's parts. Today: the offline stage that
//! learns the codebooks ([`pretrain`]); the RL algorithms land with their issue.

pub mod pretrain;
