//! The exact earth mover's distance (W1) between two point sets with uniform
//! weights and Euclidean ground cost, by the network simplex on the bipartite
//! transportation problem.
//!
//! Masses are scaled to integers (each of the n first points supplies m/g units,
//! each of the m second points demands n/g, g = gcd(n, m)) and perturbed as Orden
//! does (one more unit in n + 1 per first point), so flows are exact, no basis is
//! degenerate and every pivot lowers the cost; the only rounding is in the costs.
//! The basis is a spanning tree of the n + m points, kept with a preorder thread
//! and subtree sizes (the structure LEMON's network simplex uses); each pivot
//! brings in the cell with the most negative reduced cost in a block of cells
//! (block search, as LEMON and POT do), sends flow around the cycle it closes,
//! and moves the cut subtree as one stretch of the thread, shifting the
//! potentials of that subtree or of the rest, whichever is smaller, rather than
//! re-deriving them from costs. Potentials are kept as heights (a sink's is its
//! dual value negated), so a shift adds one amount to every node it touches.
//! The first basis comes from a coarse version of the same problem: each
//! coarse point is the mean of [`GROUP`] consecutive points (trajectory steps
//! lie near their neighbours), solved the same way (recursively), and the
//! fine cells between every pair of groups its optimal basis links are
//! allocated first, cheapest first; the north-west corner rule along the
//! diagonal direction places what is left. On 200 x 810 trajectory points
//! this cut the solve by a third (about 40% fewer pivots); on points in no
//! order it costs nothing.

use super::{steps, MetricError};

/// Points per group of the coarse problem that guides the first basis.
const GROUP: usize = 4;

/// W1 between the rows of `a` (n x dim) and `b` (m x dim), uniform weights.
pub fn emd(a: &[f64], b: &[f64], dim: usize) -> Result<f64, MetricError> {
    let (n, m) = (steps("first", a, dim)?, steps("second", b, dim)?);
    let cost = cost_matrix(a, b, dim, n, m);
    let simplex = optimal_basis(a, b, dim, &cost);
    let (supply, demand) = unit_masses(n, m);
    Ok(simplex.basis_cost(supply, demand) / (n as f64 * supply as f64))
}

/// Each first point's and each second point's mass as integers: m/g and n/g.
fn unit_masses(n: usize, m: usize) -> (i64, i64) {
    let g = gcd(n, m);
    ((m / g) as i64, (n / g) as i64)
}

/// Orden's perturbation of the unit masses: every first point supplies one
/// unit more in n + 1, the second point last in `sink_order` demands the n extra.
/// No basis is then degenerate, so every pivot lowers the cost (no cycling),
/// and an optimal basis of the perturbed problem is optimal for the uniform one.
fn perturbed_masses(n: usize, m: usize, sink_order: &[usize]) -> (Vec<i64>, Vec<i64>) {
    let (supply, demand) = unit_masses(n, m);
    let scale = n as i64 + 1;
    let supplies = vec![scale * supply + 1; n];
    let mut demands = vec![scale * demand; m];
    demands[sink_order[m - 1]] += n as i64;
    (supplies, demands)
}

/// The solved network simplex between the rows of `a` and `b` (costs given),
/// its first basis guided by the coarse problem where both sets are large
/// enough to coarsen.
fn optimal_basis<'c>(a: &[f64], b: &[f64], dim: usize, cost: &'c [f64]) -> Simplex<'c> {
    let (n, m) = (a.len() / dim, b.len() / dim);
    let guide = if n >= 4 * GROUP && m >= 4 * GROUP {
        coarse_guide(a, b, dim, cost)
    } else {
        Vec::new()
    };
    let order = initial_order(a, b, dim);
    let (supplies, demands) = perturbed_masses(n, m, &order.1);
    let mut simplex = Simplex::new(n, m, cost, &supplies, &demands, &order, &guide);
    simplex.solve();
    simplex
}

/// The fine cells to allocate first, cheapest first: every cell between the
/// points of two groups that the coarse problem's optimal basis links.
fn coarse_guide(a: &[f64], b: &[f64], dim: usize, cost: &[f64]) -> Vec<usize> {
    let (n, m) = (a.len() / dim, b.len() / dim);
    let (coarse_a, coarse_b) = (group_means(a, dim), group_means(b, dim));
    let (cn, cm) = (coarse_a.len() / dim, coarse_b.len() / dim);
    let coarse_cost = cost_matrix(&coarse_a, &coarse_b, dim, cn, cm);
    let coarse = optimal_basis(&coarse_a, &coarse_b, dim, &coarse_cost);
    let mut cells: Vec<(f64, usize)> = Vec::with_capacity((cn + cm) * GROUP * GROUP);
    for (gi, gj) in coarse.basic_cells() {
        for i in gi * GROUP..((gi + 1) * GROUP).min(n) {
            for j in gj * GROUP..((gj + 1) * GROUP).min(m) {
                cells.push((cost[i * m + j], i * m + j));
            }
        }
    }
    cells.sort_unstable_by(|p, q| p.0.total_cmp(&q.0));
    cells.into_iter().map(|(_, cell)| cell).collect()
}

/// The means of each [`GROUP`] consecutive rows (the last group may be smaller).
fn group_means(x: &[f64], dim: usize) -> Vec<f64> {
    x.chunks(GROUP * dim)
        .flat_map(|group| {
            let rows = (group.len() / dim) as f64;
            (0..dim).map(move |d| group.iter().skip(d).step_by(dim).sum::<f64>() / rows)
        })
        .collect()
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Euclidean distances, row i * m + j between a's point i and b's point j.
fn cost_matrix(a: &[f64], b: &[f64], dim: usize, n: usize, m: usize) -> Vec<f64> {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU was just found to support AVX2.
        return unsafe { cost_matrix_avx2(a, b, dim, n, m) };
    }
    cost_matrix_lanes(a, b, dim, n, m)
}

/// The AVX2 path: tiles of 4 of a's points by 8 of b's, the 32 sums held in
/// registers across the coordinates (the plain loop reloads and stores every
/// row once per coordinate). The same operations in the same order as
/// [`cost_matrix_lanes`], so the same result.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn cost_matrix_avx2(a: &[f64], b: &[f64], dim: usize, n: usize, m: usize) -> Vec<f64> {
    use std::arch::x86_64::*;
    const ROWS: usize = 4;
    const COLS: usize = 8;
    let transposed = transpose(b, dim, m);
    let mut cost = vec![0.0; n * m];
    let exact = |cost: &mut [f64], i: usize, j: usize| {
        let mut sum = 0.0;
        for d in 0..dim {
            let t = a[i * dim + d] - transposed[d * m + j];
            sum += t * t;
        }
        cost[i * m + j] = sum.sqrt();
    };
    let tiled_cols = m / COLS * COLS;
    let mut i = 0;
    while i + ROWS <= n {
        for j in (0..tiled_cols).step_by(COLS) {
            let mut sums = [[_mm256_setzero_pd(); 2]; ROWS];
            for d in 0..dim {
                // SAFETY: d * m + j + 8 <= dim * m, as j + 8 <= tiled_cols <= m.
                let y = transposed.as_ptr().add(d * m + j);
                let (y0, y1) = (_mm256_loadu_pd(y), _mm256_loadu_pd(y.add(4)));
                for (r, sum) in sums.iter_mut().enumerate() {
                    let x = _mm256_set1_pd(a[(i + r) * dim + d]);
                    let (t0, t1) = (_mm256_sub_pd(x, y0), _mm256_sub_pd(x, y1));
                    sum[0] = _mm256_add_pd(sum[0], _mm256_mul_pd(t0, t0));
                    sum[1] = _mm256_add_pd(sum[1], _mm256_mul_pd(t1, t1));
                }
            }
            for (r, sum) in sums.iter().enumerate() {
                // SAFETY: (i + r) * m + j + 8 <= n * m, as i + r < n and j + 8 <= m.
                let out = cost.as_mut_ptr().add((i + r) * m + j);
                _mm256_storeu_pd(out, _mm256_sqrt_pd(sum[0]));
                _mm256_storeu_pd(out.add(4), _mm256_sqrt_pd(sum[1]));
            }
        }
        for r in 0..ROWS {
            for j in tiled_cols..m {
                exact(&mut cost, i + r, j);
            }
        }
        i += ROWS;
    }
    for i in i..n {
        for j in 0..m {
            exact(&mut cost, i, j);
        }
    }
    cost
}

/// b (m x dim) as dim x m: each coordinate of all of b's points contiguous.
fn transpose(b: &[f64], dim: usize, m: usize) -> Vec<f64> {
    let mut transposed = vec![0.0; dim * m];
    for (j, point) in b.chunks_exact(dim).enumerate() {
        for (d, &v) in point.iter().enumerate() {
            transposed[d * m + j] = v;
        }
    }
    transposed
}

/// With b transposed (dim x m), each row of costs is summed one coordinate at a
/// time over all of b's points: contiguous loops the compiler vectorises, each
/// distance still summed over the coordinates in order (the same result on
/// every CPU).
fn cost_matrix_lanes(a: &[f64], b: &[f64], dim: usize, n: usize, m: usize) -> Vec<f64> {
    let transposed = transpose(b, dim, m);
    let mut cost = vec![0.0; n * m];
    for (row, x) in cost.chunks_exact_mut(m).zip(a.chunks_exact(dim)) {
        for (&xd, column) in x.iter().zip(transposed.chunks_exact(m)) {
            for (c, &y) in row.iter_mut().zip(column) {
                let t = xd - y;
                *c += t * t;
            }
        }
        for c in row.iter_mut() {
            *c = c.sqrt();
        }
    }
    cost
}

/// Both sets' indices sorted by the sum of their coordinates (a projection on
/// the diagonal; ties keep the index order). Over 20 random pairs of the
/// benchmark's size, sorting along the union's leading principal direction
/// instead saved no pivots and cost a twentieth of the solve; the unsorted
/// order took 10% more pivots.
fn initial_order(a: &[f64], b: &[f64], dim: usize) -> (Vec<usize>, Vec<usize>) {
    let sort = |x: &[f64]| {
        let keys: Vec<f64> = x.chunks_exact(dim).map(|r| r.iter().sum()).collect();
        let mut order: Vec<usize> = (0..keys.len()).collect();
        order.sort_by(|&p, &q| keys[p].total_cmp(&keys[q]));
        order
    };
    (sort(a), sort(b))
}

/// No node (and no cell: a cost matrix of 2^32 cells would not fit in memory).
const NONE: usize = u32::MAX as usize;

/// A node-indexed table of node indices or subtree sizes, stored as u32: half
/// the cache footprint of usize, and every pivot's tree walks wait on these
/// loads (measured 4% faster on 200 x 810 points).
struct NodeTable(Vec<u32>);

impl NodeTable {
    fn new(len: usize, value: usize) -> Self {
        NodeTable(vec![value as u32; len])
    }

    #[inline(always)]
    fn get(&self, x: usize) -> usize {
        self.0[x] as usize
    }

    #[inline(always)]
    fn set(&mut self, x: usize, value: usize) {
        self.0[x] = value as u32;
    }
}

/// The network simplex state. Nodes 0..n are the first set's points (sources),
/// n..n+m the second's (sinks); a cell (i, j) is the arc i -> n + j.
///
/// The basis tree is kept as parent links plus a preorder thread: `thread` and
/// `rev_thread` link the nodes in preorder (circularly), `last[x]` is the last
/// node of x's subtree in that order and `size[x]` its node count. A subtree is
/// then one stretch of the thread, so a pivot moves it by relinking its ends and
/// re-threading the few nodes on the path it is re-rooted along, and shifts
/// heights in one pass along the thread; `size` finds the cycle's apex without
/// depths.
struct Simplex<'a> {
    n: usize,
    m: usize,
    cost: &'a [f64],
    /// Flow on each node's parent cell (every basic cell is one node's).
    flow: Vec<i64>,
    parent: NodeTable,
    /// The basic cell to the parent.
    parent_cell: Vec<usize>,
    thread: NodeTable,
    rev_thread: NodeTable,
    last: NodeTable,
    size: NodeTable,
    /// Heights: h_i - h_j = c_ij on every basic cell (source i, sink j). A
    /// source's height is its dual potential, a sink's the negated one, so the
    /// reduced cost of a cell is c_ij - h_i + h_j and re-hanging a subtree
    /// shifts all its heights by the same amount.
    height: Vec<f64>,
    block: usize,
    /// Where the next block starts: (row, column).
    cursor: (usize, usize),
    tolerance: f64,
    /// Scratch reused by every pivot: the cycle's two sides and the thread
    /// stretches the re-rooted subtree is re-threaded from.
    from_j: Vec<usize>,
    from_i: Vec<usize>,
    pieces: Vec<(usize, usize)>,
}

impl<'a> Simplex<'a> {
    fn new(
        n: usize,
        m: usize,
        cost: &'a [f64],
        supply: &[i64],
        demand: &[i64],
        order: &(Vec<usize>, Vec<usize>),
        guide: &[usize],
    ) -> Self {
        let nodes = n + m;
        assert!(
            n * m < NONE,
            "{n} x {m} cells: more than the solver indexes"
        );
        let scale = cost.iter().fold(0.0f64, |acc, &c| acc.max(c));
        let mut s = Simplex {
            n,
            m,
            cost,
            flow: vec![0; nodes],
            parent: NodeTable::new(nodes, NONE),
            parent_cell: vec![NONE; nodes],
            thread: NodeTable::new(nodes, NONE),
            rev_thread: NodeTable::new(nodes, NONE),
            last: NodeTable::new(nodes, NONE),
            size: NodeTable::new(nodes, 1),
            height: vec![0.0; nodes],
            // 2 sqrt(n m) (LEMON: sqrt(n m)): on 200 x 810 points the fastest of
            // 1, 2, 4 and 8 sqrt(n m); larger blocks save pivots but price more
            // per pivot.
            block: (2.0 * ((n * m) as f64).sqrt()).ceil() as usize,
            cursor: (0, 0),
            tolerance: 1e-12 * scale.max(1.0),
            from_j: Vec::new(),
            from_i: Vec::new(),
            pieces: Vec::new(),
        };
        let cells = s.initial_basis(supply, demand, order, guide);
        s.build_tree(&cells);
        s
    }

    /// The first basis: the `guide` cells in their order, each taking what its
    /// two points have left, then the north-west corner rule over the points
    /// still unserved, both sets sorted along the diagonal direction (so those
    /// allocations pair points that lie alike). Every allocation exhausts one
    /// point (both only at the very end: the perturbed masses never tie), so
    /// the n + m - 1 cells form a spanning tree. Returns them with their flows.
    fn initial_basis(
        &mut self,
        supply: &[i64],
        demand: &[i64],
        (rows, cols): &(Vec<usize>, Vec<usize>),
        guide: &[usize],
    ) -> Vec<(usize, i64)> {
        let (n, m) = (self.n, self.m);
        let mut left_supply = supply.to_vec();
        let mut left_demand = demand.to_vec();
        let mut basis = Vec::with_capacity(n + m - 1);
        for &cell in guide {
            let (i, j) = (cell / m, cell % m);
            let amount = left_supply[i].min(left_demand[j]);
            if amount > 0 {
                basis.push((cell, amount));
                left_supply[i] -= amount;
                left_demand[j] -= amount;
            }
        }
        let next_row = |r: usize, left: &[i64]| (r..n).find(|&r| left[rows[r]] > 0).unwrap_or(n);
        let next_col = |c: usize, left: &[i64]| (c..m).find(|&c| left[cols[c]] > 0).unwrap_or(m);
        let (mut r, mut c) = (next_row(0, &left_supply), next_col(0, &left_demand));
        while r < n && c < m {
            let (i, j) = (rows[r], cols[c]);
            let amount = left_supply[i].min(left_demand[j]);
            basis.push((i * m + j, amount));
            left_supply[i] -= amount;
            left_demand[j] -= amount;
            if left_supply[i] == 0 {
                r = next_row(r + 1, &left_supply);
            }
            if left_demand[j] == 0 {
                c = next_col(c + 1, &left_demand);
            }
        }
        debug_assert_eq!(basis.len(), n + m - 1, "a non-degenerate first basis");
        basis
    }

    /// The basic cells (the parent cells of every node but the root, node 0) as
    /// (first point, second point).
    fn basic_cells(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let m = self.m;
        (1..self.n + m).map(move |x| (self.parent_cell[x] / m, self.parent_cell[x] % m))
    }

    /// Parents, heights, thread, subtree ends and sizes of the basis tree
    /// rooted at node 0, by one depth-first walk.
    fn build_tree(&mut self, basis: &[(usize, i64)]) {
        let (n, m) = (self.n, self.m);
        let mut adjacent: Vec<Vec<(usize, usize, i64)>> = vec![Vec::new(); n + m];
        for &(cell, flow) in basis {
            let (i, j) = (cell / m, n + cell % m);
            adjacent[i].push((j, cell, flow));
            adjacent[j].push((i, cell, flow));
        }
        let mut preorder = Vec::with_capacity(n + m);
        let mut stack = vec![0usize];
        while let Some(node) = stack.pop() {
            preorder.push(node);
            for &(next, cell, flow) in &adjacent[node] {
                if cell == self.parent_cell[node] {
                    continue;
                }
                self.parent.set(next, node);
                self.parent_cell[next] = cell;
                self.flow[next] = flow;
                self.height[next] = if next < n {
                    self.height[node] + self.cost[cell]
                } else {
                    self.height[node] - self.cost[cell]
                };
                stack.push(next);
            }
        }
        debug_assert_eq!(preorder.len(), n + m, "the basis spans every point");
        for (k, &node) in preorder.iter().enumerate() {
            let next = preorder[(k + 1) % preorder.len()];
            self.thread.set(node, next);
            self.rev_thread.set(next, node);
            self.last.set(node, node);
        }
        // Children come after their parents: sizes and subtree ends bottom-up.
        // Backwards, a node's first child met is its last in preorder, whose
        // subtree's end is the node's.
        let mut end_known = vec![false; n + m];
        for &node in preorder.iter().rev() {
            let up = self.parent.get(node);
            if up != NONE {
                self.size.set(up, self.size.get(up) + self.size.get(node));
                if !end_known[up] {
                    self.last.set(up, self.last.get(node));
                    end_known[up] = true;
                }
            }
        }
    }

    /// The cell with the most negative reduced cost in the next block(s), if any.
    /// Blocks run along rows (and wrap from the last row to the first), so each row's
    /// height is read once and the inner loop is a plain slice scan: the least
    /// c_ij + h_j of a row segment first, then, only when it beats the best so
    /// far, where it is (within the strip that holds it).
    // pivot, move_subtree and entering are kept out of line: inlined into the
    // solve loop they ran 6% slower (200 x 810 points), register pressure.
    #[inline(never)]
    fn entering(&mut self) -> Option<usize> {
        let (n, m) = (self.n, self.m);
        let cells = n * m;
        let mut best = (NONE, -self.tolerance);
        let mut scanned = 0;
        let sink_height = &self.height[n..];
        // The cursor's row and column are carried along, not divided out of a
        // cell index per segment (2% of the solve).
        let (mut row, mut col) = self.cursor;
        while scanned < cells {
            let mut left = self.block.min(cells - scanned);
            scanned += left;
            while left > 0 {
                let take = left.min(m - col);
                let cell = row * m + col;
                let costs = &self.cost[cell..cell + take];
                let sinks = &sink_height[col..col + take];
                let hi = self.height[row];
                let (lowest, strip) = lowest_sum(costs, sinks);
                if lowest - hi < best.1 {
                    let k = strip
                        + costs[strip..]
                            .iter()
                            .zip(&sinks[strip..])
                            .position(|(&c, &h)| c + h == lowest)
                            .expect("the least sum is in its strip");
                    best = (cell + k, lowest - hi);
                }
                left -= take;
                col += take;
                if col == m {
                    col = 0;
                    row = if row + 1 == n { 0 } else { row + 1 };
                }
            }
            if best.0 != NONE {
                break;
            }
        }
        self.cursor = (row, col);
        (best.0 != NONE).then_some(best.0)
    }

    fn solve(&mut self) {
        while let Some(cell) = self.entering() {
            self.pivot(cell);
        }
    }

    #[inline(never)]
    fn pivot(&mut self, entering: usize) {
        let n = self.n;
        let (i, j) = (entering / self.m, n + entering % self.m);
        // The cycle: entering (+), then the tree path from j up to the apex and
        // down to i. Walking up from j, a sink's parent cell is traversed sink ->
        // source (-), a source's source -> sink (+); from i's side the opposite.
        // An ancestor's subtree is larger, so the smaller side steps up.
        let (mut from_j, mut from_i) = (
            std::mem::take(&mut self.from_j),
            std::mem::take(&mut self.from_i),
        );
        from_j.clear();
        from_i.clear();
        let (mut u, mut v) = (j, i);
        while u != v {
            if self.size.get(u) < self.size.get(v) {
                from_j.push(u);
                u = self.parent.get(u);
            } else {
                from_i.push(v);
                v = self.parent.get(v);
            }
        }
        let minus_j = |node: usize| node >= n;
        let minus_i = |node: usize| node < n;
        // The leaving cell: the blocking one (the perturbed masses make it
        // unique, and theta > 0).
        let (mut cut_at, mut cut_on_j_side, mut theta) = (NONE, true, i64::MAX);
        for (k, &node) in from_j.iter().enumerate() {
            let f = self.flow[node];
            if minus_j(node) && f < theta {
                (cut_at, theta) = (k, f);
            }
        }
        for (k, &node) in from_i.iter().enumerate() {
            let f = self.flow[node];
            if minus_i(node) && f < theta {
                (cut_at, cut_on_j_side, theta) = (k, false, f);
            }
        }
        for &node in &from_j {
            self.flow[node] += if minus_j(node) { -theta } else { theta };
        }
        for &node in &from_i {
            self.flow[node] += if minus_i(node) { -theta } else { theta };
        }
        // Cutting the leaving cell detaches the subtree below `cut`, which holds
        // j if `cut` is on j's side, else i; the entering cell hangs it back,
        // re-rooted at that end, from the other.
        let (inner, outer) = if cut_on_j_side { (j, i) } else { (i, j) };
        // The entering cell must price at zero: h_i - h_j = c_ij.
        let shift = if inner < n {
            self.cost[entering] + self.height[outer] - self.height[inner]
        } else {
            self.height[outer] - self.cost[entering] - self.height[inner]
        };
        let (cut_side, other_side) = if cut_on_j_side {
            (&from_j, &from_i)
        } else {
            (&from_i, &from_j)
        };
        self.move_subtree(cut_side, cut_at, outer, other_side, (entering, theta));
        self.from_j = from_j;
        self.from_i = from_i;
        // Heights: the moved subtree's shift by `shift`, or, what prices the
        // same, the rest of the tree's by -`shift`: whichever has fewer nodes.
        // The stretch is walked from both ends at once: each step waits on a
        // thread load, so two independent walks overlap.
        let (moved, total) = (self.size.get(inner), n + self.m);
        let (first, end, count, shift) = if 2 * moved <= total {
            (inner, self.last.get(inner), moved, shift)
        } else {
            let after = self.thread.get(self.last.get(inner));
            (after, self.rev_thread.get(inner), total - moved, -shift)
        };
        let height = &mut self.height[..];
        let (thread, rev_thread) = (&self.thread, &self.rev_thread);
        let (mut x, mut y) = (first, end);
        for _ in 0..count / 2 {
            height[x] += shift;
            height[y] += shift;
            x = thread.get(x);
            y = rev_thread.get(y);
        }
        if count % 2 == 1 {
            height[x] += shift;
        }
    }

    /// Detaches the subtree of the cut node and hangs it by the cell `entering`
    /// from `outer`, re-rooted at `inner`: parents along the re-rooting path,
    /// thread, subtree ends and sizes. The cycle's two sides are the tree paths
    /// up to its apex (exclusive), read as arrays rather than chased again:
    /// `cut_side` from `inner`, holding the cut node at `cut_at`, and
    /// `other_side` from `outer` (empty when `outer` is the apex). Above the
    /// apex no size changes.
    #[inline(never)]
    fn move_subtree(
        &mut self,
        cut_side: &[usize],
        cut_at: usize,
        outer: usize,
        other_side: &[usize],
        (entering, theta): (usize, i64),
    ) {
        // The re-rooting path from `inner` up to the cut node.
        let stem = &cut_side[..=cut_at];
        let (inner, cut) = (stem[0], stem[cut_at]);
        let moved = self.size.get(cut);
        let (cut_parent, cut_last) = (self.parent.get(cut), self.last.get(cut));
        let (before, after) = (self.rev_thread.get(cut), self.thread.get(cut_last));

        // The re-rooted subtree's preorder: inner's old subtree, then each stem
        // node followed by what its old subtree holds besides the stem node below
        // it. Stretches as (first, last) in the old thread, read before relinking.
        let mut pieces = std::mem::take(&mut self.pieces);
        pieces.clear();
        pieces.push((inner, self.last.get(inner)));
        for w in stem.windows(2) {
            let (below, at) = (w[0], w[1]);
            pieces.push((at, self.rev_thread.get(below)));
            if self.last.get(below) != self.last.get(at) {
                pieces.push((self.thread.get(self.last.get(below)), self.last.get(at)));
            }
        }
        let new_last = pieces.last().expect("inner's piece").1;
        // New sizes along the stem: a stem node's new subtree is the moved one
        // less the old subtree of the stem node below it.
        for t in (1..stem.len()).rev() {
            self.size.set(stem[t], moved - self.size.get(stem[t - 1]));
        }
        self.size.set(inner, moved);
        // The cut's cell leaves; the stem's cells now hang each node from the one
        // below it; the entering cell, with its flow, hangs `inner` from `outer`.
        for t in (1..stem.len()).rev() {
            self.parent.set(stem[t], stem[t - 1]);
            self.parent_cell[stem[t]] = self.parent_cell[stem[t - 1]];
            self.flow[stem[t]] = self.flow[stem[t - 1]];
        }
        self.parent.set(inner, outer);
        self.parent_cell[inner] = entering;
        self.flow[inner] = theta;
        for &s in stem {
            self.last.set(s, new_last);
        }
        for w in pieces.windows(2) {
            self.thread.set(w[0].1, w[1].0);
            self.rev_thread.set(w[1].0, w[0].1);
        }
        self.pieces = pieces;

        // Out of the old place: the thread skips the stretch; ancestors whose
        // subtree ended with it end before it; ancestors below the apex shrink.
        self.thread.set(before, after);
        self.rev_thread.set(after, before);
        let mut a = cut_parent;
        while a != NONE && self.last.get(a) == cut_last {
            self.last.set(a, before);
            a = self.parent.get(a);
        }
        for &a in &cut_side[cut_at + 1..] {
            self.size.set(a, self.size.get(a) - moved);
        }
        // Into the new place, right after `outer`: if `outer` is now a leaf, the
        // subtrees that ended with it end with the moved one; ancestors below the
        // apex grow.
        let next = self.thread.get(outer);
        self.thread.set(outer, inner);
        self.rev_thread.set(inner, outer);
        self.thread.set(new_last, next);
        self.rev_thread.set(next, new_last);
        if self.last.get(outer) == outer {
            let mut a = outer;
            while a != NONE && self.last.get(a) == outer {
                self.last.set(a, new_last);
                a = self.parent.get(a);
            }
        }
        for &a in other_side {
            self.size.set(a, self.size.get(a) + moved);
        }
    }

    /// The cost of the final basis's flows for the unperturbed uniform masses
    /// (`supply` per source, `demand` per sink): each tree cell carries the net
    /// mass of the subtree below it, taken children first (reverse preorder).
    fn basis_cost(&self, supply: i64, demand: i64) -> f64 {
        let n = self.n;
        let mut net: Vec<i64> = (0..n + self.m)
            .map(|x| if x < n { supply } else { -demand })
            .collect();
        let mut total = 0.0;
        let root = 0;
        let mut x = self.rev_thread.get(root);
        while x != root {
            let up = self.parent.get(x);
            let flow = if x < n { net[x] } else { -net[x] };
            debug_assert!(flow >= 0, "an optimal basis carries no negative flow");
            total += flow as f64 * self.cost[self.parent_cell[x]];
            net[up] += net[x];
            x = self.rev_thread.get(x);
        }
        total
    }
}

/// The least costs[k] + sinks[k] and where the strip of [`STRIP`] cells that
/// first holds it starts: the same code compiled for AVX2 where the CPU has it
/// (four f64 lanes per register instead of two; the detection is cached), so
/// the result is the same either way.
fn lowest_sum(costs: &[f64], sinks: &[f64]) -> (f64, usize) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU was just found to support AVX2.
        return unsafe { lowest_sum_avx2(costs, sinks) };
    }
    lowest_sum_lanes(costs, sinks)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lowest_sum_avx2(costs: &[f64], sinks: &[f64]) -> (f64, usize) {
    lowest_sum_lanes(costs, sinks)
}

/// Cells per strip: the minimum is taken per strip, so finding where it lies
/// rescans one strip rather than the row.
const STRIP: usize = 64;

/// Minima in eight independent lanes (one running minimum would be a chain of
/// dependent compares), with branch-free selects the compiler vectorises.
#[inline(always)]
fn lowest_sum_lanes(costs: &[f64], sinks: &[f64]) -> (f64, usize) {
    const LANES: usize = 8;
    let mut best = (f64::INFINITY, 0);
    for (strip, (c, h)) in costs.chunks(STRIP).zip(sinks.chunks(STRIP)).enumerate() {
        let (cs, hs) = (c.chunks_exact(LANES), h.chunks_exact(LANES));
        let mut low = f64::INFINITY;
        for (&c, &h) in cs.remainder().iter().zip(hs.remainder()) {
            let sum = c + h;
            low = if sum < low { sum } else { low };
        }
        let mut lanes = [f64::INFINITY; LANES];
        for (c, h) in cs.zip(hs) {
            for l in 0..LANES {
                let sum = c[l] + h[l];
                lanes[l] = if sum < lanes[l] { sum } else { lanes[l] };
            }
        }
        for value in lanes {
            low = if value < low { value } else { low };
        }
        if low < best.0 {
            best = (low, strip * STRIP);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;

    impl Simplex<'_> {
        /// Every invariant of the basis tree, the flows and the heights.
        fn check(&self, supply: &[i64], demand: &[i64]) {
            let (n, m) = (self.n, self.m);
            // The thread visits every node once, in an order where each subtree is
            // the `size` nodes from its root to its `last`.
            let mut order = vec![0usize];
            while order.len() <= n + m {
                let next = self.thread.get(*order.last().unwrap());
                if next == 0 {
                    break;
                }
                order.push(next);
            }
            assert_eq!(order.len(), n + m, "the thread visits every node once");
            let mut position = vec![0; n + m];
            for (k, &x) in order.iter().enumerate() {
                position[x] = k;
                assert_eq!(
                    self.rev_thread.get(self.thread.get(x)),
                    x,
                    "rev_thread mirrors thread"
                );
            }
            let mut sizes = vec![1usize; n + m];
            for &x in order.iter().rev() {
                if self.parent.get(x) != NONE {
                    sizes[self.parent.get(x)] += sizes[x];
                }
            }
            for &x in &order {
                assert_eq!(self.size.get(x), sizes[x], "size of {x}");
                assert_eq!(
                    position[self.last.get(x)],
                    position[x] + sizes[x] - 1,
                    "last of {x}"
                );
                let up = self.parent.get(x);
                if up == NONE {
                    assert_eq!(x, 0, "only the root has no parent");
                    continue;
                }
                assert!(position[up] < position[x], "a parent precedes its child");
                let cell = self.parent_cell[x];
                let (i, j) = (cell / m, n + cell % m);
                assert!(
                    (i, j) == (x, up) || (i, j) == (up, x),
                    "the parent cell joins them"
                );
                let residual = self.height[i] - self.height[j] - self.cost[cell];
                assert!(residual.abs() < 1e-9, "heights off by {residual} on {cell}");
                assert!(self.flow[x] > 0, "perturbed flows stay positive");
            }
            let mut shipped = vec![0i64; n + m];
            for x in 1..n + m {
                let cell = self.parent_cell[x];
                shipped[cell / m] += self.flow[x];
                shipped[n + cell % m] += self.flow[x];
            }
            for i in 0..n {
                assert_eq!(shipped[i], supply[i], "source {i} ships its supply");
            }
            for j in 0..m {
                assert_eq!(shipped[n + j], demand[j], "sink {j} receives its demand");
            }
        }
    }

    /// The tiled AVX2 cost matrix is the plain one bit for bit, tails included.
    #[test]
    fn cost_matrix_paths_agree() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for (n, m, dim) in [(7, 13, 5), (8, 16, 39), (1, 3, 2), (9, 810, 24)] {
            let a: Vec<f64> = (0..n * dim).map(|_| rng.gen_range(-3.0..3.0)).collect();
            let b: Vec<f64> = (0..m * dim).map(|_| rng.gen_range(-3.0..3.0)).collect();
            let plain = cost_matrix_lanes(&a, &b, dim, n, m);
            for (k, c) in plain.iter().enumerate() {
                let (i, j) = (k / m, k % m);
                let direct: f64 = (0..dim)
                    .map(|d| (a[i * dim + d] - b[j * dim + d]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!((c - direct).abs() <= 1e-12 * direct.max(1.0));
            }
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU was just found to support AVX2.
                let tiled = unsafe { cost_matrix_avx2(&a, &b, dim, n, m) };
                assert_eq!(tiled, plain, "{n} x {m} x {dim}");
            }
        }
    }

    /// Every pivot keeps the tree, flows and heights consistent, on random
    /// points and on a coarse grid (ties everywhere), and the result is optimal.
    #[test]
    fn pivots_keep_the_tree_consistent() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut total_pivots = 0;
        for (n, m, dim, grid) in [
            (23, 41, 3, false),
            (30, 30, 2, true),
            (40, 17, 2, true),
            (1, 9, 2, false),
            (70, 110, 4, false),
        ] {
            let mut points = |count: usize| -> Vec<f64> {
                (0..count * dim)
                    .map(|_| {
                        if grid {
                            rng.gen_range(0..3) as f64
                        } else {
                            rng.gen_range(-1.0..1.0)
                        }
                    })
                    .collect()
            };
            let (a, b) = (points(n), points(m));
            let cost = cost_matrix(&a, &b, dim, n, m);
            let order = initial_order(&a, &b, dim);
            let (supplies, demands) = perturbed_masses(n, m, &order.1);
            // A first basis guided by the coarse problem where the sets are large
            // enough, as `optimal_basis` builds it.
            let guide = if n >= 4 * GROUP && m >= 4 * GROUP {
                coarse_guide(&a, &b, dim, &cost)
            } else {
                Vec::new()
            };
            let mut simplex = Simplex::new(n, m, &cost, &supplies, &demands, &order, &guide);
            simplex.check(&supplies, &demands);
            let mut pivots = 0;
            while let Some(cell) = simplex.entering() {
                simplex.pivot(cell);
                simplex.check(&supplies, &demands);
                pivots += 1;
                assert!(pivots < 100 * (n + m), "no end to the pivots");
            }
            // Optimal: no cell has a negative reduced cost.
            for i in 0..n {
                for j in 0..m {
                    let reduced = cost[i * m + j] - simplex.height[i] + simplex.height[n + j];
                    assert!(
                        reduced > -1e-9,
                        "cell ({i}, {j}) could still improve: {reduced}"
                    );
                }
            }
            total_pivots += pivots;
        }
        assert!(total_pivots > 50, "the cases pivot ({total_pivots})");
    }
}
