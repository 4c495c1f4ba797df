//! A dense QP solver for the MPC's small, strictly convex problems: the dual active-set method of
//! Goldfarb and Idnani (1983), "A numerically stable dual method for solving strictly convex
//! quadratic programs", warm-started from the previous solve's active set.
//!
//! ```text
//!   min 1/2 v'Gv + c'v   s.t.   A v <= b,       G = L L' > 0 (factor set up once)
//! ```
//!
//! Why this method: the problem of eq. 11-14 has 17 variables and 34 rows, G changes only with
//! the first interval of the sampling grid (a handful of variants, each factorised once) and the
//! active set changes little from one 5 ms tick to the next. The dual method starts from the
//! unconstrained minimum (no phase one: a feasible point is never needed), adds one violated
//! constraint at a time and keeps the multipliers non-negative, so every iterate is the optimum
//! of the constraints added so far; it stops at the optimum, or proves the problem infeasible
//! when a violated constraint can be satisfied by no step. All of it works on
//! `J = L^-T Q` and the triangular `R` of `J' N = [R; 0]` (N the active normals), updated by
//! Givens rotations: O(n^2) per change of the active set, no factorisation on the tick.
//!
//! Warm start: the previous active set is re-factorised first (skipping rows that have become
//! dependent), the optimum on that manifold is computed in closed form, rows with negative
//! multipliers are dropped until all are non-negative, and the dual method goes on from there.
//! That point is a valid start of the method (optimal on its active manifold, dual feasible), so
//! the warm start changes the iteration count, never the optimum.
//!
//! Everything is preallocated by [`ActiveSetQp::new`]; a solve allocates nothing.

use nalgebra::DMatrix;

/// Why a solve stopped, as Clarabel reports a status rather than an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum QpStatus {
    /// Optimal: primal feasible within the tolerance, multipliers non-negative.
    Solved,
    /// A violated row that no step can satisfy given the active rows: the constraints admit no
    /// point.
    Infeasible,
    /// The iteration bound was reached first.
    MaxIterations,
    /// The caller's time budget ran out first.
    TimeLimit,
    /// Not solved yet, or the data were not finite.
    Unsolved,
}

impl QpStatus {
    /// A number for messages: 0 solved, 1 infeasible, 2 iteration bound, 3 time bound,
    /// 4 unsolved.
    pub fn code(self) -> u8 {
        match self {
            QpStatus::Solved => 0,
            QpStatus::Infeasible => 1,
            QpStatus::MaxIterations => 2,
            QpStatus::TimeLimit => 3,
            QpStatus::Unsolved => 4,
        }
    }
}

/// Why a factor could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpSetupError {
    /// G is not square, not finite or not positive definite.
    #[error("the QP's Hessian is not positive definite")]
    NotPositiveDefinite,
}

/// `L^-T` for one Hessian `G = L L'`, column-major: what [`ActiveSetQp::solve`] starts from.
#[derive(Debug, Clone, PartialEq)]
pub struct QpFactor {
    n: usize,
    j0: Vec<f64>,
}

impl QpFactor {
    /// Factorises `g` (symmetric positive definite).
    pub fn new(g: &DMatrix<f64>) -> Result<Self, QpSetupError> {
        let n = g.nrows();
        if g.ncols() != n || n == 0 || !g.iter().all(|v| v.is_finite()) {
            return Err(QpSetupError::NotPositiveDefinite);
        }
        let l = g
            .clone()
            .cholesky()
            .ok_or(QpSetupError::NotPositiveDefinite)?
            .unpack();
        let linv = l
            .solve_lower_triangular(&DMatrix::identity(n, n))
            .ok_or(QpSetupError::NotPositiveDefinite)?;
        // J0 = L^-T; column c of J0 is row c of L^-1.
        let mut j0 = vec![0.0; n * n];
        for c in 0..n {
            for r in 0..n {
                j0[c * n + r] = linv[(c, r)];
            }
        }
        if !j0.iter().all(|v| v.is_finite()) {
            return Err(QpSetupError::NotPositiveDefinite);
        }
        Ok(Self { n, j0 })
    }
}

/// A budget the caller grants each solve: checked once per iteration. The solver has no clock of
/// its own; a process passes one that reads the wall clock, a lockstep run or a replay none.
pub trait SolveBudget {
    /// A solve starts: a time budget starts counting here.
    fn begin(&mut self) {}
    /// Whether the solve must stop now.
    fn exhausted(&mut self) -> bool;
}

/// No budget: only the iteration bound applies.
#[derive(Debug, Clone, Copy, Default)]
pub struct Unlimited;

impl SolveBudget for Unlimited {
    fn exhausted(&mut self) -> bool {
        false
    }
}

/// A row counts as violated below `-FEAS_TOL` of slack, as `b - a'v` in the problem's units.
const FEAS_TOL: f64 = 1e-11;
/// A new row's normal is taken as dependent on the active ones when what is left of it after
/// projecting them out is this small relative to its size (in the metric of G^-1).
const DEP_TOL: f64 = 1e-10;

/// The solver's workspace for `n` variables and `rows` inequality rows.
#[derive(Debug, Clone)]
pub struct ActiveSetQp {
    n: usize,
    rows: usize,
    max_iter: u32,
    /// J, column-major n x n.
    j: Vec<f64>,
    /// R, column-major n x n, upper triangular in its first `q` columns.
    r: Vec<f64>,
    /// Active rows, in the order of R's columns.
    active: Vec<usize>,
    is_active: Vec<bool>,
    /// Multipliers of the active rows (one more slot for the row being added).
    u: Vec<f64>,
    x: Vec<f64>,
    d: Vec<f64>,
    z: Vec<f64>,
    rv: Vec<f64>,
    /// The row being added: its nonzeros (column, value of n_p = -a_p).
    np_col: Vec<usize>,
    np_val: Vec<f64>,
    /// A's rows as sparse lists (the MPC's rows have 1 + m nonzeros of 17), built per solve.
    nz_ptr: Vec<usize>,
    nz_col: Vec<usize>,
    nz_val: Vec<f64>,
    tmp: Vec<f64>,
    warm: Vec<usize>,
    lambda: Vec<f64>,
    iterations: u32,
}

impl ActiveSetQp {
    /// A workspace for `n` variables and `rows` rows, stopping after `max_iter` changes of the
    /// active set.
    pub fn new(n: usize, rows: usize, max_iter: u32) -> Self {
        Self {
            n,
            rows,
            max_iter,
            j: vec![0.0; n * n],
            r: vec![0.0; n * n],
            active: Vec::with_capacity(n),
            is_active: vec![false; rows],
            u: vec![0.0; n + 1],
            x: vec![0.0; n],
            d: vec![0.0; n],
            z: vec![0.0; n],
            rv: vec![0.0; n],
            np_col: Vec::with_capacity(n),
            np_val: Vec::with_capacity(n),
            nz_ptr: vec![0; rows + 1],
            nz_col: Vec::with_capacity(rows * n),
            nz_val: Vec::with_capacity(rows * n),
            tmp: vec![0.0; n],
            warm: Vec::with_capacity(n),
            lambda: vec![0.0; rows],
            iterations: 0,
        }
    }

    /// The primal solution of the last solve.
    pub fn solution(&self) -> &[f64] {
        &self.x
    }

    /// Multipliers of every row for the last solve (0 for the inactive ones).
    pub fn multipliers(&self) -> &[f64] {
        &self.lambda
    }

    /// Changes of the active set in the last solve (each add or drop counts one).
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// Forgets the warm start: the next solve starts from the unconstrained minimum.
    pub fn reset_warm_start(&mut self) {
        self.warm.clear();
    }

    /// Solves `min 1/2 v'Gv + c'v s.t. A v <= b` with `G = G0 + sigma g g'`, `G0` given by
    /// `factor` and the optional rank-one term `(sigma, g)`, `sigma >= 0`; `a` is row-major,
    /// `rows x n`. Starts from the previous solve's active set unless
    /// [`ActiveSetQp::reset_warm_start`] was called or that solve failed.
    pub fn solve(
        &mut self,
        factor: &QpFactor,
        rank_one: Option<(f64, &[f64])>,
        c: &[f64],
        a: &[f64],
        b: &[f64],
        budget: &mut dyn SolveBudget,
    ) -> QpStatus {
        let n = self.n;
        self.iterations = 0;
        self.lambda.iter_mut().for_each(|v| *v = 0.0);
        if factor.n != n
            || c.len() != n
            || a.len() != self.rows * n
            || b.len() != self.rows
            || !c.iter().chain(a).chain(b).all(|v| v.is_finite())
            || rank_one.is_some_and(|(sigma, g)| {
                g.len() != n
                    || !(sigma >= 0.0 && sigma.is_finite())
                    || !g.iter().all(|v| v.is_finite())
            })
        {
            self.warm.clear();
            return QpStatus::Unsolved;
        }
        budget.begin();
        self.j.copy_from_slice(&factor.j0);
        if let Some((sigma, g)) = rank_one {
            self.rank_one_update(sigma, g);
        }
        self.active.clear();
        self.is_active.iter_mut().for_each(|v| *v = false);
        let status = self.run(c, a, b, budget);
        self.warm.clear();
        if status == QpStatus::Solved {
            self.warm.extend_from_slice(&self.active);
            for (k, &i) in self.active.iter().enumerate() {
                self.lambda[i] = self.u[k];
            }
        }
        status
    }

    fn run(&mut self, c: &[f64], a: &[f64], b: &[f64], budget: &mut dyn SolveBudget) -> QpStatus {
        let n = self.n;
        self.nz_col.clear();
        self.nz_val.clear();
        for i in 0..self.rows {
            self.nz_ptr[i] = self.nz_col.len();
            for (k, &v) in a[i * n..(i + 1) * n].iter().enumerate() {
                if v != 0.0 {
                    self.nz_col.push(k);
                    self.nz_val.push(v);
                }
            }
        }
        self.nz_ptr[self.rows] = self.nz_col.len();
        // Hot start on the previous active set.
        let warm = std::mem::take(&mut self.warm);
        for &i in &warm {
            if i < self.rows && !self.is_active[i] {
                self.load_normal(i);
                self.compute_d();
                if self.try_add(i) {
                    self.is_active[i] = true;
                }
            }
        }
        self.warm = warm;
        loop {
            self.manifold_optimum(c, b);
            let q = self.active.len();
            let worst = (0..q)
                .filter(|&k| self.u[k] < 0.0)
                .min_by(|&k1, &k2| self.u[k1].total_cmp(&self.u[k2]));
            match worst {
                Some(k) => {
                    self.is_active[self.active[k]] = false;
                    self.drop_at(k);
                }
                None => break,
            }
        }

        loop {
            if self.iterations >= self.max_iter {
                return QpStatus::MaxIterations;
            }
            if budget.exhausted() {
                return QpStatus::TimeLimit;
            }
            // Step 1: the most violated inactive row.
            let mut p = usize::MAX;
            let mut sp = -FEAS_TOL;
            for i in 0..self.rows {
                if self.is_active[i] {
                    continue;
                }
                let s = b[i] - self.row_dot(i);
                if s < sp {
                    sp = s;
                    p = i;
                }
            }
            if p == usize::MAX {
                return QpStatus::Solved;
            }
            self.load_normal(p);
            let q0 = self.active.len();
            self.u[q0] = 0.0;
            // Step 2: move towards satisfying row p, dropping active rows whose multipliers
            // would turn negative, until p is satisfied and added.
            loop {
                if self.iterations >= self.max_iter {
                    return QpStatus::MaxIterations;
                }
                let q = self.active.len();
                self.compute_d();
                // z = J2 d2: the primal direction; r = R^-1 d1: how the active multipliers change.
                let dnorm = norm(&self.d);
                let d2norm = norm(&self.d[q..]);
                let dependent = d2norm <= DEP_TOL * dnorm;
                if !dependent {
                    self.z.iter_mut().for_each(|v| *v = 0.0);
                    for col in q..n {
                        let dc = self.d[col];
                        let jc = &self.j[col * n..(col + 1) * n];
                        for (zr, jr) in self.z.iter_mut().zip(jc) {
                            *zr += jr * dc;
                        }
                    }
                }
                self.back_substitute(q);
                // Partial step: the first active multiplier to reach zero.
                let mut t1 = f64::INFINITY;
                let mut l = usize::MAX;
                for k in 0..q {
                    if self.rv[k] > 0.0 {
                        let t = self.u[k] / self.rv[k];
                        if t < t1 {
                            t1 = t;
                            l = k;
                        }
                    }
                }
                // Full step: onto row p.
                let t2 = if dependent {
                    f64::INFINITY
                } else {
                    let s = b[p] - self.row_dot(p);
                    // z'n_p = |d2|^2 > 0.
                    (-s / (d2norm * d2norm)).max(0.0)
                };
                let t = t1.min(t2);
                if !t.is_finite() {
                    return QpStatus::Infeasible;
                }
                for k in 0..q {
                    self.u[k] -= t * self.rv[k];
                }
                self.u[q] += t;
                if !dependent {
                    for (xr, zr) in self.x.iter_mut().zip(&self.z) {
                        *xr += t * zr;
                    }
                }
                self.iterations += 1;
                if t2 <= t1 {
                    // d is still J'n_p for the current J.
                    if !self.try_add(p) {
                        return QpStatus::Infeasible;
                    }
                    self.is_active[p] = true;
                    break;
                }
                let dropped = self.active[l];
                self.is_active[dropped] = false;
                self.drop_at(l);
            }
        }
    }

    /// J <- J M with M M' = I - c y y', y = J'g, c = sigma / (1 + sigma |y|^2): then
    /// J J' = (G + sigma g g')^-1 (Sherman-Morrison). M = I - rho y y' with
    /// 2 rho - rho^2 |y|^2 = c. J stops being triangular, which the method does not need.
    fn rank_one_update(&mut self, sigma: f64, g: &[f64]) {
        let n = self.n;
        for col in 0..n {
            self.tmp[col] = dot(&self.j[col * n..(col + 1) * n], g);
        }
        let yy = dot(&self.tmp, &self.tmp);
        if sigma == 0.0 || yy == 0.0 {
            return;
        }
        let c = sigma / (1.0 + sigma * yy);
        let rho = c / (1.0 + (1.0 - c * yy).max(0.0).sqrt());
        // J y, then J -= rho (J y) y'.
        self.z.iter_mut().for_each(|v| *v = 0.0);
        for col in 0..n {
            let w = self.tmp[col];
            for (zr, jr) in self.z.iter_mut().zip(&self.j[col * n..(col + 1) * n]) {
                *zr += jr * w;
            }
        }
        for col in 0..n {
            let w = rho * self.tmp[col];
            for (jr, zr) in self.j[col * n..(col + 1) * n].iter_mut().zip(&self.z) {
                *jr -= w * zr;
            }
        }
    }

    /// a_i'x over the row's nonzeros.
    fn row_dot(&self, i: usize) -> f64 {
        let (r0, r1) = (self.nz_ptr[i], self.nz_ptr[i + 1]);
        self.nz_col[r0..r1]
            .iter()
            .zip(&self.nz_val[r0..r1])
            .map(|(&k, v)| v * self.x[k])
            .sum()
    }

    /// n_p = -a_p (the dual method's rows are `n'v >= -b`), as its nonzeros.
    fn load_normal(&mut self, p: usize) {
        let (r0, r1) = (self.nz_ptr[p], self.nz_ptr[p + 1]);
        self.np_col.clear();
        self.np_val.clear();
        self.np_col.extend_from_slice(&self.nz_col[r0..r1]);
        self.np_val.extend(self.nz_val[r0..r1].iter().map(|v| -v));
    }

    /// d = J' n_p.
    fn compute_d(&mut self) {
        let n = self.n;
        for col in 0..n {
            let jc = &self.j[col * n..(col + 1) * n];
            self.d[col] = self
                .np_col
                .iter()
                .zip(&self.np_val)
                .map(|(&k, v)| jc[k] * v)
                .sum();
        }
    }

    /// rv = R^-1 d[..q] (upper triangular back substitution).
    fn back_substitute(&mut self, q: usize) {
        let n = self.n;
        for k in (0..q).rev() {
            let mut s = self.d[k];
            for c in k + 1..q {
                s -= self.r[c * n + k] * self.rv[c];
            }
            self.rv[k] = s / self.r[k * n + k];
        }
    }

    /// Adds row `i` whose d = J'n_i is in `self.d`: rotates d[q..] into d[q] (and J with it) and
    /// appends the column to R. Refuses a normal that depends on the active ones.
    fn try_add(&mut self, i: usize) -> bool {
        let n = self.n;
        let q = self.active.len();
        if q >= n {
            return false;
        }
        let dnorm = norm(&self.d);
        if dnorm == 0.0 || norm(&self.d[q..]) <= DEP_TOL * dnorm {
            return false;
        }
        for k in (q + 1..n).rev() {
            let (aa, bb) = (self.d[k - 1], self.d[k]);
            if bb == 0.0 {
                continue;
            }
            let h = aa.hypot(bb);
            let (cs, sn) = (aa / h, bb / h);
            self.d[k - 1] = h;
            self.d[k] = 0.0;
            rotate_columns(&mut self.j, n, k - 1, k, cs, sn);
        }
        for k in 0..=q {
            self.r[q * n + k] = self.d[k];
        }
        for k in q + 1..n {
            self.r[q * n + k] = 0.0;
        }
        self.active.push(i);
        true
    }

    /// Removes the active row at position `k` (its multiplier with it): shifts R's columns and
    /// restores R's triangle by Givens rotations of its rows, applied to J's columns as well.
    fn drop_at(&mut self, k: usize) {
        let n = self.n;
        let q = self.active.len();
        for c in k..q - 1 {
            for r in 0..n {
                self.r[c * n + r] = self.r[(c + 1) * n + r];
            }
            self.u[c] = self.u[c + 1];
            self.active[c] = self.active[c + 1];
        }
        // The multiplier of the row being added moves down with the others.
        self.u[q - 1] = self.u[q];
        self.active.truncate(q - 1);
        let q = q - 1;
        for c in k..q {
            let (aa, bb) = (self.r[c * n + c], self.r[c * n + c + 1]);
            if bb == 0.0 {
                continue;
            }
            let h = aa.hypot(bb);
            let (cs, sn) = (aa / h, bb / h);
            for cc in c..q {
                let (x, y) = (self.r[cc * n + c], self.r[cc * n + c + 1]);
                self.r[cc * n + c] = cs * x + sn * y;
                self.r[cc * n + c + 1] = -sn * x + cs * y;
            }
            self.r[c * n + c + 1] = 0.0;
            rotate_columns(&mut self.j, n, c, c + 1, cs, sn);
        }
    }

    /// The optimum on the manifold of the active rows as equalities, and its multipliers:
    /// `x = -J2 J2'c + J1 R^-T d_A` and `u = R^-1 (R^-T d_A + J1'c)` with `d_A = -b_A`
    /// (from `J'N = [R; 0]`, `G^-1 = J J'`).
    fn manifold_optimum(&mut self, c: &[f64], b: &[f64]) {
        let n = self.n;
        let q = self.active.len();
        // tmp[..q] = R^-T d_A (forward substitution), tmp[q..] = -J2'c.
        for k in 0..q {
            let mut s = -b[self.active[k]];
            for i in 0..k {
                s -= self.r[k * n + i] * self.tmp[i];
            }
            self.tmp[k] = s / self.r[k * n + k];
        }
        for col in q..n {
            self.tmp[col] = -dot(&self.j[col * n..(col + 1) * n], c);
        }
        self.x.iter_mut().for_each(|v| *v = 0.0);
        for col in 0..n {
            let w = self.tmp[col];
            for (xr, jr) in self.x.iter_mut().zip(&self.j[col * n..(col + 1) * n]) {
                *xr += jr * w;
            }
        }
        // d[..q] = R^-T d_A + J1'c, then u = R^-1 d[..q].
        for k in 0..q {
            self.d[k] = self.tmp[k] + dot(&self.j[k * n..(k + 1) * n], c);
        }
        self.back_substitute(q);
        self.u[..q].copy_from_slice(&self.rv[..q]);
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// J <- J G' for the rotation G = [cs sn; -sn cs] acting on columns `c1` and `c2`.
fn rotate_columns(j: &mut [f64], n: usize, c1: usize, c2: usize, cs: f64, sn: f64) {
    for r in 0..n {
        let (x, y) = (j[c1 * n + r], j[c2 * n + r]);
        j[c1 * n + r] = cs * x + sn * y;
        j[c2 * n + r] = -sn * x + cs * y;
    }
}
