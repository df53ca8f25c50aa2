//! Learning-signal tests of SAC and IQL over primitive actions on a two-state chain
//! whose best first action only pays off through the bootstrapped value of the
//! next state, so a learner that ignores s', terminals, the critic target or the
//! sign of the actor loss fails.
//!
//! State A (obs [1, 0]): a > 0 -> B, reward 0; a <= 0 -> end, reward 0.3.
//! State B (obs [0, 1]): -> end, reward 1 - (a - 0.5)^2. With gamma 0.99 the best
//! is a > 0 at A (worth 0.99 against 0.3) and a = 0.5 at B.

use std::collections::HashMap;

use himaq_common::config::{
    Algorithm as AlgorithmName, ContinuousIqlConfig, ContinuousSacConfig, NetworkInit,
};
use himaq_common::policy::{PolicyHead, PolicyNet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

use super::continuous_iql::{self, ContinuousIql};
use super::continuous_sac::ContinuousSac;
use super::{Algorithm, Data};
use crate::replay::{Replay, Row};

const A: [f32; 2] = [1.0, 0.0];
const B: [f32; 2] = [0.0, 1.0];

fn step(state: &[f32; 2], action: f32) -> (f32, [f32; 2], bool) {
    match (state == &A, action > 0.0) {
        (true, true) => (0.0, B, false),
        (true, false) => (0.3, A, true),
        (false, _) => (1.0 - (action - 0.5).powi(2), A, true),
    }
}

/// Transitions with `pick`ed actions in both states, alternating.
fn data(n: usize, rng: &mut ChaCha8Rng, pick: impl Fn(&mut ChaCha8Rng, bool) -> f32) -> Replay {
    let mut replay = Replay::with_actions(n, 2, 1);
    for i in 0..n {
        let state = if i % 2 == 0 { A } else { B };
        let action = pick(rng, state == A);
        let (reward, next, terminal) = step(&state, action);
        let row = Row {
            state: &state,
            code: 0,
            reward,
            next_state: &next,
            terminal,
        };
        replay.push_row_with_action(row, &[action]);
    }
    replay
}

fn small(mut cfg: ContinuousSacConfig) -> ContinuousSacConfig {
    cfg.batch_size = 64;
    cfg.updates_per_step = 1.0;
    cfg.actor_learning_rate = 1e-3;
    cfg.critic_learning_rate = 1e-3;
    cfg.temperature_learning_rate = 1e-3;
    cfg.initial_temperature = 0.1;
    cfg
}

/// The agent with networks drawn from libtorch's generator seeded with `seed`.
fn agent(cfg: &ContinuousSacConfig, human_fraction: f64, seed: i64) -> ContinuousSac {
    // Networks this small run slower on two threads when the cores are busy.
    tch::set_num_threads(1);
    tch::manual_seed(seed);
    let policy = PolicyNet::tanh_gaussian(2, 1, 32, Device::Cpu);
    ContinuousSac::new(
        cfg,
        human_fraction,
        0.99,
        policy,
        NetworkInit::Pytorch,
        Device::Cpu,
    )
}

fn q(algo: &dyn Algorithm, state: &[f32; 2], action: f32) -> f64 {
    let mut one = Replay::with_actions(1, 2, 1);
    let row = Row {
        state,
        code: 0,
        reward: 0.0,
        next_state: state,
        terminal: false,
    };
    one.push_row_with_action(row, &[action]);
    algo.q_of(&one.batch(&[0], Device::Cpu)).double_value(&[0])
}

fn train(algo: &mut dyn Algorithm, online: &Replay, human: &Replay, updates: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..updates {
        algo.update(&Data { online, human }, &mut rng)
            .expect("enough data to batch");
    }
}

fn assert_learnt_the_chain(algo: &dyn Algorithm) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let at_b = algo.policy().act(&[0.0, 1.0], true, &mut rng)[0];
    let at_a = algo.policy().act(&[1.0, 0.0], true, &mut rng)[0];
    assert!((at_b - 0.5).abs() < 0.25, "the mean action at B is {at_b}");
    assert!(
        at_a > 0.0,
        "the mean action at A is {at_a}, which ends the episode"
    );
    let (towards_b, ending) = (q(algo, &A, 0.7), q(algo, &A, -0.7));
    assert!(
        towards_b > ending + 0.2,
        "Q(A, go to B) = {towards_b} should exceed Q(A, end) = {ending}"
    );
    let best_at_b = q(algo, &B, 0.5);
    assert!((best_at_b - 1.0).abs() < 0.3, "Q(B, 0.5) = {best_at_b}");
}

#[test]
fn sac_learns_the_chain_from_random_actions() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let online = data(4000, &mut rng, |rng, _| rng.gen_range(-1.0..1.0));
    let human = Replay::with_actions(1, 2, 1);
    let mut algo = agent(&small(ContinuousSacConfig::sac()), 0.0, 0);
    train(&mut algo, &online, &human, 1500);
    assert_learnt_the_chain(&algo);
}

#[test]
fn rlpd_learns_the_chain_with_half_of_each_batch_human() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let online = data(4000, &mut rng, |rng, _| rng.gen_range(-1.0..1.0));
    // The "human" goes to B and acts near the best there.
    let human = data(400, &mut rng, |rng, at_a| {
        if at_a {
            rng.gen_range(0.2..1.0)
        } else {
            rng.gen_range(0.3..0.7)
        }
    });
    let mut algo = agent(&small(ContinuousSacConfig::rlpd()), 0.5, 0);
    train(&mut algo, &online, &human, 1500);
    assert_learnt_the_chain(&algo);
}

#[test]
fn a_restored_state_updates_exactly_as_the_original() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let online = data(500, &mut rng, |rng, _| rng.gen_range(-1.0..1.0));
    let human = data(100, &mut rng, |rng, _| rng.gen_range(0.0..1.0));
    let mut cfg = small(ContinuousSacConfig::rlpd());
    cfg.updates_per_step = 3.0; // the actor steps every third update
    let mut original = agent(&cfg, 0.5, 0);
    train(&mut original, &online, &human, 10);
    let saved: HashMap<String, Tensor> = original.state_tensors().into_iter().collect();
    // A fresh process's networks start elsewhere.
    let mut restored = agent(&cfg, 0.5, 99);
    restored.load_state(&saved).unwrap();
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(5), ChaCha8Rng::seed_from_u64(5));
    for _ in 0..4 {
        let a = original
            .update(
                &Data {
                    online: &online,
                    human: &human,
                },
                &mut r1,
            )
            .unwrap();
        let b = restored
            .update(
                &Data {
                    online: &online,
                    human: &human,
                },
                &mut r2,
            )
            .unwrap();
        assert_eq!(a.0, b.0);
    }
    assert_eq!(
        original.policy().flat_params(),
        restored.policy().flat_params()
    );
}

fn iql_agent(cfg: &ContinuousIqlConfig, moments: (&[f32], &[f32]), seed: i64) -> ContinuousIql {
    tch::set_num_threads(1);
    tch::manual_seed(seed);
    let head = PolicyHead::primitive(AlgorithmName::Iql, 1);
    let mut policy = PolicyNet::with_head(2, head, 32, Device::Cpu);
    policy.set_input_moments(moments.0, moments.1);
    ContinuousIql::new(cfg, 0.99, policy, NetworkInit::Pytorch, Device::Cpu)
}

fn small_iql() -> ContinuousIqlConfig {
    ContinuousIqlConfig {
        batch_size: 64,
        actor_learning_rate: 1e-3,
        critic_learning_rate: 1e-3,
        value_learning_rate: 1e-3,
        cosine_actor_schedule: false,
        ..Default::default()
    }
}

#[test]
fn iql_learns_the_chain_from_random_human_data_alone() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    // Uniform actions: only the advantage weights can move the mean to the best.
    let human = data(4000, &mut rng, |rng, _| rng.gen_range(-1.0..1.0));
    let online = Replay::with_actions(1, 2, 1);
    // Moments that are not the identity, so that the critics and the policy
    // must both read normalised states to agree.
    let mut algo = iql_agent(&small_iql(), (&[0.5, 0.5], &[0.5, 0.5]), 0);
    train(&mut algo, &online, &human, 3000);
    assert_learnt_the_chain(&algo);
}

#[test]
fn iqls_restored_state_updates_exactly_as_the_original() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let online = data(500, &mut rng, |rng, _| rng.gen_range(-1.0..1.0));
    let human = data(100, &mut rng, |rng, _| rng.gen_range(0.0..1.0));
    let cfg = ContinuousIqlConfig {
        cosine_actor_schedule: true,
        offline_updates: 7,
        ..small_iql()
    };
    let mut original = iql_agent(&cfg, (&[0.5, 0.5], &[0.5, 0.5]), 0);
    train(&mut original, &online, &human, 10);
    let saved: HashMap<String, Tensor> = original.state_tensors().into_iter().collect();
    // Another process's networks and moments start elsewhere.
    let mut restored = iql_agent(&cfg, (&[0.0, 0.0], &[1.0, 1.0]), 99);
    restored.load_state(&saved).unwrap();
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(5), ChaCha8Rng::seed_from_u64(5));
    let data = Data {
        online: &online,
        human: &human,
    };
    for _ in 0..4 {
        let a = original.update(&data, &mut r1).unwrap();
        let b = restored.update(&data, &mut r2).unwrap();
        assert_eq!(a.0, b.0);
    }
    assert_eq!(
        original.policy().flat_params(),
        restored.policy().flat_params()
    );
}

#[test]
fn the_actor_schedule_is_pytorchs_cosine_annealing() {
    let lr = |step| continuous_iql::cosine_learning_rate(3e-4, step, 100);
    assert_eq!(lr(0), 3e-4);
    assert!((lr(50) - 1.5e-4).abs() < 1e-12);
    assert!(lr(100).abs() < 1e-12);
    // Past T_max the scheduler climbs back (iql.py steps it online too).
    assert!((lr(150) - 1.5e-4).abs() < 1e-12);
    assert!((lr(200) - 3e-4).abs() < 1e-12);
    assert_eq!(continuous_iql::cosine_learning_rate(3e-4, 5, 0), 3e-4);
}

#[test]
fn state_moments_are_the_mean_and_the_std_plus_epsilon() {
    let rows = [1.0, 5.0, 3.0, 5.0, 1.0, 5.0, 3.0, 5.0];
    let (mean, scale) = continuous_iql::state_moments(&rows, 2, true);
    assert_eq!(mean, [2.0, 5.0]);
    assert_eq!(scale, [1.0 + 1e-3, 1e-3].map(|v: f64| v as f32));
    let (mean, scale) = continuous_iql::state_moments(&rows, 2, false);
    assert_eq!((mean, scale), (vec![0.0, 0.0], vec![1.0, 1.0]));
}
