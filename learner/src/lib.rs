//! `himaq-learner`: the learner process (replay, codebook pretraining, RL updates,
//! weight broadcast, checkpoints). Its parts land with the codebook and RL issues.
