//! Learning-signal tests on a two-state chain whose best first code only pays off
//! through the bootstrapped value of the next state, so a learner that ignores
//! s', terminals, the critic target or the sign of the actor loss fails.
//!
//! State A (obs [1, 0]): code 0 -> B, reward 0; code 1 -> end, reward 0.5;
//! codes 2, 3 -> end, reward 0. State B (obs [0, 1]): code 2 -> end, reward 1;
//! others -> end, reward 0. With gamma 0.99 the best path is A -0-> B -2->, worth
//! 0.99 at A against 0.5 for the myopic code 1.

use std::collections::HashMap;

use himaq_common::config::{DiscreteSacConfig, IqlConfig, IqlOptimizer, NetworkInit};
use himaq_common::policy::PolicyNet;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

use super::discrete_sac::DiscreteSac;
use super::iql::Iql;
use super::{Algorithm, Data};
use crate::replay::{Replay, Row};

const A: [f32; 2] = [1.0, 0.0];
const B: [f32; 2] = [0.0, 1.0];

fn step(state: &[f32; 2], code: i64) -> (f32, [f32; 2], bool) {
    match (state == &A, code) {
        (true, 0) => (0.0, B, false),
        (true, 1) => (0.5, A, true),
        (true, _) => (0.0, A, true),
        (false, 2) => (1.0, A, true),
        (false, _) => (0.0, A, true),
    }
}

/// Transitions from uniformly random codes in both states.
fn random_data(n: usize, rng: &mut ChaCha8Rng) -> Replay {
    let mut replay = Replay::new(n, 2);
    for i in 0..n {
        let state = if i % 2 == 0 { A } else { B };
        let code = rng.gen_range(0..4);
        let (reward, next, terminal) = step(&state, code);
        replay.push_row(Row {
            state: &state,
            code,
            reward,
            next_state: &next,
            terminal,
        });
    }
    replay
}

/// `updates` gradient steps; the last one's figures.
fn train(
    algo: &mut dyn Algorithm,
    online: &Replay,
    human: &Replay,
    updates: usize,
    rng: &mut ChaCha8Rng,
) -> super::UpdateStats {
    let mut last = None;
    for _ in 0..updates {
        last = Some(
            algo.update(&Data { online, human }, rng)
                .expect("enough data to batch"),
        );
    }
    last.expect("at least one update")
}

fn greedy(policy: &PolicyNet, state: &[f32; 2]) -> i64 {
    let obs = Tensor::from_slice(state).view([1, 2]);
    tch::no_grad(|| policy.logits(&obs))
        .argmax(1, false)
        .int64_value(&[0])
}

/// The critics' Q(state, code), as the learner's value watch reads them.
fn q_of(algo: &dyn Algorithm, state: &[f32; 2], code: i64) -> f64 {
    let mut one = Replay::new(1, 2);
    one.push_row(Row {
        state,
        code,
        reward: 0.0,
        next_state: state,
        terminal: false,
    });
    algo.q_of(&one.batch(&[0], Device::Cpu)).double_value(&[0])
}

/// Terminal transitions' Q-values are their rewards: B's code 2 pays 1, A's code 1
/// pays 0.5, B's code 0 nothing.
fn assert_terminal_values(algo: &dyn Algorithm) {
    for (state, code, reward) in [(&B, 2, 1.0), (&A, 1, 0.5), (&B, 0, 0.0)] {
        let q = q_of(algo, state, code);
        assert!(
            (q - reward).abs() < 0.15,
            "Q({state:?}, {code}) = {q}, not {reward}"
        );
    }
}

/// `updates` gradient steps of the algorithm `new` makes; at `stop_at` its state
/// goes through a safetensors file, as a checkpoint's does, into an algorithm
/// made afresh with other initial weights.
fn train_with_a_resume<A: Algorithm>(
    new: impl Fn(PolicyNet) -> A,
    online: &Replay,
    human: &Replay,
    updates: usize,
    stop_at: Option<usize>,
    rng: &mut ChaCha8Rng,
) -> A {
    let mut algo = new(seeded_policy());
    for i in 0..updates {
        if Some(i) == stop_at {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("learner.safetensors");
            Tensor::write_safetensors(&algo.state_tensors(), &path).unwrap();
            let saved: HashMap<String, Tensor> = Tensor::read_safetensors(&path)
                .unwrap()
                .into_iter()
                .collect();
            tch::manual_seed(99); // fresh networks, different initial weights
            algo = new(PolicyNet::new(2, 4, 32, Device::Cpu));
            algo.load_state(&saved).unwrap();
        }
        algo.update(&Data { online, human }, rng)
            .expect("enough data to batch");
    }
    algo
}

fn seeded_policy() -> PolicyNet {
    tch::manual_seed(0);
    PolicyNet::new(2, 4, 32, Device::Cpu)
}

fn sac_config() -> DiscreteSacConfig {
    DiscreteSacConfig {
        batch_size: 64,
        temperature: 0.02,
        tau: 0.05,
        target_update_every: 1,
        ..Default::default()
    }
}

#[test]
fn discrete_sac_learns_the_bootstrapped_path() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let online = random_data(512, &mut rng);
    let empty = Replay::new(1, 2);
    let mut sac = DiscreteSac::new(
        &sac_config(),
        0.0,
        0.99,
        seeded_policy(),
        NetworkInit::Pytorch,
        Device::Cpu,
    );
    let stats: HashMap<_, _> = train(&mut sac, &online, &empty, 1500, &mut rng)
        .0
        .into_iter()
        .collect();
    assert!(stats["critic_loss"] < 0.05, "{stats:?}");
    assert_terminal_values(&sac);
    assert_eq!(greedy(sac.policy(), &B), 2, "B: the rewarding code");
    assert_eq!(
        greedy(sac.policy(), &A),
        0,
        "A: the code whose value comes through B"
    );
}

#[test]
fn rlpd_batches_are_half_human() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Online data is uninformative (all code 3, reward 0); the human half shows
    // the good path, and RLPD must learn from it.
    let mut online = Replay::new(256, 2);
    for i in 0..256 {
        let state = if i % 2 == 0 { A } else { B };
        online.push_row(Row {
            state: &state,
            code: 3,
            reward: 0.0,
            next_state: &A,
            terminal: true,
        });
    }
    let mut human = Replay::new(2, 2);
    human.push_row(Row {
        state: &A,
        code: 0,
        reward: 0.0,
        next_state: &B,
        terminal: false,
    });
    human.push_row(Row {
        state: &B,
        code: 2,
        reward: 1.0,
        next_state: &A,
        terminal: true,
    });
    // A temperature that keeps A's policy from collapsing onto code 2 (which the
    // critics first value highly there, from B) before Q(A, 0) is learnt.
    let cfg = DiscreteSacConfig {
        temperature: 0.1,
        ..sac_config()
    };
    let mut rlpd = DiscreteSac::new(
        &cfg,
        0.5,
        0.99,
        seeded_policy(),
        NetworkInit::Pytorch,
        Device::Cpu,
    );
    train(&mut rlpd, &online, &human, 1500, &mut rng);
    assert_eq!(greedy(rlpd.policy(), &B), 2);
    assert_eq!(greedy(rlpd.policy(), &A), 0);
    let through_b = q_of(&rlpd, &A, 0);
    assert!((through_b - 0.99).abs() < 0.05, "Q(A, 0) = {through_b}");
    // The same online data without the human half gives no reason to value 0.
    let mut sac = DiscreteSac::new(
        &cfg,
        0.0,
        0.99,
        seeded_policy(),
        NetworkInit::Pytorch,
        Device::Cpu,
    );
    train(&mut sac, &online, &human, 1500, &mut rng);
    let unseen = q_of(&sac, &A, 0);
    assert!(
        unseen < 0.5,
        "online-only SAC sees only code 3, yet Q(A, 0) = {unseen}"
    );
}

#[test]
fn reference_rlpd_options_run() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let online = random_data(256, &mut rng);
    let cfg = DiscreteSacConfig {
        critics: 10,
        target_subset: 2,
        critic_layer_norm: true,
        learn_temperature: true,
        ..sac_config()
    };
    let mut sac = DiscreteSac::new(
        &cfg,
        0.5,
        0.99,
        seeded_policy(),
        NetworkInit::Pytorch,
        Device::Cpu,
    );
    train(&mut sac, &online, &online, 400, &mut rng);
    assert_eq!(greedy(sac.policy(), &B), 2);
}

/// IQL for the chain: expectile 0.9 (see below), fast targets, the data as
/// human windows kept apart from online replay.
fn chain_iql_config(prior_kl_coefficient: f64) -> IqlConfig {
    IqlConfig {
        batch_size: 64,
        tau: 0.05,
        expectile: 0.9,
        prior_kl_coefficient,
        shared_replay: false,
        ..Default::default()
    }
}

#[test]
fn iql_extracts_the_best_data_code() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let human = random_data(512, &mut rng);
    let empty = Replay::new(1, 2);
    // With uniformly random data, V(B) at expectile 0.7 is 0.44 (the expectile of
    // {1, 0, 0, 0}), so Q(A, 0) = 0.43 < 0.5 and IQL rightly keeps code 1; at
    // expectile 0.9, V(B) = 0.75 and the path through B wins.
    // The behaviour prior of random codes is uniform and would only blunt what
    // this test looks at; `the_behaviour_prior_holds_iqls_policy_back` covers it.
    for optimizer in [IqlOptimizer::Separate, IqlOptimizer::Joint] {
        let cfg = IqlConfig {
            optimizer,
            ..chain_iql_config(0.0)
        };
        let mut iql = Iql::new(
            &cfg,
            0.99,
            seeded_policy(),
            NetworkInit::Pytorch,
            Device::Cpu,
        );
        train(&mut iql, &empty, &human, 2500, &mut rng);
        assert_terminal_values(&iql);
        assert_eq!(greedy(iql.policy(), &B), 2, "{optimizer:?}");
        assert_eq!(greedy(iql.policy(), &A), 0, "{optimizer:?}");
    }
}

/// MAQ's one ring: batches come from the online replay alone, which holds the
/// human windows; without any, there is nothing to batch.
#[test]
fn shared_replay_iql_batches_from_the_one_ring() {
    let _guard = crate::torch_rng_lock();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let human = random_data(512, &mut rng);
    let empty = Replay::new(1, 2);
    let cfg = IqlConfig {
        shared_replay: true,
        ..chain_iql_config(0.0)
    };
    let mut iql = Iql::new(
        &cfg,
        0.99,
        seeded_policy(),
        NetworkInit::Pytorch,
        Device::Cpu,
    );
    let data = Data {
        online: &empty,
        human: &human,
    };
    assert!(iql.update(&data, &mut rng).is_none());
    let mut ring = Replay::new(1024, 2);
    ring.extend_from(&human);
    train(&mut iql, &ring, &empty, 2500, &mut rng);
    assert_eq!(greedy(iql.policy(), &A), 0);
}

/// Probability of `code` in `state` under the policy.
fn probability(policy: &PolicyNet, state: &[f32; 2], code: i64) -> f64 {
    let obs = Tensor::from_slice(state).view([1, 2]);
    tch::no_grad(|| policy.logits(&obs))
        .softmax(1, tch::Kind::Float)
        .double_value(&[0, code])
}

/// MAQ's KL term towards the behaviour prior: the demonstrators' codes in B are
/// uniformly random, so the prior there is uniform and, weighted strongly, keeps
/// the policy from collapsing onto the rewarding code as plain IQL does.
#[test]
fn the_behaviour_prior_holds_iqls_policy_back() {
    let _guard = crate::torch_rng_lock();
    let run = |coefficient: f64| -> (f64, Option<f64>, f64, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let human = random_data(512, &mut rng);
        let empty = Replay::new(1, 2);
        let cfg = IqlConfig {
            prior_epochs: 20,
            ..chain_iql_config(coefficient)
        };
        let mut iql = Iql::new(
            &cfg,
            0.99,
            seeded_policy(),
            NetworkInit::Pytorch,
            Device::Cpu,
        );
        let stats: HashMap<_, _> = train(&mut iql, &empty, &human, 1500, &mut rng)
            .0
            .into_iter()
            .collect();
        (
            probability(iql.policy(), &B, 2),
            stats.get("prior_kl").copied(),
            stats["entropy"],
            stats["advantage_weight_clamped"],
        )
    };
    let (plain, no_kl, plain_entropy, plain_clamped) = run(0.0);
    let (held, kl, held_entropy, held_clamped) = run(20.0);
    // The batch figures the metrics file gets: the prior keeps the policy from
    // becoming deterministic; a share is a share.
    assert!(
        0.0 < plain_entropy && plain_entropy < held_entropy && held_entropy <= 4f64.ln() + 1e-6,
        "policy entropy: plain {plain_entropy}, with the prior {held_entropy}"
    );
    for share in [plain_clamped, held_clamped] {
        assert!((0.0..=1.0).contains(&share), "clamped share {share}");
    }
    assert_eq!(no_kl, None, "no prior, no KL figure");
    let kl = kl.expect("the prior was fitted at the first update");
    assert!(kl.is_finite() && kl > 0.0, "KL {kl}");
    eprintln!("p(2 | B): plain IQL {plain:.3}, with the prior {held:.3}");
    assert!(
        plain > 0.8,
        "plain IQL is sure of B's rewarding code: {plain}"
    );
    assert!(
        held < plain - 0.2,
        "the prior holds the policy nearer uniform: {held} vs {plain}"
    );
}

/// IQL with its behaviour prior saved mid-run and loaded into fresh networks
/// goes on exactly as if never stopped (the prior is not fitted again).
#[test]
fn iql_state_with_the_prior_round_trips() {
    let _guard = crate::torch_rng_lock();
    for optimizer in [IqlOptimizer::Joint, IqlOptimizer::Separate] {
        let cfg = IqlConfig {
            batch_size: 32,
            prior_epochs: 3,
            optimizer,
            shared_replay: false,
            ..Default::default()
        };
        let run = |stop_at: Option<usize>| -> Vec<(String, Tensor)> {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let human = random_data(128, &mut rng);
            let empty = Replay::new(1, 2);
            let new = |policy| Iql::new(&cfg, 0.99, policy, NetworkInit::Pytorch, Device::Cpu);
            train_with_a_resume(new, &empty, &human, 30, stop_at, &mut rng).state_tensors()
        };
        let (straight, resumed) = (run(None), run(Some(11)));
        assert!(straight.iter().any(|(name, _)| name.starts_with("prior.")));
        let joint = straight
            .iter()
            .any(|(name, _)| name.starts_with("iql_opt."));
        assert_eq!(joint, optimizer == IqlOptimizer::Joint);
        assert_eq!(straight.len(), resumed.len());
        for ((name, a), (other, b)) in straight.iter().zip(&resumed) {
            assert_eq!(name, other);
            assert!(a.equal(b), "{optimizer:?}: {name} differs after the resume");
        }
    }
}

#[test]
fn state_round_trips_and_training_continues_identically() {
    let _guard = crate::torch_rng_lock();
    let run = |stop_at: Option<usize>| -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let online = random_data(256, &mut rng);
        let new = |policy| {
            DiscreteSac::new(
                &sac_config(),
                0.5,
                0.99,
                policy,
                NetworkInit::Pytorch,
                Device::Cpu,
            )
        };
        train_with_a_resume(new, &online, &online, 40, stop_at, &mut rng)
            .policy()
            .flat_params()
    };
    assert_eq!(run(None), run(Some(17)));
}

/// Running independent networks on two threads changes no bit: every network,
/// target, optimizer moment and counter equal after the same updates, for MAQ's
/// two critics, for reference RLPD's LayerNorm ensemble with random-subset
/// targets (which draws from the rng inside the second thread's share) and for
/// IQL.
#[test]
fn parallel_updates_equal_serial_ones_bit_for_bit() {
    let _guard = crate::torch_rng_lock();
    let ensemble = DiscreteSacConfig {
        critics: 5,
        target_subset: 2,
        critic_layer_norm: true,
        learn_temperature: true,
        ..sac_config()
    };
    for cfg in [sac_config(), ensemble] {
        let run = |parallel: bool| -> Vec<(String, Tensor)> {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let online = random_data(256, &mut rng);
            let human = random_data(128, &mut rng);
            let mut sac = DiscreteSac::new(
                &cfg,
                0.5,
                0.99,
                seeded_policy(),
                NetworkInit::Pytorch,
                Device::Cpu,
            )
            .with_parallel(parallel);
            train(&mut sac, &online, &human, 30, &mut rng);
            sac.state_tensors()
        };
        let (serial_run, parallel_run) = (run(false), run(true));
        assert_eq!(serial_run.len(), parallel_run.len());
        for ((name, a), (other, b)) in serial_run.iter().zip(&parallel_run) {
            assert_eq!(name, other);
            assert!(
                a.equal(b),
                "{name} differs between serial and parallel updates"
            );
        }
    }
    for layer_norm in [false, true] {
        let iql = |parallel: bool| -> Vec<(String, Tensor)> {
            let mut rng = ChaCha8Rng::seed_from_u64(4);
            let online = random_data(256, &mut rng);
            let human = random_data(128, &mut rng);
            // The separate optimizers are what runs on two threads.
            let cfg = IqlConfig {
                critic_layer_norm: layer_norm,
                optimizer: IqlOptimizer::Separate,
                shared_replay: false,
                ..Default::default()
            };
            let mut iql = Iql::new(
                &cfg,
                0.99,
                seeded_policy(),
                NetworkInit::Pytorch,
                Device::Cpu,
            )
            .with_parallel(parallel);
            train(&mut iql, &online, &human, 30, &mut rng);
            iql.state_tensors()
        };
        let (serial_run, parallel_run) = (iql(false), iql(true));
        assert_eq!(
            serial_run.iter().any(|(name, _)| name.contains(".ln0.")),
            layer_norm
        );
        for ((name, a), (_, b)) in serial_run.iter().zip(&parallel_run) {
            assert!(
                a.equal(b),
                "IQL's {name} differs between serial and parallel updates"
            );
        }
    }
}
