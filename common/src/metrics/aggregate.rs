//! Statistics over seeds, as a results table reports them: mean and sample std,
//! a 95% percentile-bootstrap confidence interval of the mean, the interquartile
//! mean (rliable's practice, Agarwal et al. 2021, from 5 seeds on), and the
//! paper's pooled std over tasks.

use rand::{Rng, SeedableRng};

/// Mean and sample standard deviation (n - 1; 0 for one value).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = if values.len() > 1 {
        (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (mean, std)
}

/// Resamples in [`bootstrap_ci`]: enough that the interval's ends move by less
/// than a rounding step of the tables between seeds of the resampling.
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;

/// The 95% percentile-bootstrap confidence interval of the mean: the 2.5th and
/// 97.5th percentiles of the means of `BOOTSTRAP_RESAMPLES` resamples of
/// `values` with replacement (a fixed resampling seed, so a table is
/// reproducible). With few seeds it is narrow and lies within their range: it
/// says how much the seeds at hand disagree, not what more seeds would show.
pub fn bootstrap_ci(values: &[f64]) -> (f64, f64) {
    let n = values.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x626f_6f74);
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| (0..n).map(|_| values[rng.gen_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (means.len() - 1) as f64).round()) as usize];
    (at(0.025), at(0.975))
}

/// The interquartile mean: the mean of what is left after dropping the lowest
/// and the highest quarter (`floor(n / 4)` values each side, as
/// `scipy.stats.trim_mean(x, 0.25)`).
pub fn interquartile_mean(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let cut = sorted.len() / 4;
    let middle = &sorted[cut..sorted.len() - cut];
    middle.iter().sum::<f64>() / middle.len() as f64
}

/// Pooled seed std of per-task stds, as the paper aggregates: sqrt(mean s_i^2).
pub fn pooled_std(stds: &[f64]) -> f64 {
    (stds.iter().map(|s| s * s).sum::<f64>() / stds.len().max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_std() {
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]);
        assert_eq!(m, 2.0);
        assert!((s - 1.0).abs() < 1e-12);
        assert_eq!(mean_std(&[4.0]), (4.0, 0.0));
    }

    #[test]
    fn bootstrap_interval_brackets_the_mean_within_the_range() {
        let values = [0.2, 0.9, 0.5, 0.7, 0.1];
        let (lo, hi) = bootstrap_ci(&values);
        let (mean, _) = mean_std(&values);
        assert!(lo < mean && mean < hi, "{lo} {mean} {hi}");
        assert!(lo >= 0.1 && hi <= 0.9);
        assert_eq!(bootstrap_ci(&values), (lo, hi), "reproducible");
        assert_eq!(bootstrap_ci(&[0.4]), (0.4, 0.4));
        // The textbook case: for many values the interval is about the mean
        // +- 1.96 standard errors.
        let many: Vec<f64> = (0..400).map(|i| (i % 20) as f64).collect();
        let (m, s) = mean_std(&many);
        let half = 1.96 * s / (many.len() as f64).sqrt();
        let (lo, hi) = bootstrap_ci(&many);
        assert!(
            (lo - (m - half)).abs() < 0.15 * half,
            "{lo} vs {}",
            m - half
        );
        assert!(
            (hi - (m + half)).abs() < 0.15 * half,
            "{hi} vs {}",
            m + half
        );
    }

    #[test]
    fn interquartile_mean_trims_a_quarter_each_side() {
        assert_eq!(interquartile_mean(&[100.0, 1.0, 2.0, 3.0, -50.0]), 2.0);
        assert_eq!(
            interquartile_mean(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]),
            4.5
        );
        assert_eq!(interquartile_mean(&[1.0, 3.0]), 2.0);
    }

    #[test]
    fn pooled_std_is_the_root_mean_square() {
        assert!((pooled_std(&[0.3, 0.4]) - (0.125f64).sqrt()).abs() < 1e-12);
    }
}
