use std::collections::BTreeSet;

use rand::SeedableRng;
use tch::{Device, Kind, Tensor};

use super::reinit::{perplexity, reinit_underused, reinit_unused_as_copies, usage_counts};
use super::*;
use crate::config::{CodebookSection, DecoderInput};

/// libtorch's generator is global and tests run on parallel threads: seeding and
/// drawing happen under this lock so each test sees its own sequence.
static SEEDED: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn model(levels: u8, decoder_input: DecoderInput, seed: i64) -> MacroVqVae {
    let _guard = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed);
    let cfg = CodebookSection {
        levels,
        k: 4,
        alpha: 2,
        latent_dim: 8,
        hidden_dim: 16,
        horizon: 3,
        decoder_input,
        ..Default::default()
    };
    MacroVqVae::new(CodebookShape::new(5, 2, &cfg), Device::Cpu)
}

fn batch(seed: i64) -> (Tensor, Tensor) {
    let _guard = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed);
    (
        Tensor::randn([32, 5], (Kind::Double, Device::Cpu)),
        Tensor::randn([32, 6], (Kind::Double, Device::Cpu)),
    )
}

const WEIGHTS: LossWeights = LossWeights {
    commitment: 0.25,
    codebook: 1.0,
};

/// The parts whose parameters receive a non-zero gradient from one loss term.
fn parts_moved(levels: u8, decoder_input: DecoderInput, term: &str) -> BTreeSet<&'static str> {
    let m = model(levels, decoder_input, 3);
    let (s, a) = batch(4);
    let (losses, _) = m.losses(&s, &a, WEIGHTS);
    let loss = match term {
        "recon" => losses.recon,
        "commit1" => losses.commit1,
        "codebook1" => losses.codebook1,
        "commit2" => losses.commit2.unwrap(),
        "codebook2" => losses.codebook2.unwrap(),
        _ => unreachable!(),
    };
    loss.backward();
    m.vs.variables()
        .into_iter()
        .filter(|(_, t)| {
            let g = t.grad();
            g.defined() && g.abs().sum(Kind::Double).double_value(&[]) > 0.0
        })
        .map(|(name, _)| MacroVqVae::part_of(&name))
        .collect()
}

fn set(parts: &[&'static str]) -> BTreeSet<&'static str> {
    parts.iter().copied().collect()
}

#[test]
fn himaq_terms_move_exactly_what_the_paper_says() {
    let d = DecoderInput::Action;
    assert_eq!(parts_moved(2, d, "recon"), set(&["decoder", "encoder"]));
    assert_eq!(
        parts_moved(2, d, "commit1"),
        set(&["encoder"]),
        "commit_Z moves the encoder only"
    );
    assert_eq!(
        parts_moved(2, d, "codebook1"),
        set(&["level1"]),
        "codebook_Z moves Z only"
    );
    assert_eq!(
        parts_moved(2, d, "commit2"),
        set(&["level1"]),
        "commit_A moves the Z prototypes only"
    );
    assert_eq!(
        parts_moved(2, d, "codebook2"),
        set(&["level2"]),
        "codebook_A moves A only"
    );
}

#[test]
fn decoder_input_options_keep_codebooks_out_of_the_reconstruction() {
    for d in [DecoderInput::Subaction, DecoderInput::Both] {
        assert_eq!(
            parts_moved(2, d, "recon"),
            set(&["decoder", "encoder"]),
            "{d:?}"
        );
    }
}

#[test]
fn maq_is_the_single_level_case() {
    let d = DecoderInput::Action;
    assert_eq!(parts_moved(1, d, "recon"), set(&["decoder", "encoder"]));
    assert_eq!(parts_moved(1, d, "commit1"), set(&["encoder"]));
    assert_eq!(parts_moved(1, d, "codebook1"), set(&["level1"]));
    let m = model(1, d, 1);
    assert!(m.level2.is_none());
    assert_eq!(
        Vec::<i64>::try_from(m.lookup_table()).unwrap(),
        vec![0, 1, 2, 3]
    );
}

#[test]
fn quantisation_picks_the_nearest_prototypes() {
    let m = model(2, DecoderInput::Action, 5);
    let (s, a) = batch(6);
    let q = m.quantize(&s, &a);
    let e = q.e.detach();
    let d1 = (e.unsqueeze(1) - m.level1.detach().unsqueeze(0))
        .square()
        .sum_dim_intlist(2, false, None::<Kind>);
    assert!(d1.argmin(1, false).equal(&q.i1));
    let d2 = (q.q1.detach().unsqueeze(1) - m.level2.as_ref().unwrap().detach().unsqueeze(0))
        .square()
        .sum_dim_intlist(2, false, None::<Kind>);
    assert!(d2.argmin(1, false).equal(q.i2.as_ref().unwrap()));
    // The lookup table agrees with what training-time quantisation picks.
    assert!(m
        .lookup_table()
        .index_select(0, &q.i1)
        .equal(q.i2.as_ref().unwrap()));
    // decode_codes reproduces the training-time decoder output for those codes.
    let from_codes = m.decode_codes(&s, &q.i1);
    let from_training = m.decode(&s, &q.decoder_latent).detach();
    assert!(from_codes.allclose(&from_training, 1e-12, 1e-12, false));
}

#[test]
fn reinit_replaces_exactly_the_underused_prototypes() {
    let _guard = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(0);
    let codebook = Tensor::randn([6, 4], (Kind::Double, Device::Cpu));
    let before = codebook.copy();
    let candidates = Tensor::randn([10, 4], (Kind::Double, Device::Cpu)) + 100.0;
    let usage = [5, 2, 3, 0, 9, 1];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let replaced = reinit_underused(&codebook, &usage, 3, &candidates, &mut rng);
    assert_eq!(replaced, vec![1, 3, 5]);
    for row in 0..6i64 {
        let same = codebook.get(row).equal(&before.get(row));
        assert_eq!(same, !replaced.contains(&(row as usize)), "row {row}");
    }
    for &row in &replaced {
        let r = codebook.get(row as i64).unsqueeze(0);
        let matches = (candidates.shallow_clone() - r)
            .abs()
            .sum_dim_intlist(1, false, None::<Kind>)
            .eq(0.0)
            .sum(Kind::Int64);
        assert_eq!(matches.int64_value(&[]), 1, "row {row} is a candidate");
    }
    // Threshold 1 (level A) replaces only entirely unused prototypes.
    let replaced = reinit_underused(&codebook, &usage, 1, &candidates, &mut rng);
    assert_eq!(replaced, vec![3]);
}

#[test]
fn maqs_reinit_copies_used_codes_into_unused_ones() {
    let _guard = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(0);
    let codebook = Tensor::randn([5, 3], (Kind::Double, Device::Cpu));
    let before = codebook.copy();
    let usage = [0, 4, 0, 0, 1];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let replaced = reinit_unused_as_copies(&codebook, &usage, &mut rng);
    assert_eq!(replaced, vec![0, 2, 3]);
    for row in 0..5i64 {
        let now = codebook.get(row);
        if replaced.contains(&(row as usize)) {
            assert!(
                now.equal(&before.get(1)) || now.equal(&before.get(4)),
                "row {row}"
            );
        } else {
            assert!(now.equal(&before.get(row)), "row {row} untouched");
        }
    }
    // Nothing used: nothing to copy from.
    assert!(reinit_unused_as_copies(&codebook, &[0; 5], &mut rng).is_empty());
}

#[test]
fn usage_and_perplexity() {
    let idx = Tensor::from_slice(&[0i64, 0, 2, 2, 2, 3]);
    assert_eq!(usage_counts(&idx, 5), vec![2, 0, 3, 1, 0]);
    assert!((perplexity(&[5, 5, 5, 5]) - 4.0).abs() < 1e-12);
    assert_eq!(perplexity(&[7, 0, 0]), 1.0);
}

#[test]
fn same_seed_same_networks() {
    let (a, b) = (
        model(2, DecoderInput::Action, 9),
        model(2, DecoderInput::Action, 9),
    );
    for (name, t) in a.vs.variables() {
        assert!(t.equal(&b.vs.variables()[&name]), "{name}");
    }
    assert!(!model(2, DecoderInput::Action, 10).level1.equal(&a.level1));
}

/// The paper's ablation: a policy over the K action codes decodes a_i directly,
/// and human windows are relabelled with the a_i their z_j* maps to.
#[test]
fn policy_over_action_codes() {
    let mut m = model(2, DecoderInput::Action, 7);
    let (states, macros) = batch(8);
    let subaction = m.policy_codes_for(&states, &macros);
    let via_table = m.lookup_table().index_select(0, &subaction);
    assert_eq!(m.shape.policy_codes(), 8);
    m.shape.policy_over = crate::config::PolicyOver::Action;
    assert_eq!(m.shape.policy_codes(), 4);
    let action = m.policy_codes_for(&states, &macros);
    assert!(action.equal(&via_table));
    // Decoding action code i reads a_i, which is what subaction codes mapping to i read.
    let z = Tensor::from_slice(&[0i64, 1, 2, 3, 4, 5, 6, 7]);
    let table = m.lookup_table();
    m.shape.policy_over = crate::config::PolicyOver::Subaction;
    let through_z = m.latent_for_codes(&z);
    m.shape.policy_over = crate::config::PolicyOver::Action;
    assert!(through_z.equal(&m.latent_for_codes(&table)));
}
