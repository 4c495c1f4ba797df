//! The MPC of the paper, per horizontal axis: ZMP as decision variable with footstep variations
//! (eq. 9-14), tracking the desired ZMP of capture-point control (eq. 21-23), solved with Clarabel.
//!
//! Decision vector `v = [Z; dF]` with `Z` the ZMP at the `N` future samples and `dF` the variations
//! of the `m` adjustable footholds. The QP (eq. 11)
//!
//! ```text
//!   min 1/2 v' [H 0; 0 mu I] v + [f; 0]' v
//!   H  = gamma Pzu^-T Pzu^-1 + alpha Pzu^-T Pvu' Pvu Pzu^-1 + beta I            (eq. 10)
//!   f  = Pc x_k - beta Z_des                                                    (eq. 23)
//!   Pc = alpha Pzu^-T Pvu' (Pvs - Pvu Pzu^-1 Pzs) - gamma Pzu^-T Pzu^-1 Pzs      (eq. 10)
//! ```
//!
//! plus, not in the paper, `kappa/2 (xi_N - xi*)^2` on the capture point at the last sample (weight
//! `mpc.terminal_cp_weight`, 0 for eq. 9 as written), subject to the ZMP staying within +-l/2 of the (shifted) reference, `|Z - Zref - P dF| <= S`
//! (eq. 12-13), and the kinematic step limits `Lmin <= alpha (F1 + dF1 - F0) <= Lmax` (eq. 14), per
//! adjustable foothold against its predecessor. The CoM jerk is recovered from the optimal ZMP as
//! `U = Pzu^-1 (Z - Pzs x_k)` (eq. 8).
//!
//! The solver is set up once per problem structure (N, m); each tick only q, A's values and b
//! change (and P when the first interval of the sampling grid changes, see [`AxisMpc`]), written
//! into preallocated buffers and passed to Clarabel's in-place data update. The
//! objective is scaled by 1/beta (same minimiser) and Clarabel's equilibration is off, so the
//! updates need no rescaling and the tolerances refer to the problem as written.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus,
};
use nalgebra::{DMatrix, DVector, Vector3};

use crate::lipm::{CartTable, Prediction};
use crate::params::{MAX_ADJUSTABLE_STEPS, MpcParams, WalkingParams};

/// Why a solve produced no plan. The caller falls back to its last valid plan (see
/// [`crate::pattern`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// An input (state, reference, selection, bounds, grid variant) is NaN, infinite, of the wrong
    /// size or out of range; nothing was solved.
    #[error("invalid MPC input: {0}")]
    InvalidInput(&'static str),
    /// Clarabel stopped without a solution.
    #[error("QP not solved: {0:?}")]
    NotSolved(SolverStatus),
    /// Clarabel reported success but the solution is not finite.
    #[error("QP solution is not finite")]
    NonFiniteSolution,
    /// Clarabel refused the problem data (dimensions or structure).
    #[error("QP setup refused: {0}")]
    Setup(String),
}

/// Kinematic limit of one adjustable foothold `j` against its predecessor (eq. 14):
/// `lo <= sigma (d + dF_j - chained * dF_{j-1}) <= hi`, where `d` is the reference distance from
/// the predecessor's current position and `sigma` the swing side's sign (alpha of eq. 14).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepBound {
    /// Whether foothold j exists and is limited.
    pub active: bool,
    /// +1 / -1 (lateral: left / right swing foot), +1 sagittal.
    pub sigma: f64,
    /// Reference distance from the predecessor [m].
    pub d: f64,
    /// Whether the predecessor is adjustable foothold j-1 (its variation enters too).
    pub chained: bool,
    /// Lower limit [m].
    pub lo: f64,
    /// Upper limit [m].
    pub hi: f64,
}

impl StepBound {
    /// A bound that constrains nothing.
    pub const INACTIVE: StepBound = StepBound {
        active: false,
        sigma: 1.0,
        d: 0.0,
        chained: false,
        lo: 0.0,
        hi: 0.0,
    };
}

/// One tick's data for one axis, filled in place by the caller.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisInput {
    /// Grid variant (length of the first interval), from [`AxisMpc::grid_variant`].
    pub variant: usize,
    /// x_k = [x, xd, xdd].
    pub state: Vector3<f64>,
    /// Z_ref at the N samples: centre of the allowed ZMP region (eq. 12).
    pub zmp_ref: DVector<f64>,
    /// Z_des at the N samples (eq. 22).
    pub zmp_des: DVector<f64>,
    /// Selection P (N x m, eq. 13): weight of adjustable foothold j at sample i.
    pub selection: DMatrix<f64>,
    /// Target xi* of the terminal term: the reference capture point at the last sample [m].
    pub terminal_cp: f64,
    /// Step limits of the m adjustable footholds.
    pub steps: [StepBound; MAX_ADJUSTABLE_STEPS],
}

/// Result of one solve for one axis.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisSolution {
    /// Optimal ZMP at the N samples [m].
    pub zmp: DVector<f64>,
    /// CoM jerk over the N intervals [m/s^3] (eq. 8 inverted).
    pub jerk: DVector<f64>,
    /// Footstep variations dF [m].
    pub df: [f64; MAX_ADJUSTABLE_STEPS],
    /// Clarabel's status.
    pub status: SolverStatus,
    /// Interior-point iterations.
    pub iterations: u32,
}

/// A QP as dense data, for `--dump-qp` and for checking against other solvers:
/// `min 1/2 v'Hv + f'v  s.t.  A v <= b`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DenseQp {
    /// Hessian, row-major n x n.
    pub h: Vec<Vec<f64>>,
    /// Linear term.
    pub f: Vec<f64>,
    /// Inequality rows.
    pub a: Vec<Vec<f64>>,
    /// Bounds.
    pub b: Vec<f64>,
}

/// Prediction data for one length of the first interval.
struct Variant {
    first: f64,
    /// Upper triangle of the beta-scaled blkdiag(H, mu I), in the solver's pattern.
    p_nz: Vec<f64>,
    /// beta-scaled H of eq. 10 (dense, for dumps and checks).
    h_scaled: DMatrix<f64>,
    /// beta-scaled Pc of eq. 10.
    pc_scaled: DMatrix<f64>,
    /// beta-scaled kappa r of the terminal term: q gets -kappa r xi* / beta.
    terminal_scaled: DVector<f64>,
    pzs: DMatrix<f64>,
    pzu: DMatrix<f64>,
}

/// The MPC of one axis, set up once for its (N, m).
///
/// Sampling grid: the MPC runs every control period, but its N samples lie on a grid of Ts fixed
/// in time (multiples of Ts from t = 0), so the first interval is 1..Ts/dt control periods long and
/// the rest are Ts. The gait's support changes fall on that grid, so the ZMP region of eq. 12 is
/// enforced where it changes, and the ZMP the robot realises stays in it between samples; with a
/// grid that floated with the tick, a 0.1 s double support would fall between two samples and the
/// realised ZMP would leave the region. H and Pc (eq. 10) depend on the first interval only; all
/// Ts/dt variants are computed at setup and the tick picks one, so nothing is allocated per tick.
pub struct AxisMpc {
    n: usize,
    m: usize,
    half_region: f64,
    ts: f64,
    dt: f64,
    variants: Vec<Variant>,
    current: usize,
    mu_scaled: f64,
    beta: f64,
    solver: DefaultSolver<f64>,
    q: Vec<f64>,
    a_nz: Vec<f64>,
    b: Vec<f64>,
    sol: AxisSolution,
    scratch: DVector<f64>,
}

impl std::fmt::Debug for AxisMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AxisMpc")
            .field("n", &self.n)
            .field("m", &self.m)
            .field("variants", &self.variants.len())
            .finish_non_exhaustive()
    }
}

fn variant(params: &WalkingParams, first: f64, m: usize) -> Result<Variant, MpcError> {
    let c: &MpcParams = &params.mpc;
    let n = c.horizon_steps;
    let model = CartTable::new(
        c.sample_time_s,
        params.model.com_height_m,
        params.model.gravity_mps2,
    );
    let pred = Prediction::new(&model, n, first);
    let pzu_inv = pred
        .pzu
        .clone()
        .solve_lower_triangular(&DMatrix::identity(n, n))
        .ok_or_else(|| MpcError::Setup("Pzu is singular".into()))?;
    let vz = &pred.pvu * &pzu_inv; // Pvu Pzu^-1
    let mut h = c.gamma * pzu_inv.transpose() * &pzu_inv
        + c.alpha * vz.transpose() * &vz
        + c.beta * DMatrix::identity(n, n);
    let mut pc = c.alpha * vz.transpose() * (&pred.pvs - &vz * &pred.pzs)
        - c.gamma * pzu_inv.transpose() * &pzu_inv * &pred.pzs;
    // Terminal term kappa/2 (xi_N - xi*)^2 with xi_N = r'Z + s'x_k: the capture point at the end
    // of the horizon on the reference capture point of that instant.
    let omega = params.model.omega();
    let last = n - 1;
    let cp_u = pred.ppu.row(last) + pred.pvu.row(last) / omega; // xi_N from U
    let cp_x = pred.pps.row(last) + pred.pvs.row(last) / omega; // xi_N from x_k
    let r = (&cp_u * &pzu_inv).transpose();
    let sx = cp_x - &cp_u * &pzu_inv * &pred.pzs;
    let kappa = c.terminal_cp_weight;
    h += kappa * &r * r.transpose();
    pc += kappa * &r * sx;
    let s = 1.0 / c.beta;
    let h_scaled = h * s;
    let mut p_nz = Vec::with_capacity(n * (n + 1) / 2 + m);
    for col in 0..n {
        for row in 0..=col {
            p_nz.push(h_scaled[(row, col)]);
        }
    }
    p_nz.extend(std::iter::repeat_n(c.mu * s, m));
    Ok(Variant {
        first,
        p_nz,
        h_scaled,
        terminal_scaled: r * (kappa * s),
        pc_scaled: pc * s,
        pzs: pred.pzs,
        pzu: pred.pzu,
    })
}

impl AxisMpc {
    /// Sets up the QP structure for the parameters' N and m (m = 0 when footstep adjustment is
    /// off) and the Clarabel solver that is reused every tick.
    pub fn new(params: &WalkingParams) -> Result<Self, MpcError> {
        let c: &MpcParams = &params.mpc;
        let n = c.horizon_steps;
        let m = if c.footstep_adjustment {
            c.adjustable_steps
        } else {
            0
        };
        let dt = params.timing.control_period_s;
        let ts = c.sample_time_s;
        let count = (ts / dt).round().max(1.0) as usize;
        let variants = (1..=count)
            .map(|k| variant(params, (k as f64 * dt).min(ts), m))
            .collect::<Result<Vec<_>, _>>()?;
        let full = variants.len() - 1;

        // P: upper triangle of blkdiag(H, mu I), column by column.
        let nv = n + m;
        let mut colptr = Vec::with_capacity(nv + 1);
        let mut rowval = Vec::new();
        colptr.push(0);
        for col in 0..nv {
            if col < n {
                rowval.extend(0..=col);
            } else {
                rowval.push(col);
            }
            colptr.push(rowval.len());
        }
        let p_csc = CscMatrix::new(nv, nv, colptr, rowval, variants[full].p_nz.clone());

        // A with a fixed pattern: explicit zeros stay so that every tick has the same structure.
        let rows = 2 * n + 2 * m;
        let mut colptr = Vec::with_capacity(nv + 1);
        let mut rowval = Vec::new();
        colptr.push(0);
        for col in 0..nv {
            if col < n {
                rowval.extend([col, n + col]);
            } else {
                let j = col - n;
                rowval.extend(0..2 * n);
                rowval.extend([2 * n + 2 * j, 2 * n + 2 * j + 1]);
                if j + 1 < m {
                    rowval.extend([2 * n + 2 * (j + 1), 2 * n + 2 * (j + 1) + 1]);
                }
            }
            colptr.push(rowval.len());
        }
        let nnz = rowval.len();
        let mut a_nz = vec![0.0; nnz];
        // Z columns are +1 / -1; the dF columns are written per tick.
        for i in 0..n {
            a_nz[2 * i] = 1.0;
            a_nz[2 * i + 1] = -1.0;
        }
        let a_csc = CscMatrix::new(rows, nv, colptr, rowval, a_nz.clone());
        let q = vec![0.0; nv];
        let b = vec![1.0; rows];
        let settings: DefaultSettings<f64> = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .equilibrate_enable(false)
            .max_iter(100)
            .build()
            .map_err(|e| MpcError::Setup(e.to_string()))?;
        let cones = [NonnegativeConeT(rows)];
        let solver = DefaultSolver::new(&p_csc, &q, &a_csc, &b, &cones, settings)
            .map_err(|e| MpcError::Setup(e.to_string()))?;
        Ok(Self {
            n,
            m,
            half_region: 0.5 * c.zmp_region_length_m,
            ts,
            dt,
            variants,
            current: full,
            mu_scaled: c.mu / c.beta,
            beta: c.beta,
            solver,
            q,
            a_nz,
            b,
            sol: AxisSolution {
                zmp: DVector::zeros(n),
                jerk: DVector::zeros(n),
                df: [0.0; MAX_ADJUSTABLE_STEPS],
                status: SolverStatus::Unsolved,
                iterations: 0,
            },
            scratch: DVector::zeros(n),
        })
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.n
    }

    /// Number of adjustable footholds m of this structure.
    pub fn adjustable(&self) -> usize {
        self.m
    }

    /// The grid variant for a tick at `t` [s]: the first sample is the first multiple of Ts more
    /// than half a control period after `t`.
    pub fn grid_variant(&self, t: f64) -> usize {
        let next = ((t + 0.5 * self.dt) / self.ts).floor() + 1.0;
        let first = next * self.ts - t;
        let k = (first / self.dt).round() as usize;
        k.clamp(1, self.variants.len()) - 1
    }

    /// Length of the first interval of `variant` [s].
    pub fn first_interval(&self, variant: usize) -> f64 {
        self.variants[variant.min(self.variants.len() - 1)].first
    }

    /// An input of the right dimensions, zeroed, for a full first interval.
    pub fn blank_input(&self) -> AxisInput {
        AxisInput {
            variant: self.variants.len() - 1,
            state: Vector3::zeros(),
            zmp_ref: DVector::zeros(self.n),
            zmp_des: DVector::zeros(self.n),
            selection: DMatrix::zeros(self.n, self.m),
            terminal_cp: 0.0,
            steps: [StepBound::INACTIVE; MAX_ADJUSTABLE_STEPS],
        }
    }

    fn check(&self, input: &AxisInput) -> Result<(), MpcError> {
        if input.variant >= self.variants.len() {
            return Err(MpcError::InvalidInput("variant"));
        }
        if input.zmp_ref.len() != self.n
            || input.zmp_des.len() != self.n
            || input.selection.shape() != (self.n, self.m)
        {
            return Err(MpcError::InvalidInput("dimensions"));
        }
        if !input.state.iter().all(|v| v.is_finite()) {
            return Err(MpcError::InvalidInput("state"));
        }
        if !input.zmp_ref.iter().all(|v| v.is_finite()) {
            return Err(MpcError::InvalidInput("zmp_ref"));
        }
        if !input.zmp_des.iter().all(|v| v.is_finite()) {
            return Err(MpcError::InvalidInput("zmp_des"));
        }
        if !input.terminal_cp.is_finite() {
            return Err(MpcError::InvalidInput("terminal_cp"));
        }
        if !input.selection.iter().all(|v| v.is_finite()) {
            return Err(MpcError::InvalidInput("selection"));
        }
        let bounds_finite = input.steps[..self.m].iter().all(|s| {
            s.sigma.is_finite()
                && s.sigma != 0.0
                && s.d.is_finite()
                && s.lo.is_finite()
                && s.hi.is_finite()
        });
        if !bounds_finite {
            return Err(MpcError::InvalidInput("steps"));
        }
        Ok(())
    }

    /// Writes P (if the grid variant changed), q, A and b for `input` into the solver.
    fn load(&mut self, input: &AxisInput) -> Result<(), MpcError> {
        self.check(input)?;
        let (n, m) = (self.n, self.m);
        let v = &self.variants[input.variant];
        // q = (Pc x_k - beta Z_des - kappa r xi*) / beta  (eq. 23, scaled, with the terminal term)
        for i in 0..n {
            let pc_x: f64 = (0..3).map(|c| v.pc_scaled[(i, c)] * input.state[c]).sum();
            self.q[i] = pc_x - input.zmp_des[i] - v.terminal_scaled[i] * input.terminal_cp;
        }
        for j in 0..m {
            self.q[n + j] = 0.0;
        }
        // ZMP region rows (eq. 12): Z - P dF <= Zref + S and -Z + P dF <= -Zref + S.
        for i in 0..n {
            self.b[i] = input.zmp_ref[i] + self.half_region;
            self.b[n + i] = -input.zmp_ref[i] + self.half_region;
        }
        // dF columns start after the 2n entries of the Z columns.
        let mut k = 2 * n;
        for j in 0..m {
            for i in 0..n {
                self.a_nz[k + i] = -input.selection[(i, j)];
                self.a_nz[k + n + i] = input.selection[(i, j)];
            }
            k += 2 * n;
            let s = &input.steps[j];
            let coef = if s.active { s.sigma } else { 0.0 };
            self.a_nz[k] = coef;
            self.a_nz[k + 1] = -coef;
            k += 2;
            if j + 1 < m {
                let nx = &input.steps[j + 1];
                let c2 = if nx.active && nx.chained {
                    nx.sigma
                } else {
                    0.0
                };
                self.a_nz[k] = -c2;
                self.a_nz[k + 1] = c2;
                k += 2;
            }
            // sigma dF_j - ... <= hi - sigma d ; -sigma dF_j + ... <= -lo + sigma d
            let r = 2 * n + 2 * j;
            if s.active {
                self.b[r] = s.hi - s.sigma * s.d;
                self.b[r + 1] = -s.lo + s.sigma * s.d;
            } else {
                self.b[r] = 1.0;
                self.b[r + 1] = 1.0;
            }
        }
        debug_assert_eq!(k, self.a_nz.len());
        if input.variant != self.current {
            self.solver
                .update_P(&self.variants[input.variant].p_nz)
                .map_err(|e| MpcError::Setup(e.to_string()))?;
            self.current = input.variant;
        }
        self.solver
            .update_q(&self.q)
            .and_then(|_| self.solver.update_A(&self.a_nz))
            .and_then(|_| self.solver.update_b(&self.b))
            .map_err(|e| MpcError::Setup(e.to_string()))
    }

    /// Solves one tick. On success the solution satisfies the constraints exactly: Clarabel's
    /// answer (feasible to its tolerance) is projected onto the step limits, then the ZMP onto its
    /// region, which moves it by at most the solver tolerance.
    pub fn solve(&mut self, input: &AxisInput) -> Result<&AxisSolution, MpcError> {
        self.load(input)?;
        self.solver.solve();
        let (n, m) = (self.n, self.m);
        let status = self.solver.solution.status;
        self.sol.status = status;
        self.sol.iterations = self.solver.solution.iterations;
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            return Err(MpcError::NotSolved(status));
        }
        if !self.solver.solution.x.iter().all(|v| v.is_finite()) {
            return Err(MpcError::NonFiniteSolution);
        }
        // Project dF onto the step limits, in order (each depends on its predecessor only).
        let mut df = [0.0; MAX_ADJUSTABLE_STEPS];
        for j in 0..m {
            let s = &input.steps[j];
            let mut v = self.solver.solution.x[n + j];
            if s.active {
                let prev = if s.chained && j > 0 { df[j - 1] } else { 0.0 };
                // lo <= sigma (d + v - prev) <= hi
                let a = s.lo / s.sigma - s.d + prev;
                let b = s.hi / s.sigma - s.d + prev;
                v = v.clamp(a.min(b), a.max(b));
            }
            df[j] = v;
        }
        for i in 0..n {
            let shift: f64 = (0..m).map(|j| input.selection[(i, j)] * df[j]).sum();
            let c = input.zmp_ref[i] + shift;
            let x = self.solver.solution.x[i];
            self.sol.zmp[i] = x.clamp(c - self.half_region, c + self.half_region);
        }
        self.sol.df = df;
        self.recover_jerk(input)?;
        Ok(&self.sol)
    }

    /// The plan without optimisation: ZMP on the region centres, no footstep change (the
    /// fallback of [`crate::pattern`]).
    pub fn nominal(&mut self, input: &AxisInput) -> Result<&AxisSolution, MpcError> {
        self.check(input)?;
        self.sol.zmp.copy_from(&input.zmp_ref);
        self.sol.df = [0.0; MAX_ADJUSTABLE_STEPS];
        self.sol.status = SolverStatus::Unsolved;
        self.sol.iterations = 0;
        self.recover_jerk(input)?;
        Ok(&self.sol)
    }

    /// U = Pzu^-1 (Z - Pzs x_k)  (eq. 8), from `self.sol.zmp`.
    fn recover_jerk(&mut self, input: &AxisInput) -> Result<(), MpcError> {
        let v = &self.variants[input.variant];
        for i in 0..self.n {
            let zs: f64 = (0..3).map(|c| v.pzs[(i, c)] * input.state[c]).sum();
            self.scratch[i] = self.sol.zmp[i] - zs;
        }
        if !v.pzu.solve_lower_triangular_mut(&mut self.scratch)
            || !self.scratch.iter().all(|u| u.is_finite())
        {
            return Err(MpcError::NonFiniteSolution);
        }
        self.sol.jerk.copy_from(&self.scratch);
        Ok(())
    }

    /// The solution of the last successful [`AxisMpc::solve`] or [`AxisMpc::nominal`].
    pub fn last_solution(&self) -> &AxisSolution {
        &self.sol
    }

    /// Clarabel's raw primal solution and inequality multipliers of the last solve. The
    /// multipliers belong to the 1/beta-scaled objective: multiply them by beta for
    /// [`AxisMpc::dense_problem`].
    pub fn raw_solution(&self) -> (&[f64], &[f64]) {
        (&self.solver.solution.x, &self.solver.solution.z)
    }

    /// beta, the factor between the solver's objective and eq. 11.
    pub fn objective_scale(&self) -> f64 {
        self.beta
    }

    /// The last loaded QP as dense data, unscaled (multiplied back by beta).
    pub fn dense_problem(&self) -> DenseQp {
        let (n, m) = (self.n, self.m);
        let nv = n + m;
        let hs = &self.variants[self.current].h_scaled;
        let mut h = vec![vec![0.0; nv]; nv];
        for r in 0..n {
            for c in 0..n {
                h[r][c] = hs[(r, c)] * self.beta;
            }
        }
        for j in 0..m {
            h[n + j][n + j] = self.mu_scaled * self.beta;
        }
        let f = self.q.iter().map(|v| v * self.beta).collect();
        let rows = self.b.len();
        let mut a = vec![vec![0.0; nv]; rows];
        // Walk the fixed pattern in the same order as `new` built it.
        let mut k = 0;
        for col in 0..nv {
            if col < n {
                a[col][col] = self.a_nz[k];
                a[n + col][col] = self.a_nz[k + 1];
                k += 2;
            } else {
                let j = col - n;
                for r in 0..2 * n {
                    a[r][col] = self.a_nz[k + r];
                }
                k += 2 * n;
                a[2 * n + 2 * j][col] = self.a_nz[k];
                a[2 * n + 2 * j + 1][col] = self.a_nz[k + 1];
                k += 2;
                if j + 1 < m {
                    a[2 * n + 2 * (j + 1)][col] = self.a_nz[k];
                    a[2 * n + 2 * (j + 1) + 1][col] = self.a_nz[k + 1];
                    k += 2;
                }
            }
        }
        DenseQp {
            h,
            f,
            a,
            b: self.b.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// The paper's QP exactly: eq. 9-14 without the terminal term.
    fn params(adjust: bool) -> WalkingParams {
        let mut p = WalkingParams::paper();
        p.mpc.footstep_adjustment = adjust;
        p.mpc.terminal_cp_weight = 0.0;
        p
    }

    /// Checks the KKT conditions of `qp` at (x, z): stationarity, primal and dual feasibility,
    /// complementary slackness.
    fn assert_kkt(mpc: &AxisMpc, tol: f64) {
        let qp = mpc.dense_problem();
        let (x, z) = mpc.raw_solution();
        let z: Vec<f64> = z.iter().map(|v| v * mpc.objective_scale()).collect();
        let nv = x.len();
        let scale = qp.h.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
        for r in 0..nv {
            let hx: f64 = (0..nv).map(|c| qp.h[r][c] * x[c]).sum();
            let atz: f64 = (0..qp.a.len()).map(|i| qp.a[i][r] * z[i]).sum();
            let g = hx + qp.f[r] + atz;
            assert!(g.abs() <= tol * scale, "stationarity row {r}: {g}");
        }
        for i in 0..qp.a.len() {
            let ax: f64 = (0..nv).map(|c| qp.a[i][c] * x[c]).sum();
            let slack = qp.b[i] - ax;
            assert!(slack >= -1e-8, "primal row {i}: {slack}");
            assert!(z[i] >= -1e-12, "dual row {i}: {}", z[i]);
            assert!(
                (z[i] * slack).abs() <= tol * scale.max(1.0),
                "complementarity row {i}"
            );
        }
    }

    /// A mid-single-support input: support foot at y = -0.11 for 3 samples, then the adjustable
    /// left foothold (reference y = +0.11) for 8 samples, then the next one back at -0.11.
    fn lateral_input(mpc: &AxisMpc, dz: f64) -> AxisInput {
        let mut inp = mpc.blank_input();
        inp.state = Vector3::new(-0.05, 0.1, 0.4);
        let n = mpc.horizon();
        for i in 0..n {
            let (c, w0, w1) = match i {
                0..=2 => (-0.11, 0.0, 0.0),
                3..=10 => (0.11, 1.0, 0.0),
                _ => (-0.11, 0.0, 1.0),
            };
            inp.zmp_ref[i] = c;
            inp.zmp_des[i] = c + dz;
            if mpc.adjustable() >= 2 {
                inp.selection[(i, 0)] = w0;
                inp.selection[(i, 1)] = w1;
            }
        }
        // Left foot lands 0.22 left of the support foot; then the right one 0.22 right of it.
        inp.steps[0] = StepBound {
            active: true,
            sigma: 1.0,
            d: 0.22,
            chained: false,
            lo: 0.18,
            hi: 0.30,
        };
        inp.steps[1] = StepBound {
            active: true,
            sigma: -1.0,
            d: -0.22,
            chained: true,
            lo: 0.18,
            hi: 0.30,
        };
        inp
    }

    #[test]
    fn unconstrained_optimum_matches_closed_form() {
        // A region wide enough that no constraint is active: Z = -H^-1 f, dF = 0.
        let mut p = params(true);
        p.mpc.zmp_region_length_m = 1.0;
        let mut mpc = AxisMpc::new(&p).expect("setup");
        let inp = lateral_input(&mpc, 0.0);
        let sol = mpc.solve(&inp).expect("solved").clone();
        let qp = mpc.dense_problem();
        let n = mpc.horizon();
        let h = DMatrix::from_fn(n, n, |r, c| qp.h[r][c]);
        let f = DVector::from_fn(n, |r, _| qp.f[r]);
        let z_star = -h.clone().cholesky().expect("H > 0").solve(&f);
        for i in 0..n {
            assert_relative_eq!(sol.zmp[i], z_star[i], epsilon = 1e-6);
        }
        assert!(sol.df[0].abs() < 1e-7 && sol.df[1].abs() < 1e-7);
        // No constraint active: all multipliers vanish.
        let (_, z) = mpc.raw_solution();
        assert!(z.iter().all(|&v| v.abs() < 1e-6));
    }

    #[test]
    fn constrained_solution_satisfies_kkt_and_constraints() {
        let mut mpc = AxisMpc::new(&params(true)).expect("setup");
        // A desired ZMP 0.3 m to the right: the region binds and the footholds move.
        let inp = lateral_input(&mpc, -0.3);
        let sol = mpc.solve(&inp).expect("solved").clone();
        let qp = mpc.dense_problem();
        assert_kkt(&mpc, 1e-6);
        // The projected solution satisfies every row of A v <= b within 1e-9.
        let mut v: Vec<f64> = sol.zmp.iter().copied().collect();
        v.extend_from_slice(&sol.df[..mpc.adjustable()]);
        for (row, b) in qp.a.iter().zip(&qp.b) {
            let ax: f64 = row.iter().zip(&v).map(|(a, x)| a * x).sum();
            assert!(ax <= b + 1e-9, "{ax} > {b}");
        }
        // The left foot may come at most 0.22 - 0.18 = 0.04 m towards the support foot.
        assert!(sol.df[0] < -0.01, "left foot moved right: {}", sol.df[0]);
        assert!(sol.df[0] >= -0.04 - 1e-9, "Lmin respected: {}", sol.df[0]);
        // The right foothold after it moves further right than the left one did.
        assert!(sol.df[1] < sol.df[0], "{:?}", sol.df);
        // Jerk recovers the ZMP through the model (eq. 8).
        let model = CartTable::new(0.1, 0.77, 9.81);
        let mut xs = inp.state;
        for i in 0..mpc.horizon() {
            xs = model.step(&xs, sol.jerk[i]);
            assert_relative_eq!(model.zmp(&xs), sol.zmp[i], epsilon = 1e-9);
        }
    }

    #[test]
    fn without_adjustment_the_zmp_saturates_at_the_region() {
        let mut mpc = AxisMpc::new(&params(false)).expect("setup");
        assert_eq!(mpc.adjustable(), 0);
        let inp = lateral_input(&mpc, -0.3);
        let sol = mpc.solve(&inp).expect("solved").clone();
        for i in 0..mpc.horizon() {
            assert!(sol.zmp[i] >= inp.zmp_ref[i] - 0.01 - 1e-12);
            assert!(sol.zmp[i] <= inp.zmp_ref[i] + 0.01 + 1e-12);
        }
        // Later samples sit on the lower edge of the region, as close to Z_des as allowed.
        assert_relative_eq!(sol.zmp[8], inp.zmp_ref[8] - 0.01, epsilon = 1e-6);
        assert_kkt(&mpc, 1e-6);
    }

    #[test]
    fn non_finite_input_is_an_error_not_a_panic() {
        let mut mpc = AxisMpc::new(&params(true)).expect("setup");
        let mut inp = lateral_input(&mpc, 0.0);
        inp.state[1] = f64::NAN;
        assert_eq!(mpc.solve(&inp).err(), Some(MpcError::InvalidInput("state")));
        let mut inp = lateral_input(&mpc, 0.0);
        inp.zmp_des[3] = f64::INFINITY;
        assert_eq!(
            mpc.solve(&inp).err(),
            Some(MpcError::InvalidInput("zmp_des"))
        );
        // The solver is still usable afterwards.
        assert!(mpc.solve(&lateral_input(&mpc, 0.0)).is_ok());
    }

    #[test]
    fn short_first_interval_satisfies_kkt() {
        let mut mpc = AxisMpc::new(&params(true)).expect("setup");
        // 0.2 s is on the grid: the first sample is a full Ts away; 0.29 s leaves 10 ms.
        assert_eq!(mpc.grid_variant(0.2), 19);
        assert_relative_eq!(
            mpc.first_interval(mpc.grid_variant(0.29)),
            0.01,
            epsilon = 1e-12
        );
        // Off the tick grid: a sample less than half a period away moves to the next grid point.
        assert_relative_eq!(
            mpc.first_interval(mpc.grid_variant(0.299)),
            0.1,
            epsilon = 1e-12
        );
        assert_relative_eq!(
            mpc.first_interval(mpc.grid_variant(0.296)),
            0.005,
            epsilon = 1e-12
        );
        let mut inp = lateral_input(&mpc, -0.3);
        inp.variant = mpc.grid_variant(0.29);
        let sol = mpc.solve(&inp).expect("solved").clone();
        assert_kkt(&mpc, 1e-6);
        // Jerk recovers the ZMP through the model with the short first interval (eq. 8).
        let m1 = CartTable::new(0.01, 0.77, 9.81);
        let model = CartTable::new(0.1, 0.77, 9.81);
        let mut xs = m1.step(&inp.state, sol.jerk[0]);
        assert_relative_eq!(model.zmp(&xs), sol.zmp[0], epsilon = 1e-9);
        for i in 1..mpc.horizon() {
            xs = model.step(&xs, sol.jerk[i]);
            assert_relative_eq!(model.zmp(&xs), sol.zmp[i], epsilon = 1e-9);
        }
        inp.variant = 99;
        assert_eq!(
            mpc.solve(&inp).err(),
            Some(MpcError::InvalidInput("variant"))
        );
    }

    /// Objective of eq. 9 + 11 (+ the terminal term) evaluated by stepping the model: the jerk of
    /// each interval is the one that puts the ZMP at the end of it on Z_i.
    fn simulated_cost(
        p: &WalkingParams,
        inp: &AxisInput,
        first: f64,
        z: &[f64],
        df: &[f64],
    ) -> f64 {
        let c = &p.mpc;
        let omega = p.model.omega();
        let mut x = inp.state;
        let mut cost = 0.0;
        for (i, &zi) in z.iter().enumerate() {
            let ts = if i == 0 { first } else { c.sample_time_s };
            let m = CartTable::new(ts, p.model.com_height_m, p.model.gravity_mps2);
            let u = (zi - (m.c() * m.a() * x)[0]) / (m.c() * m.b())[0];
            x = m.step(&x, u);
            cost += 0.5 * c.gamma * u * u
                + 0.5 * c.alpha * x[1] * x[1]
                + 0.5 * c.beta * (zi - inp.zmp_des[i]).powi(2);
        }
        let xi = x[0] + x[1] / omega;
        cost += 0.5 * c.terminal_cp_weight * (xi - inp.terminal_cp).powi(2);
        cost + 0.5 * c.mu * df.iter().map(|d| d * d).sum::<f64>()
    }

    #[test]
    fn qp_objective_is_eq_9_with_the_terminal_term() {
        let mut p = params(true);
        p.mpc.terminal_cp_weight = 3.0e4;
        let mut mpc = AxisMpc::new(&p).expect("setup");
        for variant in [19, 4] {
            let mut inp = lateral_input(&mpc, -0.1);
            inp.variant = variant;
            inp.terminal_cp = -0.07;
            mpc.solve(&inp).expect("solved");
            let qp = mpc.dense_problem();
            let nv = qp.f.len();
            let quad = |v: &[f64]| -> f64 {
                let hv: f64 = (0..nv)
                    .map(|r| (0..nv).map(|c| v[r] * qp.h[r][c] * v[c]).sum::<f64>())
                    .sum();
                0.5 * hv + (0..nv).map(|r| qp.f[r] * v[r]).sum::<f64>()
            };
            let v1: Vec<f64> = (0..nv).map(|i| 0.1 * ((i as f64) * 1.3).sin()).collect();
            let v2: Vec<f64> = (0..nv)
                .map(|i| -0.05 + 0.07 * ((i as f64) * 0.4).cos())
                .collect();
            let n = mpc.horizon();
            let first = mpc.first_interval(variant);
            let j1 = simulated_cost(&p, &inp, first, &v1[..n], &v1[n..]);
            let j2 = simulated_cost(&p, &inp, first, &v2[..n], &v2[n..]);
            // Equal up to a constant: compare differences.
            let d_qp = quad(&v1) - quad(&v2);
            assert_relative_eq!(d_qp, j1 - j2, max_relative = 1e-9, epsilon = 1e-6);
        }
    }

    #[test]
    fn repeated_solves_reuse_the_structure() {
        let mut mpc = AxisMpc::new(&params(true)).expect("setup");
        let a = mpc.solve(&lateral_input(&mpc, -0.2)).expect("a").clone();
        let _ = mpc.solve(&lateral_input(&mpc, 0.1)).expect("b");
        let c = mpc.solve(&lateral_input(&mpc, -0.2)).expect("c").clone();
        for i in 0..mpc.horizon() {
            assert_relative_eq!(a.zmp[i], c.zmp[i], epsilon = 1e-12);
        }
    }
}
