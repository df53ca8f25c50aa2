//! The RL algorithms, one file each. Over subaction codes: [`discrete_sac`]
//! (MAQ's "RLPD" when half of every batch is human data, plain SAC when none is)
//! and [`iql`] (with MAQ's [`behaviour_prior`]). Over primitive actions, the
//! paper's comparators: [`continuous_sac`] (reference RLPD, and SAC),
//! [`continuous_iql`] and [`bc`].
//! The learner loop drives the RL ones through [`Algorithm`].

pub mod bc;
pub mod behaviour_prior;
pub mod continuous_iql;
pub mod continuous_sac;
pub mod discrete_sac;
pub mod iql;
pub mod networks;

#[cfg(test)]
mod continuous_tests;
#[cfg(test)]
mod tests;

use std::collections::HashMap;

use himaq_common::policy::PolicyNet;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{TchError, Tensor};

use crate::optim::Adam;
use crate::replay::{Batch, Replay};

/// The data an update may draw from.
pub struct Data<'a> {
    pub online: &'a Replay,
    /// Relabelled human windows (empty for SAC).
    pub human: &'a Replay,
}

/// A batch of `n` rows drawn uniformly over the human data and the online
/// replay together (each row from the human data with probability
/// |human| / (|human| + |online|)); None while both hold fewer than `n`.
pub(crate) fn sample_uniform_over_both(
    data: &Data<'_>,
    n: usize,
    rng: &mut ChaCha8Rng,
    device: tch::Device,
) -> Option<Batch> {
    let (human, online) = (data.human.len(), data.online.len());
    if human + online < n {
        return None;
    }
    let from_human = (0..n)
        .filter(|_| rng.gen_range(0..human + online) < human)
        .count();
    let human_rows = data.human.sample_indices(from_human, rng);
    let online_rows = data.online.sample_indices(n - from_human, rng);
    Some(Batch::gather(
        &[(data.human, &human_rows), (data.online, &online_rows)],
        device,
    ))
}

/// Named figures of one update (losses, Q estimates, entropy), for metrics.
#[derive(Debug, Clone, Default)]
pub struct UpdateStats(pub Vec<(&'static str, f64)>);

pub trait Algorithm {
    /// One gradient step; None while the data is too small to batch.
    fn update(&mut self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<UpdateStats>;
    /// Updates on human data alone, before any acting (IQL's offline stage).
    fn offline_updates(&self) -> u64 {
        0
    }
    /// Gradient steps per macro decision received (the UTD ratio).
    fn updates_per_decision(&self) -> f64;
    /// The policy the actors act with.
    fn policy(&self) -> &PolicyNet;
    /// The critics' Q for each row's state and its code (or, over primitive
    /// actions, its action), averaged over the critics (B): what `q_mean`
    /// averages over a batch.
    fn q_of(&self, b: &Batch) -> Tensor;
    /// Every network, target network, optimizer moment and counter, named.
    fn state_tensors(&self) -> Vec<(String, Tensor)>;
    /// Restores what `state_tensors` saved.
    fn load_state(&mut self, saved: &HashMap<String, Tensor>) -> Result<(), TchError>;
}

/// Named variables of a VarStore under `prefix`, as copies safe to write later.
pub(crate) fn named_variables(vs: &tch::nn::VarStore, prefix: &str) -> Vec<(String, Tensor)> {
    let mut vars: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .map(|(name, t)| (format!("{prefix}.{name}"), t.detach().copy()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Loads what [`named_variables`] saved back into `vs`, checking every shape.
pub(crate) fn load_variables(
    vs: &mut tch::nn::VarStore,
    saved: &HashMap<String, Tensor>,
    prefix: &str,
) -> Result<(), TchError> {
    for (name, mut var) in vs.variables() {
        let key = format!("{prefix}.{name}");
        let t = saved
            .get(&key)
            .ok_or_else(|| TchError::FileFormat(format!("checkpoint lacks {key}")))?;
        if t.size() != var.size() {
            return Err(TchError::Shape(format!(
                "{key}: saved {:?}, the network has {:?}",
                t.size(),
                var.size()
            )));
        }
        tch::no_grad(|| var.copy_(t));
    }
    Ok(())
}

/// An algorithm's networks and optimizers as named tensors for a checkpoint:
/// each store's variables under its name, each optimizer's moments under its.
pub(crate) fn named_state(
    stores: &[(&str, &tch::nn::VarStore)],
    optimizers: &[(&str, &Adam)],
) -> Vec<(String, Tensor)> {
    let mut out = Vec::new();
    for (prefix, vs) in stores {
        out.extend(named_variables(vs, prefix));
    }
    for (prefix, opt) in optimizers {
        out.extend(opt.state_tensors(prefix));
    }
    out
}

/// Restores what [`named_state`] saved, checking every shape.
pub(crate) fn load_named_state(
    saved: &HashMap<String, Tensor>,
    stores: &mut [(&str, &mut tch::nn::VarStore)],
    optimizers: &mut [(&str, &mut Adam)],
) -> Result<(), TchError> {
    for (prefix, vs) in stores.iter_mut() {
        load_variables(vs, saved, prefix)?;
    }
    for (prefix, opt) in optimizers.iter_mut() {
        opt.load_state(saved, prefix)?;
    }
    Ok(())
}

/// A scalar counter saved as a tensor.
pub(crate) fn counter(saved: &HashMap<String, Tensor>, key: &str) -> Result<i64, TchError> {
    let t = saved
        .get(key)
        .ok_or_else(|| TchError::FileFormat(format!("checkpoint lacks {key}")))?;
    if t.numel() != 1 {
        return Err(TchError::Shape(format!(
            "{key}: saved {:?}, a counter is one value",
            t.size()
        )));
    }
    t.f_reshape([-1])?.f_int64_value(&[0])
}
