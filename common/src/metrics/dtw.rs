//! Dynamic time warping with a Euclidean point cost.

use super::{steps, MetricError};

fn euclidean(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Exact DTW distance: the least total point cost over all monotone alignments.
/// With `band`, only cells with |i - j * N / M| <= band are allowed (Sakoe-Chiba,
/// scaled to unequal lengths); a band too narrow to connect the corners gives
/// infinity.
pub fn dtw_exact(
    a: &[f64],
    b: &[f64],
    dim: usize,
    band: Option<usize>,
) -> Result<f64, MetricError> {
    let (n, m) = (steps("first", a, dim)?, steps("second", b, dim)?);
    let inside = |i: usize, j: usize| match band {
        None => true,
        Some(w) => (i as f64 - j as f64 * n as f64 / m as f64).abs() <= w as f64,
    };
    // Two rows of the cumulative cost matrix, with a border of infinities.
    let mut prev = vec![f64::INFINITY; m + 1];
    let mut cur = vec![f64::INFINITY; m + 1];
    prev[0] = 0.0;
    for i in 1..=n {
        cur[0] = f64::INFINITY;
        let row = &a[(i - 1) * dim..i * dim];
        for j in 1..=m {
            cur[j] = if inside(i - 1, j - 1) {
                let best = prev[j].min(cur[j - 1]).min(prev[j - 1]);
                best + euclidean(row, &b[(j - 1) * dim..j * dim])
            } else {
                f64::INFINITY
            };
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    Ok(prev[m])
}

/// DTW as the `fastdtw` package (0.3.4) computes it with `dist=euclidean`:
/// recursively halve both series (averaging pairs), solve the coarse problem,
/// project its path back with `radius` cells of slack, and run DTW inside that
/// window; series shorter than radius + 2 are solved exactly. Ties between moves
/// are broken as the package does (up, then left, then diagonal).
pub fn fastdtw(a: &[f64], b: &[f64], dim: usize, radius: usize) -> Result<f64, MetricError> {
    steps("first", a, dim)?;
    steps("second", b, dim)?;
    Ok(fast(a, b, dim, radius).0)
}

type Path = Vec<(usize, usize)>;

fn fast(a: &[f64], b: &[f64], dim: usize, radius: usize) -> (f64, Path) {
    let (n, m) = (a.len() / dim, b.len() / dim);
    let min_size = radius + 2;
    if n < min_size || m < min_size {
        return windowed(a, b, dim, &full_window(n, m));
    }
    let (coarse_a, coarse_b) = (halve(a, dim), halve(b, dim));
    let (_, path) = fast(&coarse_a, &coarse_b, dim, radius);
    windowed(a, b, dim, &expand_window(&path, n, m, radius))
}

fn halve(x: &[f64], dim: usize) -> Vec<f64> {
    let n = x.len() / dim;
    let mut out = Vec::with_capacity(n / 2 * dim);
    for i in (0..n - n % 2).step_by(2) {
        for d in 0..dim {
            out.push((x[i * dim + d] + x[(i + 1) * dim + d]) / 2.0);
        }
    }
    out
}

/// Per row i of the finer grid, the contiguous range of allowed columns.
type Window = Vec<(usize, usize)>;

fn full_window(n: usize, m: usize) -> Window {
    vec![(0, m); n]
}

fn expand_window(path: &Path, n: usize, m: usize, radius: usize) -> Window {
    let r = radius as isize;
    let mut cells = std::collections::HashSet::new();
    for &(i, j) in path {
        for di in -r..=r {
            for dj in -r..=r {
                let (ci, cj) = (i as isize + di, j as isize + dj);
                for (fi, fj) in [
                    (2 * ci, 2 * cj),
                    (2 * ci, 2 * cj + 1),
                    (2 * ci + 1, 2 * cj),
                    (2 * ci + 1, 2 * cj + 1),
                ] {
                    cells.insert((fi, fj));
                }
            }
        }
    }
    // Row by row, the package scans columns from the previous row's first cell
    // and stops at the first gap after the row's cells begin.
    let mut window = Vec::with_capacity(n);
    let mut start = 0usize;
    for i in 0..n {
        let mut first = None;
        let mut end = start;
        for j in start..m {
            if cells.contains(&(i as isize, j as isize)) {
                first.get_or_insert(j);
                end = j + 1;
            } else if first.is_some() {
                break;
            }
        }
        let lo = first.unwrap_or(start);
        window.push((lo, end.max(lo)));
        start = lo;
    }
    window
}

fn windowed(a: &[f64], b: &[f64], dim: usize, window: &Window) -> (f64, Path) {
    let (n, m) = (a.len() / dim, b.len() / dim);
    // Cumulative costs of the window's cells, row by row, with the move taken.
    let mut rows: Vec<(usize, Vec<(f64, u8)>)> = Vec::with_capacity(n);
    let cost_at = |rows: &Vec<(usize, Vec<(f64, u8)>)>, i: usize, j: usize| -> f64 {
        // i, j are 1-based; (0, 0) is the origin.
        if i == 0 {
            return if j == 0 { 0.0 } else { f64::INFINITY };
        }
        if j == 0 {
            return f64::INFINITY;
        }
        let (lo, cells) = &rows[i - 1];
        match (j - 1).checked_sub(*lo) {
            Some(k) if k < cells.len() => cells[k].0,
            _ => f64::INFINITY,
        }
    };
    for (i, &(lo, hi)) in window.iter().enumerate().take(n) {
        let mut cells = Vec::with_capacity(hi - lo);
        for j in lo..hi {
            let d = euclidean(&a[i * dim..(i + 1) * dim], &b[j * dim..(j + 1) * dim]);
            let (ii, jj) = (i + 1, j + 1);
            let up = cost_at(&rows, ii - 1, jj);
            let left = if j > lo {
                cells.last().map_or(f64::INFINITY, |c: &(f64, u8)| c.0)
            } else {
                f64::INFINITY
            };
            let diag = cost_at(&rows, ii - 1, jj - 1);
            // Python's min() keeps the first of equal keys: up, left, diagonal.
            let (mut best, mut step) = (up + d, 0u8);
            if left + d < best {
                (best, step) = (left + d, 1);
            }
            if diag + d < best {
                (best, step) = (diag + d, 2);
            }
            cells.push((best, step));
        }
        rows.push((lo, cells));
    }
    let total = cost_at(&rows, n, m);
    let mut path = Vec::new();
    let (mut i, mut j) = (n, m);
    while i > 0 || j > 0 {
        path.push((i - 1, j - 1));
        let (lo, cells) = &rows[i - 1];
        match cells[j - 1 - lo].1 {
            0 => i -= 1,
            1 => j -= 1,
            _ => {
                i -= 1;
                j -= 1;
            }
        }
        if i == 0 && j > 0 || j == 0 && i > 0 {
            // Only the origin connects to the border; the package's path ends there.
            break;
        }
    }
    path.reverse();
    (total, path)
}
