use rand::{Rng, SeedableRng};

use super::*;
use crate::reference;

fn random_walk(rng: &mut impl Rng, steps: usize, dim: usize) -> Vec<f64> {
    let mut x = vec![0.0; dim];
    let mut out = Vec::with_capacity(steps * dim);
    for _ in 0..steps {
        for v in &mut x {
            *v += rng.gen_range(-0.1..0.1);
        }
        out.extend_from_slice(&x);
    }
    out
}

fn reference_distances(a: &[f64], b: &[f64], dim: usize) -> (f64, f64) {
    let rows = |x: &[f64]| x.chunks(dim).map(|r| r.to_vec()).collect::<Vec<_>>();
    let request = serde_json::json!({ "a": rows(a), "b": rows(b) });
    let v = reference::run_script("dtw_reference.py", &request.to_string()).unwrap();
    (v["exact"].as_f64().unwrap(), v["fastdtw"].as_f64().unwrap())
}

fn close(ours: f64, theirs: f64, what: &str) {
    assert!(
        (ours - theirs).abs() <= 1e-9 * theirs.abs().max(1.0),
        "{what}: ours {ours}, reference {theirs}"
    );
}

/// Real sizes: agent episodes of 100-300 steps against demos of 223-300 steps,
/// 24 to 46 dimensions.
#[test]
fn dtw_matches_the_python_references() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for (n, m, dim) in [
        (100, 223, 24),
        (200, 270, 39),
        (300, 300, 46),
        (137, 251, 28),
    ] {
        let (a, b) = (random_walk(&mut rng, n, dim), random_walk(&mut rng, m, dim));
        let (exact, fast) = reference_distances(&a, &b, dim);
        close(dtw_exact(&a, &b, dim, None).unwrap(), exact, "exact DTW");
        close(fastdtw(&a, &b, dim, 1).unwrap(), fast, "fastdtw");
        assert!(
            fast >= exact - 1e-9,
            "fastdtw is an upper bound of exact DTW"
        );
    }
}

#[test]
fn exact_dtw_basics() {
    let a = [0.0, 1.0, 2.0, 3.0];
    assert_eq!(dtw_exact(&a, &a, 1, None).unwrap(), 0.0);
    // [0, 1, 2, 3] against [0, 3]: 0-0, 1-0 or 1-3, ... best total 1 + 1 = 2.
    assert_eq!(dtw_exact(&a, &[0.0, 3.0], 1, None).unwrap(), 2.0);
    assert_eq!(dtw_exact(&a, &[0.0, 3.0], 1, Some(1)).unwrap(), 2.0);
    // A band too narrow to connect the corners.
    assert_eq!(
        dtw_exact(&a, &[0.0, 3.0], 1, Some(0)).unwrap(),
        f64::INFINITY
    );
    let wide = dtw_exact(&a, &[5.0, 5.0, 5.0, 5.0], 1, Some(1)).unwrap();
    assert_eq!(wide, 5.0 + 4.0 + 3.0 + 2.0);
}

#[test]
fn bad_inputs_are_errors_not_numbers() {
    assert_eq!(
        dtw_exact(&[], &[1.0], 1, None),
        Err(MetricError::Empty { which: "first" })
    );
    assert_eq!(
        fastdtw(&[1.0, 2.0, 3.0], &[1.0, 2.0], 2, 1),
        Err(MetricError::Ragged {
            which: "first",
            len: 3,
            dim: 2
        })
    );
    assert_eq!(
        dtw_exact(&[1.0, f64::NAN], &[1.0, 2.0], 1, None),
        Err(MetricError::NonFinite {
            which: "first",
            step: 1
        })
    );
    assert_eq!(fastdtw(&[1.0], &[1.0], 0, 1), Err(MetricError::ZeroDim));
}

fn reference_emd(a: &[f64], b: &[f64], dim: usize) -> f64 {
    let rows = |x: &[f64]| x.chunks(dim).map(|r| r.to_vec()).collect::<Vec<_>>();
    let request = serde_json::json!({ "a": rows(a), "b": rows(b) });
    let v = reference::run_script("emd_reference.py", &request.to_string()).unwrap();
    v["emd"].as_f64().unwrap()
}

/// Real sizes: an agent episode against the 2-3 test demos' points together.
#[test]
fn emd_matches_pot() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    for (n, m, dim) in [
        (100, 3 * 223, 24),
        (200, 810, 39),
        (300, 2 * 300, 46),
        (137, 251, 28),
        (5, 7, 2),
    ] {
        let (a, b) = (random_walk(&mut rng, n, dim), random_walk(&mut rng, m, dim));
        close(emd(&a, &b, dim).unwrap(), reference_emd(&a, &b, dim), "EMD");
    }
    // Points on a coarse grid: repeated points and equal costs everywhere, the
    // degenerate bases that the perturbed masses must get through; equal sizes
    // (an assignment), and the larger set first.
    for (n, m, dim) in [(60, 60, 3), (90, 40, 2), (1, 30, 2), (45, 45, 1)] {
        let mut grid = |count: usize| -> Vec<f64> {
            (0..count * dim)
                .map(|_| rng.gen_range(0..3) as f64)
                .collect()
        };
        let (a, b) = (grid(n), grid(m));
        close(
            emd(&a, &b, dim).unwrap(),
            reference_emd(&a, &b, dim),
            "EMD on a grid",
        );
    }
}

#[test]
fn emd_basics() {
    // Same sets: 0. One point against two: the mean distance.
    let a = [0.0, 0.0, 1.0, 0.0, 0.0, 2.0];
    assert_eq!(emd(&a, &a, 2).unwrap(), 0.0);
    assert!((emd(&[0.0, 0.0], &[3.0, 4.0, 0.0, 1.0], 2).unwrap() - 3.0).abs() < 1e-12);
    // 1-D: the sorted matching. {0, 1} against {0, 1, 2, 3}: each point splits in two.
    let d = emd(&[0.0, 1.0], &[0.0, 1.0, 2.0, 3.0], 1).unwrap();
    assert!((d - 1.0).abs() < 1e-12, "{d}");
    assert!(matches!(emd(&[], &a, 2), Err(MetricError::Empty { .. })));
    assert!(matches!(
        emd(&a, &[1.0, f64::NAN], 2),
        Err(MetricError::NonFinite { .. })
    ));
    assert!(matches!(
        emd(&a, &[1.0, 2.0, 3.0], 2),
        Err(MetricError::Ragged { .. })
    ));
}
