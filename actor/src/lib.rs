//! `himaq-actor`: the actor process and the MuJoCo Adroit environments it steps.

pub mod assets;
pub mod bench;
pub mod clips;
pub mod env;
pub mod macro_actor;
pub mod mujoco;
pub mod record;
pub mod resimulate;
pub mod rollout;
