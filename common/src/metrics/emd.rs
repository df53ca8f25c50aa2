//! The exact earth mover's distance (W1) between two point sets with uniform
//! weights and Euclidean ground cost, by the network simplex on the bipartite
//! transportation problem.
//!
//! Masses are scaled to integers (each of the n first points supplies m/g units,
//! each of the m second points demands n/g, g = gcd(n, m)), so flows are exact and
//! the only rounding is in the costs. The basis is a spanning tree of the n + m
//! points; each pivot brings in the cell with the most negative reduced cost in a
//! block of 4 sqrt(n m) cells (block search, as LEMON and POT do with sqrt(n m)) and sends
//! flow around the cycle it closes. The first basis is a greedy least-cost plan
//! over each point's nearest candidates, completed by the north-west corner rule
//! along the principal direction (on 200 x 810 points it saves about 10% of the
//! pivots that a north-west corner start needs).

use super::{steps, MetricError};

/// W1 between the rows of `a` (n x dim) and `b` (m x dim), uniform weights.
pub fn emd(a: &[f64], b: &[f64], dim: usize) -> Result<f64, MetricError> {
    let (n, m) = (steps("first", a, dim)?, steps("second", b, dim)?);
    let cost = cost_matrix(a, b, dim, n, m);
    let g = gcd(n, m);
    let (supply, demand) = ((m / g) as i64, (n / g) as i64);
    let mut simplex = Simplex::new(n, m, &cost, supply, demand, &initial_order(a, b, dim, n, m));
    simplex.solve();
    Ok(simplex.total_cost() / (n as f64 * supply as f64))
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

fn cost_matrix(a: &[f64], b: &[f64], dim: usize, n: usize, m: usize) -> Vec<f64> {
    let mut cost = vec![0.0; n * m];
    for i in 0..n {
        let x = &a[i * dim..(i + 1) * dim];
        for (j, c) in cost[i * m..(i + 1) * m].iter_mut().enumerate() {
            let y = &b[j * dim..(j + 1) * dim];
            *c = x
                .iter()
                .zip(y)
                .map(|(p, q)| (p - q) * (p - q))
                .sum::<f64>()
                .sqrt();
        }
    }
    cost
}

/// Both sets' indices sorted along the leading principal direction of their union
/// (a few power iterations on the covariance).
fn initial_order(a: &[f64], b: &[f64], dim: usize, n: usize, m: usize) -> (Vec<usize>, Vec<usize>) {
    let rows = || a.chunks_exact(dim).chain(b.chunks_exact(dim));
    let total = (n + m) as f64;
    let mut mean = vec![0.0; dim];
    for r in rows() {
        for (s, v) in mean.iter_mut().zip(r) {
            *s += v / total;
        }
    }
    let mut direction: Vec<f64> = (0..dim).map(|d| 1.0 + d as f64 * 1e-3).collect();
    for _ in 0..8 {
        let mut next = vec![0.0; dim];
        for r in rows() {
            let dot: f64 = r
                .iter()
                .zip(&mean)
                .zip(&direction)
                .map(|((v, mu), w)| (v - mu) * w)
                .sum();
            for ((s, v), mu) in next.iter_mut().zip(r).zip(&mean) {
                *s += dot * (v - mu);
            }
        }
        let norm = next.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm == 0.0 {
            break;
        }
        direction = next.into_iter().map(|v| v / norm).collect();
    }
    let project = |r: &[f64]| -> f64 { r.iter().zip(&direction).map(|(v, w)| v * w).sum() };
    let sort = |x: &[f64], len: usize| {
        let keys: Vec<f64> = x.chunks_exact(dim).map(project).collect();
        let mut order: Vec<usize> = (0..len).collect();
        order.sort_by(|&p, &q| keys[p].total_cmp(&keys[q]));
        order
    };
    (sort(a, n), sort(b, m))
}

const NONE: usize = usize::MAX;
/// Nearest candidates per point for the greedy first basis.
const CANDIDATES: usize = 24;

struct UnionFind(Vec<usize>);

impl UnionFind {
    fn new(n: usize) -> Self {
        Self((0..n).collect())
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.0[x] != x {
            self.0[x] = self.0[self.0[x]];
            x = self.0[x];
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        self.0[ra] = rb;
    }
}

/// The network simplex state. Nodes 0..n are the first set's points (sources),
/// n..n+m the second's (sinks); a cell (i, j) is the arc i -> n + j.
struct Simplex<'a> {
    n: usize,
    m: usize,
    cost: &'a [f64],
    /// Flow on each cell, by cell index i * m + j (zero off the basis).
    flow: Vec<i64>,
    /// Basic cells at each node: (neighbour node, cell).
    adjacent: Vec<Vec<(usize, usize)>>,
    parent: Vec<usize>,
    /// The basic cell to the parent.
    parent_cell: Vec<usize>,
    depth: Vec<usize>,
    /// y_i + y_j = c_ij on every basic cell.
    potential: Vec<f64>,
    block: usize,
    cursor: usize,
    tolerance: f64,
}

impl<'a> Simplex<'a> {
    fn new(
        n: usize,
        m: usize,
        cost: &'a [f64],
        supply: i64,
        demand: i64,
        order: &(Vec<usize>, Vec<usize>),
    ) -> Self {
        let nodes = n + m;
        let scale = cost.iter().fold(0.0f64, |acc, &c| acc.max(c));
        let mut s = Simplex {
            n,
            m,
            cost,
            flow: vec![0; n * m],
            adjacent: vec![Vec::new(); nodes],
            parent: vec![NONE; nodes],
            parent_cell: vec![NONE; nodes],
            depth: vec![0; nodes],
            potential: vec![0.0; nodes],
            // 4 sqrt(n m): on 200 x 810 points, 45% fewer pivots than LEMON's
            // sqrt(n m) for a little more pricing per pivot.
            block: (4.0 * ((n * m) as f64).sqrt()).ceil() as usize,
            cursor: 0,
            tolerance: 1e-12 * scale.max(1.0),
        };
        s.initial_basis(supply, demand, order);
        s.rebuild(0);
        s
    }

    /// A first basis close to the optimum: the greedy "least cost" plan over each
    /// point's nearest candidates (every allocation exhausts a point, so its cells
    /// form a forest), the remainder by the north-west corner along the principal
    /// direction, then zero-flow cells joining the forest into a spanning tree.
    fn initial_basis(&mut self, supply: i64, demand: i64, order: &(Vec<usize>, Vec<usize>)) {
        let (n, m) = (self.n, self.m);
        let mut left_supply = vec![supply; n];
        let mut left_demand = vec![demand; m];
        let mut components = UnionFind::new(n + m);
        let mut cells = 0usize;
        // Candidates: each first-set point's nearest second-set points.
        let k = CANDIDATES.min(m);
        let mut candidates: Vec<(f64, usize)> = Vec::with_capacity(n * k);
        let mut row: Vec<(f64, usize)> = Vec::with_capacity(m);
        for i in 0..n {
            row.clear();
            row.extend((0..m).map(|j| (self.cost[i * m + j], j)));
            if k < m {
                row.select_nth_unstable_by(k, |a, b| a.0.total_cmp(&b.0));
            }
            candidates.extend(row[..k].iter().map(|&(c, j)| (c, i * m + j)));
        }
        candidates.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        for &(_, cell) in &candidates {
            let (i, j) = (cell / m, cell % m);
            let amount = left_supply[i].min(left_demand[j]);
            if amount > 0 {
                self.add_cell(i, j, amount);
                components.union(i, n + j);
                left_supply[i] -= amount;
                left_demand[j] -= amount;
                cells += 1;
            }
        }
        // What is left goes by the north-west corner over the points with mass
        // left. Every allocation here too exhausts a point, so no cycle closes.
        let rows: Vec<usize> = order
            .0
            .iter()
            .copied()
            .filter(|&i| left_supply[i] > 0)
            .collect();
        let cols: Vec<usize> = order
            .1
            .iter()
            .copied()
            .filter(|&j| left_demand[j] > 0)
            .collect();
        let (mut r, mut c) = (0, 0);
        while r < rows.len() && c < cols.len() {
            let (i, j) = (rows[r], cols[c]);
            let amount = left_supply[i].min(left_demand[j]);
            self.add_cell(i, j, amount);
            components.union(i, n + j);
            cells += 1;
            left_supply[i] -= amount;
            left_demand[j] -= amount;
            if left_supply[i] == 0 {
                r += 1;
            }
            if left_demand[j] == 0 {
                c += 1;
            }
        }
        debug_assert!(left_supply.iter().all(|&v| v == 0) && left_demand.iter().all(|&v| v == 0));
        // Join the forest's trees with zero-flow cells: a spanning tree basis.
        for i in 0..n {
            for j in 0..m {
                if cells == n + m - 1 {
                    break;
                }
                if components.find(i) != components.find(n + j) {
                    self.add_cell(i, j, 0);
                    components.union(i, n + j);
                    cells += 1;
                }
            }
        }
        self.rebuild(0);
    }

    fn add_cell(&mut self, i: usize, j: usize, amount: i64) {
        let cell = i * self.m + j;
        self.flow[cell] = amount;
        self.adjacent[i].push((self.n + j, cell));
        self.adjacent[self.n + j].push((i, cell));
    }

    fn remove_cell(&mut self, cell: usize) {
        let (i, j) = (cell / self.m, cell % self.m);
        self.flow[cell] = 0;
        for node in [i, self.n + j] {
            let list = &mut self.adjacent[node];
            let at = list
                .iter()
                .position(|&(_, c)| c == cell)
                .expect("basic cell");
            list.swap_remove(at);
        }
    }

    fn cell_cost(&self, cell: usize) -> f64 {
        self.cost[cell]
    }

    /// Parents, depths and potentials of the subtree hanging from `root`, from
    /// `root`'s own (already set) values.
    fn rebuild(&mut self, root: usize) {
        let mut stack = vec![root];
        while let Some(node) = stack.pop() {
            for k in 0..self.adjacent[node].len() {
                let (next, cell) = self.adjacent[node][k];
                if next == self.parent[node] && cell == self.parent_cell[node] {
                    continue;
                }
                self.parent[next] = node;
                self.parent_cell[next] = cell;
                self.depth[next] = self.depth[node] + 1;
                self.potential[next] = self.cell_cost(cell) - self.potential[node];
                stack.push(next);
            }
        }
    }

    /// The cell with the most negative reduced cost in the next block(s), if any.
    /// Blocks run along rows (the cursor is a cell index), so each row's
    /// potential is read once and the inner loop is a plain slice scan.
    fn entering(&mut self) -> Option<usize> {
        let (n, m) = (self.n, self.m);
        let cells = n * m;
        let mut best = (NONE, -self.tolerance);
        let mut scanned = 0;
        let sink_potential = &self.potential[n..];
        while scanned < cells {
            let end = (self.cursor + self.block).min(cells);
            let mut cell = self.cursor;
            while cell < end {
                let i = cell / m;
                let row_end = end.min((i + 1) * m);
                let (ui, j0) = (self.potential[i], cell - i * m);
                let costs = &self.cost[cell..row_end];
                let sinks = &sink_potential[j0..j0 + costs.len()];
                for (k, (&c, &v)) in costs.iter().zip(sinks).enumerate() {
                    let reduced = c - ui - v;
                    if reduced < best.1 {
                        best = (cell + k, reduced);
                    }
                }
                cell = row_end;
            }
            scanned += end - self.cursor;
            self.cursor = if end == cells { 0 } else { end };
            if best.0 != NONE {
                return Some(best.0);
            }
        }
        None
    }

    fn solve(&mut self) {
        while let Some(cell) = self.entering() {
            self.pivot(cell);
        }
    }

    fn pivot(&mut self, entering: usize) {
        let (i, j) = (entering / self.m, self.n + entering % self.m);
        // The cycle: entering (+), then the tree path from j up to the apex and
        // down to i. Walking up from j, a sink's parent cell is traversed sink ->
        // source (-), a source's source -> sink (+); from i's side the opposite.
        let mut minus: Vec<(usize, usize)> = Vec::new(); // (cell, the child node below it)
        let mut plus: Vec<usize> = Vec::new();
        let (mut u, mut v) = (j, i);
        let mut from_j: Vec<(usize, bool)> = Vec::new();
        let mut from_i: Vec<(usize, bool)> = Vec::new();
        while u != v {
            if self.depth[u] >= self.depth[v] {
                from_j.push((u, u >= self.n));
                u = self.parent[u];
            } else {
                from_i.push((v, v < self.n));
                v = self.parent[v];
            }
        }
        for &(node, is_minus) in from_j.iter().chain(from_i.iter()) {
            let cell = self.parent_cell[node];
            if is_minus {
                minus.push((cell, node));
            } else {
                plus.push(cell);
            }
        }
        // The leaving cell: the first blocking one met going round from j.
        let (mut leaving, mut theta) = ((NONE, NONE), i64::MAX);
        for &(cell, node) in &minus {
            let f = self.flow[cell];
            if f < theta {
                theta = f;
                leaving = (cell, node);
            }
        }
        for &(cell, _) in &minus {
            self.flow[cell] -= theta;
        }
        for cell in plus {
            self.flow[cell] += theta;
        }
        // Swap the cells in the tree: cutting `leaving` detaches the subtree of
        // its child; the entering cell hangs it back from whichever of i, j it holds.
        let (leaving_cell, cut) = leaving;
        self.remove_cell(leaving_cell);
        let in_cut = |s: &Self, mut node: usize| -> bool {
            while node != NONE {
                if node == cut {
                    return true;
                }
                node = s.parent[node];
            }
            false
        };
        let (inner, outer) = if in_cut(self, i) { (i, j) } else { (j, i) };
        self.add_cell(i, j - self.n, theta);
        self.parent[inner] = outer;
        self.parent_cell[inner] = entering;
        self.depth[inner] = self.depth[outer] + 1;
        self.potential[inner] = self.cell_cost(entering) - self.potential[outer];
        self.rebuild(inner);
    }

    fn total_cost(&self) -> f64 {
        self.flow
            .iter()
            .zip(self.cost)
            .filter(|(&f, _)| f != 0)
            .map(|(&f, &c)| f as f64 * c)
            .sum()
    }
}
