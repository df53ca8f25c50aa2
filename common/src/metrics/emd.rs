//! The exact earth mover's distance (W1) between two point sets with uniform
//! weights and Euclidean ground cost, by the network simplex on the bipartite
//! transportation problem.
//!
//! Masses are scaled to integers (each of the n first points supplies m/g units,
//! each of the m second points demands n/g, g = gcd(n, m)) and perturbed as Orden
//! does (one more unit in n + 1 per first point), so flows are exact, no basis is
//! degenerate and every pivot lowers the cost; the only rounding is in the costs.
//! The basis is a spanning tree of the n + m points; each pivot brings in the cell
//! with the most negative reduced cost in a block of cells (block search, as
//! LEMON and POT do) and sends flow around the cycle it closes, then re-hangs the
//! cut subtree, shifting its potentials rather than re-deriving them from costs.
//! The first basis is a greedy least-cost plan over each point's nearest
//! candidates, completed by the north-west corner rule along the principal
//! direction (on 200 x 810 points it saves about 10% of the pivots that a
//! north-west corner start needs).

use super::{steps, MetricError};

/// W1 between the rows of `a` (n x dim) and `b` (m x dim), uniform weights.
pub fn emd(a: &[f64], b: &[f64], dim: usize) -> Result<f64, MetricError> {
    let (n, m) = (steps("first", a, dim)?, steps("second", b, dim)?);
    let cost = cost_matrix(a, b, dim, n, m);
    let g = gcd(n, m);
    let (supply, demand) = ((m / g) as i64, (n / g) as i64);
    let order = initial_order(a, b, dim, n, m);
    // Orden's perturbation: every first point supplies one unit more in n + 1,
    // one second point demands the n extra. No basis is then degenerate, so every
    // pivot lowers the cost (no cycling), and an optimal basis of the perturbed
    // problem is optimal for the uniform one.
    let scale = n as i64 + 1;
    let supplies = vec![scale * supply + 1; n];
    let mut demands = vec![scale * demand; m];
    demands[order.1[m - 1]] += n as i64;
    let mut simplex = Simplex::new(n, m, &cost, &supplies, &demands, &order);
    simplex.solve();
    Ok(simplex.basis_cost(supply, demand) / (n as f64 * supply as f64))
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
            *c = squared_distance(x, &b[j * dim..(j + 1) * dim]).sqrt();
        }
    }
    cost
}

/// Four partial sums side by side, so the compiler can use vector lanes (a
/// single running sum would have to add in order).
fn squared_distance(x: &[f64], y: &[f64]) -> f64 {
    let mut lanes = [0.0f64; 4];
    let (xs, ys) = (x.chunks_exact(4), y.chunks_exact(4));
    let tail: f64 = xs
        .remainder()
        .iter()
        .zip(ys.remainder())
        .map(|(p, q)| (p - q) * (p - q))
        .sum();
    for (p, q) in xs.zip(ys) {
        for l in 0..4 {
            let d = p[l] - q[l];
            lanes[l] += d * d;
        }
    }
    (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + tail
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

const NIL: u32 = u32::MAX;

/// The basic cells at each node as doubly linked lists in flat arrays, so the
/// tree walks of every pivot stay in a few cache lines. Entry e (a basic cell)
/// has slot 2e at its source and 2e + 1 at its sink.
struct Incidence {
    /// Per node, its first slot.
    head: Vec<u32>,
    /// Per slot, the next and previous slot at the same node, and the node at
    /// the entry's other end.
    next: Vec<u32>,
    prev: Vec<u32>,
    other: Vec<u32>,
    /// Per entry, its cell.
    cell: Vec<u32>,
    free: Vec<u32>,
}

impl Incidence {
    fn new(nodes: usize) -> Self {
        Self {
            head: vec![NIL; nodes],
            next: Vec::with_capacity(2 * nodes),
            prev: Vec::with_capacity(2 * nodes),
            other: Vec::with_capacity(2 * nodes),
            cell: Vec::with_capacity(nodes),
            free: Vec::new(),
        }
    }

    /// Adds the cell between `source` and `sink` (node indices), returning its entry.
    fn insert(&mut self, source: usize, sink: usize, cell: usize) -> u32 {
        let entry = match self.free.pop() {
            Some(entry) => {
                self.cell[entry as usize] = cell as u32;
                entry
            }
            None => {
                self.cell.push(cell as u32);
                self.next.extend([NIL, NIL]);
                self.prev.extend([NIL, NIL]);
                self.other.extend([NIL, NIL]);
                (self.cell.len() - 1) as u32
            }
        };
        for (slot, (at, other)) in [(2 * entry, (source, sink)), (2 * entry + 1, (sink, source))] {
            let s = slot as usize;
            self.other[s] = other as u32;
            self.prev[s] = NIL;
            self.next[s] = self.head[at];
            if self.head[at] != NIL {
                self.prev[self.head[at] as usize] = slot;
            }
            self.head[at] = slot;
        }
        entry
    }

    fn remove(&mut self, entry: u32) {
        for slot in [2 * entry, 2 * entry + 1] {
            let s = slot as usize;
            let (prev, next) = (self.prev[s], self.next[s]);
            if next != NIL {
                self.prev[next as usize] = prev;
            }
            if prev != NIL {
                self.next[prev as usize] = next;
            } else {
                // The slot heads its node's list: the node is the other slot's `other`.
                let at = self.other[(slot ^ 1) as usize] as usize;
                self.head[at] = next;
            }
        }
        self.free.push(entry);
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
    /// The basic cells at each node.
    incidence: Incidence,
    parent: Vec<usize>,
    /// The basic cell to the parent, and its entry in `incidence`.
    parent_cell: Vec<usize>,
    parent_entry: Vec<u32>,
    depth: Vec<usize>,
    /// y_i + y_j = c_ij on every basic cell.
    potential: Vec<f64>,
    block: usize,
    cursor: usize,
    tolerance: f64,
    /// Scratch reused by every pivot: the cycle's two sides and a DFS stack.
    from_j: Vec<usize>,
    from_i: Vec<usize>,
    stack: Vec<usize>,
}

impl<'a> Simplex<'a> {
    fn new(
        n: usize,
        m: usize,
        cost: &'a [f64],
        supply: &[i64],
        demand: &[i64],
        order: &(Vec<usize>, Vec<usize>),
    ) -> Self {
        let nodes = n + m;
        let scale = cost.iter().fold(0.0f64, |acc, &c| acc.max(c));
        let mut s = Simplex {
            n,
            m,
            cost,
            flow: vec![0; n * m],
            incidence: Incidence::new(nodes),
            parent: vec![NONE; nodes],
            parent_cell: vec![NONE; nodes],
            parent_entry: vec![NIL; nodes],
            depth: vec![0; nodes],
            potential: vec![0.0; nodes],
            // 2 sqrt(n m) (LEMON: sqrt(n m)): on 200 x 810 points the fastest of
            // 1-8 sqrt(n m); larger blocks save pivots but price more per pivot.
            block: (2.0 * ((n * m) as f64).sqrt()).ceil() as usize,
            cursor: 0,
            tolerance: 1e-12 * scale.max(1.0),
            from_j: Vec::new(),
            from_i: Vec::new(),
            stack: Vec::new(),
        };
        s.initial_basis(supply, demand, order);
        s
    }

    /// A first basis close to the optimum: the greedy "least cost" plan over each
    /// point's nearest candidates (every allocation exhausts a point, so its cells
    /// form a forest), the remainder by the north-west corner along the principal
    /// direction, then zero-flow cells joining the forest into a spanning tree.
    fn initial_basis(&mut self, supply: &[i64], demand: &[i64], order: &(Vec<usize>, Vec<usize>)) {
        let (n, m) = (self.n, self.m);
        let mut left_supply = supply.to_vec();
        let mut left_demand = demand.to_vec();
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
        self.hang_from(0, None);
    }

    fn add_cell(&mut self, i: usize, j: usize, amount: i64) {
        let cell = i * self.m + j;
        self.flow[cell] = amount;
        self.incidence.insert(i, self.n + j, cell);
    }

    /// Parents and depths of the subtree hanging from `root` (whose own are
    /// set). Without a `shift` the potentials are derived from the costs; with
    /// one, the subtree's potentials move by `shift` (sources) and -`shift`
    /// (sinks), which keeps y_i + y_j = c_ij on its cells without reading the
    /// cost matrix.
    fn hang_from(&mut self, root: usize, shift: Option<f64>) {
        let n = self.n;
        let mut stack = std::mem::take(&mut self.stack);
        stack.clear();
        stack.push(root);
        while let Some(node) = stack.pop() {
            let (up, depth) = (self.parent_entry[node], self.depth[node] + 1);
            let mut slot = self.incidence.head[node];
            while slot != NIL {
                let (next, entry) = (self.incidence.other[slot as usize] as usize, slot >> 1);
                slot = self.incidence.next[slot as usize];
                if entry == up {
                    continue;
                }
                let cell = self.incidence.cell[entry as usize] as usize;
                self.parent[next] = node;
                self.parent_cell[next] = cell;
                self.parent_entry[next] = entry;
                self.depth[next] = depth;
                self.potential[next] = match shift {
                    None => self.cost[cell] - self.potential[node],
                    Some(shift) if next < n => self.potential[next] + shift,
                    Some(shift) => self.potential[next] - shift,
                };
                stack.push(next);
            }
        }
        self.stack = stack;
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
                let (k, reduced) = lowest_reduced(costs, sinks, ui);
                if reduced < best.1 {
                    best = (cell + k, reduced);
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
        let (mut from_j, mut from_i) = (
            std::mem::take(&mut self.from_j),
            std::mem::take(&mut self.from_i),
        );
        from_j.clear();
        from_i.clear();
        let (mut u, mut v) = (j, i);
        while u != v {
            if self.depth[u] >= self.depth[v] {
                from_j.push(u);
                u = self.parent[u];
            } else {
                from_i.push(v);
                v = self.parent[v];
            }
        }
        let n = self.n;
        let minus_j = |node: usize| node >= n;
        let minus_i = |node: usize| node < n;
        // The leaving cell: the first blocking one met going round from j (the
        // perturbed masses make it unique, and theta > 0).
        let (mut cut, mut cut_on_j_side, mut theta) = (NONE, true, i64::MAX);
        for &node in &from_j {
            let f = self.flow[self.parent_cell[node]];
            if minus_j(node) && f < theta {
                (cut, theta) = (node, f);
            }
        }
        for &node in &from_i {
            let f = self.flow[self.parent_cell[node]];
            if minus_i(node) && f < theta {
                (cut, cut_on_j_side, theta) = (node, false, f);
            }
        }
        for &node in &from_j {
            let cell = self.parent_cell[node];
            self.flow[cell] += if minus_j(node) { -theta } else { theta };
        }
        for &node in &from_i {
            let cell = self.parent_cell[node];
            self.flow[cell] += if minus_i(node) { -theta } else { theta };
        }
        self.from_j = from_j;
        self.from_i = from_i;
        // Swap the cells in the tree: cutting the leaving cell detaches the
        // subtree below `cut`, which holds j if `cut` is on j's side, else i; the
        // entering cell hangs it back from the other end.
        self.flow[self.parent_cell[cut]] = 0;
        self.incidence.remove(self.parent_entry[cut]);
        let (inner, outer) = if cut_on_j_side { (j, i) } else { (i, j) };
        self.flow[entering] = theta;
        let entry = self.incidence.insert(i, j, entering);
        let potential = self.cost[entering] - self.potential[outer];
        let shift = if inner < n {
            potential - self.potential[inner]
        } else {
            self.potential[inner] - potential
        };
        self.parent[inner] = outer;
        self.parent_cell[inner] = entering;
        self.parent_entry[inner] = entry;
        self.depth[inner] = self.depth[outer] + 1;
        self.potential[inner] = potential;
        self.hang_from(inner, Some(shift));
    }

    /// The cost of the final basis's flows for the unperturbed uniform masses
    /// (`supply` per source, `demand` per sink): each tree cell carries the net
    /// mass of the subtree below it.
    fn basis_cost(&self, supply: i64, demand: i64) -> f64 {
        let (n, m) = (self.n, self.m);
        let mut nodes: Vec<usize> = (0..n + m).collect();
        nodes.sort_unstable_by_key(|&x| std::cmp::Reverse(self.depth[x]));
        let mut net: Vec<i64> = (0..n + m)
            .map(|x| if x < n { supply } else { -demand })
            .collect();
        let mut total = 0.0;
        for &x in &nodes {
            let up = self.parent[x];
            if up == NONE {
                continue;
            }
            let flow = if x < n { net[x] } else { -net[x] };
            debug_assert!(flow >= 0, "an optimal basis carries no negative flow");
            total += flow as f64 * self.cost[self.parent_cell[x]];
            net[up] += net[x];
        }
        total
    }
}

/// The position and value of min_k (costs[k] - ui - sinks[k]), in four
/// independent lanes (branch-free selects the compiler can vectorise; one running
/// minimum would be a chain of dependent compares).
fn lowest_reduced(costs: &[f64], sinks: &[f64], ui: f64) -> (usize, f64) {
    let mut value = [f64::INFINITY; 4];
    let mut at = [0usize; 4];
    let (cs, vs) = (costs.chunks_exact(4), sinks.chunks_exact(4));
    let start = costs.len() - cs.remainder().len();
    let mut best = (NONE, f64::INFINITY);
    for (k, (&c, &v)) in cs.remainder().iter().zip(vs.remainder()).enumerate() {
        let r = c - ui - v;
        if r < best.1 {
            best = (start + k, r);
        }
    }
    for (chunk, (c, v)) in cs.zip(vs).enumerate() {
        for l in 0..4 {
            let r = c[l] - ui - v[l];
            let lower = r < value[l];
            value[l] = if lower { r } else { value[l] };
            at[l] = if lower { 4 * chunk + l } else { at[l] };
        }
    }
    for l in 0..4 {
        if value[l] < best.1 || (value[l] == best.1 && at[l] < best.0) {
            best = (at[l], value[l]);
        }
    }
    best
}
