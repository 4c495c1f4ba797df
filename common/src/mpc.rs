//! The MPC of the paper, per horizontal axis: ZMP as decision variable with footstep variations
//! (eq. 9-14), tracking the desired ZMP of capture-point control (eq. 21-23).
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
//! plus, not in the paper, `kappa/2 (xi_N - xi*_N)^2` on the capture point at the last sample
//! (weight `mpc.terminal_cp_weight`, 0 for eq. 9 as written). Its target is the reference capture
//! point at that instant for the footholds as the plan moves them: the reference capture point
//! is linear in the footholds (eq. 17 for a ZMP blended from them), so
//! `xi*_N = xi_ref,N + w' dF` with `w` the sensitivity of each adjustable foothold, which adds
//! `kappa g g'` with `g = [r; -w]` to the Hessian (cross terms between Z and dF). A target fixed
//! at the unmoved footholds would pull every plan back against its own footstep adjustment.
//!
//! Subject to the ZMP staying within +-l/2 of the (shifted) reference, `|Z - Zref - P dF| <= S`
//! (eq. 12-13), and the kinematic step limits `Lmin <= alpha (F1 + dF1 - F0) <= Lmax` (eq. 14), per
//! adjustable foothold against its predecessor. The CoM jerk is recovered from the optimal ZMP as
//! `U = Pzu^-1 (Z - Pzs x_k)` (eq. 8).
//!
//! Two solvers, chosen by `mpc.solver`: the dual active-set method of [`crate::qp`] (the default:
//! warm-started, no allocation, the Hessian's factor per grid variant set up once and updated by
//! the rank-one terminal term per tick) and Clarabel's interior-point method (the reference). Both
//! see the same dense data, the objective scaled by 1/beta (same minimiser), so that tolerances
//! refer to numbers of order one.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus,
};
use nalgebra::{DMatrix, DVector, RowVector3, Vector3};

use crate::lipm::{CartTable, Prediction};
use crate::params::{MAX_ADJUSTABLE_STEPS, MpcParams, QpSolverKind, WalkingParams};
use crate::qp::{ActiveSetQp, QpFactor, QpStatus, SolveBudget};

/// Why a solve produced no plan. The caller falls back to its last valid plan (see
/// [`crate::pattern`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// An input (state, reference, selection, bounds, grid variant) is NaN, infinite, of the wrong
    /// size or out of range; nothing was solved.
    #[error("invalid MPC input: {0}")]
    InvalidInput(&'static str),
    /// The solver stopped without a solution.
    #[error("QP not solved: {0:?}")]
    NotSolved(QpStatus),
    /// The solver reported success but the solution is not finite.
    #[error("QP solution is not finite")]
    NonFiniteSolution,
    /// The solver refused the problem data (dimensions, structure, a Hessian that is not
    /// positive definite).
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
    /// Reference distance from the predecessor \[m\].
    pub d: f64,
    /// Whether the predecessor is adjustable foothold j-1 (its variation enters too).
    pub chained: bool,
    /// Lower limit \[m\].
    pub lo: f64,
    /// Upper limit \[m\].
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
    /// Selection P (N x m, eq. 13): how far sample i's ZMP region moves per metre of adjustable
    /// foothold j (its blend weight; for the pattern generator also the swing leg's share).
    pub selection: DMatrix<f64>,
    /// Target of the terminal term for unmoved footholds: the reference capture point at the
    /// last sample \[m\].
    pub terminal_cp: f64,
    /// How that target moves with each adjustable foothold: d xi_ref(t_N) / d F_j (eq. 17; 0 for a
    /// target fixed at the unmoved footholds).
    pub terminal_cp_df: [f64; MAX_ADJUSTABLE_STEPS],
    /// Step limits of the m adjustable footholds.
    pub steps: [StepBound; MAX_ADJUSTABLE_STEPS],
    /// S of eq. 12 at the N samples: half the length of the allowed ZMP region around Z_ref
    /// (`zmp_region_length_m / 2` in [`AxisMpc::blank_input`]; the pattern generator widens it
    /// where the support is fixed) \[m\].
    pub region_half: DVector<f64>,
}

/// Result of one solve for one axis.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisSolution {
    /// Optimal ZMP at the N samples \[m\].
    pub zmp: DVector<f64>,
    /// CoM jerk over the N intervals [m/s^3] (eq. 8 inverted).
    pub jerk: DVector<f64>,
    /// Footstep variations dF \[m\].
    pub df: [f64; MAX_ADJUSTABLE_STEPS],
    /// The solver's status.
    pub status: QpStatus,
    /// Iterations: interior-point steps (Clarabel) or active-set changes.
    pub iterations: u32,
}

/// A QP as dense data, for `--dump-qp` and for checking against other solvers:
/// `min 1/2 v'Hv + f'v  s.t.  A v <= b`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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

impl DenseQp {
    /// `1/2 v'Hv + f'v`.
    pub fn objective(&self, v: &[f64]) -> f64 {
        let hv: f64 = self
            .h
            .iter()
            .zip(v)
            .map(|(row, x)| x * row.iter().zip(v).map(|(h, y)| h * y).sum::<f64>())
            .sum();
        0.5 * hv + self.f.iter().zip(v).map(|(f, x)| f * x).sum::<f64>()
    }

    /// Largest `a_i'v - b_i` over the rows, 0 when every row holds.
    pub fn max_violation(&self, v: &[f64]) -> f64 {
        self.tightest_row(v).max(0.0)
    }

    /// The largest `(A v - b)_i` over the rows, negative infinity without rows: how far `v` lies
    /// inside (negative) or outside (positive) the tightest constraint; near 0, a constraint is
    /// active.
    pub fn tightest_row(&self, v: &[f64]) -> f64 {
        self.a
            .iter()
            .zip(&self.b)
            .map(|(row, b)| row.iter().zip(v).map(|(a, x)| a * x).sum::<f64>() - b)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Solves the problem as written with Clarabel at tight tolerances (the objective scaled by
    /// the largest entry of H, which moves no minimiser): the reference that dumps are checked
    /// against.
    ///
    /// # Errors
    /// [`MpcError::Setup`] for inconsistent dimensions, [`MpcError::NotSolved`] when Clarabel
    /// finds no solution.
    pub fn solve_with_clarabel(&self) -> Result<Vec<f64>, MpcError> {
        let n = self.f.len();
        let rows = self.b.len();
        if self.h.len() != n
            || self.h.iter().any(|r| r.len() != n)
            || self.a.len() != rows
            || self.a.iter().any(|r| r.len() != n)
        {
            return Err(MpcError::Setup("inconsistent dimensions".into()));
        }
        let scale = self
            .h
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()))
            .max(f64::MIN_POSITIVE);
        let mut p = DMatrix::from_fn(n, n, |r, c| self.h[r][c] / scale);
        // Clarabel takes the upper triangle.
        for r in 0..n {
            for c in 0..r {
                p[(r, c)] = 0.0;
            }
        }
        let p = CscMatrix::from(
            p.row_iter()
                .map(|r| r.iter().copied().collect::<Vec<_>>())
                .collect::<Vec<_>>()
                .as_slice(),
        );
        let a = CscMatrix::from(self.a.as_slice());
        let q: Vec<f64> = self.f.iter().map(|v| v / scale).collect();
        let settings = clarabel_settings(200, true)?;
        let mut solver =
            DefaultSolver::new(&p, &q, &a, &self.b, &[NonnegativeConeT(rows)], settings)
                .map_err(|e| MpcError::Setup(e.to_string()))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(solver.solution.x.clone()),
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                Err(MpcError::NotSolved(QpStatus::Infeasible))
            }
            SolverStatus::MaxIterations => Err(MpcError::NotSolved(QpStatus::MaxIterations)),
            _ => Err(MpcError::NotSolved(QpStatus::Unsolved)),
        }
    }
}

/// Prediction data for one length of the first interval, all of it scaled by 1/beta.
struct Variant {
    first: f64,
    /// H of eq. 10 without the terminal term.
    h: DMatrix<f64>,
    /// Pc of eq. 10 without the terminal term.
    pc: DMatrix<f64>,
    /// xi_N = r'Z + sx x_k: the capture point at the last sample.
    r: DVector<f64>,
    sx: RowVector3<f64>,
    /// Factor of blkdiag(H, mu I), for the active-set solver.
    factor: QpFactor,
    pzs: DMatrix<f64>,
    pzu: DMatrix<f64>,
}

/// The solver behind [`AxisMpc`].
enum Backend {
    ActiveSet(Box<ActiveSetQp>),
    Clarabel {
        solver: Box<DefaultSolver<f64>>,
        /// Dense index (row * nv + col) of each stored entry of P's upper triangle and of A, in
        /// Clarabel's column order.
        p_index: Vec<usize>,
        a_index: Vec<usize>,
        p_nz: Vec<f64>,
        a_nz: Vec<f64>,
    },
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
    nv: usize,
    half_region: f64,
    ts: f64,
    dt: f64,
    variants: Vec<Variant>,
    /// Variant of the last loaded problem.
    current: usize,
    mu_scaled: f64,
    kappa_scaled: f64,
    beta: f64,
    backend: Backend,
    /// The loaded problem (scaled): q, A (row-major, rows x nv), b, and g of the terminal term.
    q: Vec<f64>,
    a: Vec<f64>,
    b: Vec<f64>,
    g: Vec<f64>,
    /// Primal solution and row multipliers of the last solve (scaled problem).
    x: Vec<f64>,
    z: Vec<f64>,
    sol: AxisSolution,
    scratch: DVector<f64>,
}

impl std::fmt::Debug for AxisMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AxisMpc")
            .field("n", &self.n)
            .field("m", &self.m)
            .field("variants", &self.variants.len())
            .field("solver", &self.solver_kind())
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
    let s = 1.0 / c.beta;
    let h = (c.gamma * pzu_inv.transpose() * &pzu_inv
        + c.alpha * vz.transpose() * &vz
        + c.beta * DMatrix::identity(n, n))
        * s;
    let pc = (c.alpha * vz.transpose() * (&pred.pvs - &vz * &pred.pzs)
        - c.gamma * pzu_inv.transpose() * &pzu_inv * &pred.pzs)
        * s;
    // xi_N = r'Z + sx x_k, from xi_N in terms of U and x_k with U = Pzu^-1 (Z - Pzs x_k).
    let omega = params.model.omega();
    let last = n - 1;
    let cp_u = pred.ppu.row(last) + pred.pvu.row(last) / omega;
    let cp_x = pred.pps.row(last) + pred.pvs.row(last) / omega;
    let r = (&cp_u * &pzu_inv).transpose();
    let sx_dyn = cp_x - &cp_u * &pzu_inv * &pred.pzs;
    let sx = RowVector3::new(sx_dyn[0], sx_dyn[1], sx_dyn[2]);
    let mut g = DMatrix::zeros(n + m, n + m);
    g.view_mut((0, 0), (n, n)).copy_from(&h);
    for j in 0..m {
        g[(n + j, n + j)] = c.mu * s;
    }
    let factor = QpFactor::new(&g).map_err(|e| MpcError::Setup(e.to_string()))?;
    Ok(Variant {
        first,
        h,
        pc,
        r,
        sx,
        factor,
        pzs: pred.pzs,
        pzu: pred.pzu,
    })
}

impl AxisMpc {
    /// Sets up the QP structure for the parameters' N and m (m = 0 when footstep adjustment is
    /// off) and the solver of `mpc.solver`, reused every tick.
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
        let nv = n + m;
        let rows = 2 * n + 2 * m;

        // A's fixed part: the Z columns are +1 / -1 in the region rows (eq. 12).
        let mut a = vec![0.0; rows * nv];
        for i in 0..n {
            a[i * nv + i] = 1.0;
            a[(n + i) * nv + i] = -1.0;
        }
        let backend = match c.solver {
            QpSolverKind::ActiveSet => Backend::ActiveSet(Box::new(ActiveSetQp::new(
                nv,
                rows,
                c.solver_max_iterations,
            ))),
            QpSolverKind::Clarabel => clarabel_backend(n, m, rows, &a, c.solver_max_iterations)?,
        };
        Ok(Self {
            n,
            m,
            nv,
            half_region: 0.5 * c.zmp_region_length_m,
            ts,
            dt,
            variants,
            current: full,
            mu_scaled: c.mu / c.beta,
            kappa_scaled: c.terminal_cp_weight / c.beta,
            beta: c.beta,
            backend,
            q: vec![0.0; nv],
            a,
            b: vec![1.0; rows],
            g: vec![0.0; nv],
            x: vec![0.0; nv],
            z: vec![0.0; rows],
            sol: AxisSolution {
                zmp: DVector::zeros(n),
                jerk: DVector::zeros(n),
                df: [0.0; MAX_ADJUSTABLE_STEPS],
                status: QpStatus::Unsolved,
                iterations: 0,
            },
            scratch: DVector::zeros(n),
        })
    }

    /// Which solver this MPC uses.
    pub fn solver_kind(&self) -> QpSolverKind {
        match self.backend {
            Backend::ActiveSet(_) => QpSolverKind::ActiveSet,
            Backend::Clarabel { .. } => QpSolverKind::Clarabel,
        }
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.n
    }

    /// Number of adjustable footholds m of this structure.
    pub fn adjustable(&self) -> usize {
        self.m
    }

    /// The grid variant for a tick at `t` \[s\]: the first sample is the first multiple of Ts more
    /// than half a control period after `t`.
    pub fn grid_variant(&self, t: f64) -> usize {
        let next = ((t + 0.5 * self.dt) / self.ts).floor() + 1.0;
        let first = next * self.ts - t;
        let k = (first / self.dt).round() as usize;
        k.clamp(1, self.variants.len()) - 1
    }

    /// Length of the first interval of `variant` \[s\].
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
            terminal_cp_df: [0.0; MAX_ADJUSTABLE_STEPS],
            steps: [StepBound::INACTIVE; MAX_ADJUSTABLE_STEPS],
            region_half: DVector::from_element(self.n, self.half_region),
        }
    }

    fn check(&self, input: &AxisInput) -> Result<(), MpcError> {
        if input.variant >= self.variants.len() {
            return Err(MpcError::InvalidInput("variant"));
        }
        if input.zmp_ref.len() != self.n
            || input.zmp_des.len() != self.n
            || input.selection.shape() != (self.n, self.m)
            || input.region_half.len() != self.n
        {
            return Err(MpcError::InvalidInput("dimensions"));
        }
        // A region of no width (or less) leaves no ZMP to choose.
        if !input.region_half.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(MpcError::InvalidInput("region_half"));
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
        if !input.terminal_cp.is_finite() || !input.terminal_cp_df.iter().all(|v| v.is_finite()) {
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

    /// Writes q, A, b and the terminal term's g for `input` (all scaled by 1/beta).
    fn load(&mut self, input: &AxisInput) -> Result<(), MpcError> {
        self.check(input)?;
        let (n, m, nv) = (self.n, self.m, self.nv);
        let v = &self.variants[input.variant];
        self.current = input.variant;
        // g = [r; -w]; e0 = sx x_k - xi*: the terminal error at v = 0.
        for i in 0..n {
            self.g[i] = v.r[i];
        }
        for j in 0..m {
            self.g[n + j] = -input.terminal_cp_df[j];
        }
        let e0 = (v.sx * input.state)[0] - input.terminal_cp;
        // q = (Pc x_k - beta Z_des) / beta + kappa/beta e0 g  (eq. 23, with the terminal term)
        for i in 0..n {
            let pc_x: f64 = (0..3).map(|c| v.pc[(i, c)] * input.state[c]).sum();
            self.q[i] = pc_x - input.zmp_des[i] + self.kappa_scaled * e0 * self.g[i];
        }
        for j in 0..m {
            self.q[n + j] = self.kappa_scaled * e0 * self.g[n + j];
        }
        // ZMP region rows (eq. 12): Z - P dF <= Zref + S and -Z + P dF <= -Zref + S.
        for i in 0..n {
            let h = input.region_half[i];
            self.b[i] = input.zmp_ref[i] + h;
            self.b[n + i] = -input.zmp_ref[i] + h;
            for j in 0..m {
                let p = input.selection[(i, j)];
                self.a[i * nv + n + j] = -p;
                self.a[(n + i) * nv + n + j] = p;
            }
        }
        // Step rows (eq. 14): sigma (dF_j - chained dF_{j-1}) <= hi - sigma d, and the lower one.
        for j in 0..m {
            let s = &input.steps[j];
            let (r0, r1) = ((2 * n + 2 * j) * nv, (2 * n + 2 * j + 1) * nv);
            self.a[r0 + n..r0 + nv].iter_mut().for_each(|x| *x = 0.0);
            self.a[r1 + n..r1 + nv].iter_mut().for_each(|x| *x = 0.0);
            if s.active {
                self.a[r0 + n + j] = s.sigma;
                self.a[r1 + n + j] = -s.sigma;
                if s.chained && j > 0 {
                    self.a[r0 + n + j - 1] = -s.sigma;
                    self.a[r1 + n + j - 1] = s.sigma;
                }
                self.b[2 * n + 2 * j] = s.hi - s.sigma * s.d;
                self.b[2 * n + 2 * j + 1] = -s.lo + s.sigma * s.d;
            } else {
                self.b[2 * n + 2 * j] = 1.0;
                self.b[2 * n + 2 * j + 1] = 1.0;
            }
        }
        Ok(())
    }

    /// Solves one tick; `budget` may stop the active-set solver early (Clarabel runs to its
    /// iteration bound). On success the solution satisfies the constraints exactly: the solver's
    /// answer (feasible to its tolerance) is projected onto the step limits, then the ZMP onto
    /// its region, which moves it by at most the solver tolerance.
    pub fn solve(
        &mut self,
        input: &AxisInput,
        budget: &mut dyn SolveBudget,
    ) -> Result<&AxisSolution, MpcError> {
        if let Err(e) = self.load(input) {
            self.sol.status = QpStatus::Unsolved;
            self.sol.iterations = 0;
            return Err(e);
        }
        let (n, m, nv) = (self.n, self.m, self.nv);
        let v = &self.variants[self.current];
        let (status, iterations) = match &mut self.backend {
            Backend::ActiveSet(qp) => {
                let st = qp.solve(
                    &v.factor,
                    Some((self.kappa_scaled, &self.g)),
                    &self.q,
                    &self.a,
                    &self.b,
                    budget,
                );
                self.x.copy_from_slice(qp.solution());
                self.z.copy_from_slice(qp.multipliers());
                (st, qp.iterations())
            }
            Backend::Clarabel {
                solver,
                p_index,
                a_index,
                p_nz,
                a_nz,
            } => {
                for (k, &idx) in p_index.iter().enumerate() {
                    p_nz[k] = hessian_entry(
                        v,
                        self.mu_scaled,
                        self.kappa_scaled,
                        &self.g,
                        idx / nv,
                        idx % nv,
                    );
                }
                for (k, &idx) in a_index.iter().enumerate() {
                    a_nz[k] = self.a[idx];
                }
                solver
                    .update_P(&*p_nz)
                    .and_then(|_| solver.update_q(&self.q))
                    .and_then(|_| solver.update_A(&*a_nz))
                    .and_then(|_| solver.update_b(&self.b))
                    .map_err(|e| MpcError::Setup(e.to_string()))?;
                solver.solve();
                let sol = &solver.solution;
                self.x.copy_from_slice(&sol.x);
                self.z.copy_from_slice(&sol.z);
                let st = match sol.status {
                    SolverStatus::Solved | SolverStatus::AlmostSolved => QpStatus::Solved,
                    SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                        QpStatus::Infeasible
                    }
                    SolverStatus::MaxIterations => QpStatus::MaxIterations,
                    SolverStatus::MaxTime => QpStatus::TimeLimit,
                    _ => QpStatus::Unsolved,
                };
                (st, sol.iterations)
            }
        };
        self.sol.status = status;
        self.sol.iterations = iterations;
        if status != QpStatus::Solved {
            return Err(MpcError::NotSolved(status));
        }
        if !self.x.iter().all(|v| v.is_finite()) {
            return Err(MpcError::NonFiniteSolution);
        }
        // Project dF onto the step limits, in order (each depends on its predecessor only).
        let mut df = [0.0; MAX_ADJUSTABLE_STEPS];
        for j in 0..m {
            let s = &input.steps[j];
            let mut v = self.x[n + j];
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
            let h = input.region_half[i];
            self.sol.zmp[i] = self.x[i].clamp(c - h, c + h);
        }
        self.sol.df = df;
        self.recover_jerk(input)?;
        Ok(&self.sol)
    }

    /// The plan without optimisation: ZMP on the region centres shifted by `df`, the footholds
    /// where the feet are going (the fallback of [`crate::pattern`]).
    pub fn nominal(
        &mut self,
        input: &AxisInput,
        df: [f64; MAX_ADJUSTABLE_STEPS],
    ) -> Result<&AxisSolution, MpcError> {
        self.check(input)?;
        if !df.iter().all(|v| v.is_finite()) {
            return Err(MpcError::InvalidInput("df"));
        }
        for i in 0..self.n {
            let shift: f64 = (0..self.m).map(|j| input.selection[(i, j)] * df[j]).sum();
            self.sol.zmp[i] = input.zmp_ref[i] + shift;
        }
        self.sol.df = df;
        self.sol.status = QpStatus::Unsolved;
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

    /// The solver's raw primal solution and inequality multipliers of the last solve. The
    /// multipliers belong to the 1/beta-scaled objective: multiply them by beta for
    /// [`AxisMpc::dense_problem`].
    pub fn raw_solution(&self) -> (&[f64], &[f64]) {
        (&self.x, &self.z)
    }

    /// beta, the factor between the solver's objective and eq. 11.
    pub fn objective_scale(&self) -> f64 {
        self.beta
    }

    /// The last loaded QP as dense data, unscaled (multiplied back by beta).
    pub fn dense_problem(&self) -> DenseQp {
        let nv = self.nv;
        let v = &self.variants[self.current];
        let h = (0..nv)
            .map(|r| {
                (0..nv)
                    .map(|c| {
                        hessian_entry(v, self.mu_scaled, self.kappa_scaled, &self.g, r, c)
                            * self.beta
                    })
                    .collect()
            })
            .collect();
        DenseQp {
            h,
            f: self.q.iter().map(|v| v * self.beta).collect(),
            a: self.a.chunks(nv).map(<[f64]>::to_vec).collect(),
            b: self.b.clone(),
        }
    }
}

/// Entry (r, c) of the scaled Hessian `blkdiag(H, mu I) + kappa g g'` (eq. 10-11 with the
/// terminal term), for the variant's H.
fn hessian_entry(v: &Variant, mu: f64, kappa: f64, g: &[f64], r: usize, c: usize) -> f64 {
    let n = v.h.nrows();
    let base = if r < n && c < n {
        v.h[(r, c)]
    } else if r == c {
        mu
    } else {
        0.0
    };
    base + kappa * g[r] * g[c]
}

/// Clarabel's settings as the reference: solved well past the default 1e-8, since the scaled
/// objective is of order 1e-4, where an absolute gap of 1e-8 would be 1e-4 relative. Presolve
/// and dropping explicit zeros stay off so that every tick has the same structure.
fn clarabel_settings(max_iter: u32, equilibrate: bool) -> Result<DefaultSettings<f64>, MpcError> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .equilibrate_enable(equilibrate)
        .tol_gap_abs(1e-13)
        .tol_gap_rel(1e-11)
        .tol_feas(1e-11)
        .tol_ktratio(1e-9)
        .max_iter(max_iter)
        .build()
        .map_err(|e| MpcError::Setup(e.to_string()))
}

/// Clarabel set up for the problem's structure: P's whole upper triangle (the terminal term
/// couples Z and dF) and A's pattern with explicit zeros, so that every tick has the same
/// structure and only values change.
fn clarabel_backend(
    n: usize,
    m: usize,
    rows: usize,
    a: &[f64],
    max_iter: u32,
) -> Result<Backend, MpcError> {
    let nv = n + m;
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut p_index = Vec::new();
    for col in 0..nv {
        for row in 0..=col {
            rowval.push(row);
            p_index.push(row * nv + col);
        }
        colptr.push(rowval.len());
    }
    let p_nz = vec![0.0; p_index.len()];
    let mut p_init = p_nz.clone();
    // Any positive definite values will do for the set-up; the first solve writes the real ones.
    for col in 0..nv {
        p_init[col * (col + 1) / 2 + col] = 1.0;
    }
    let p_csc = CscMatrix::new(nv, nv, colptr, rowval, p_init);

    // A: Z columns hit their two region rows; dF columns every region row and the step rows of
    // their own foothold and of the next one (chained limits).
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut a_index = Vec::new();
    for col in 0..nv {
        let mut rows_of_col: Vec<usize> = if col < n {
            vec![col, n + col]
        } else {
            let j = col - n;
            let mut r: Vec<usize> = (0..2 * n).collect();
            r.extend([2 * n + 2 * j, 2 * n + 2 * j + 1]);
            if j + 1 < m {
                r.extend([2 * n + 2 * (j + 1), 2 * n + 2 * (j + 1) + 1]);
            }
            r
        };
        rows_of_col.sort_unstable();
        for r in rows_of_col {
            rowval.push(r);
            a_index.push(r * nv + col);
        }
        colptr.push(rowval.len());
    }
    let a_nz: Vec<f64> = a_index.iter().map(|&i| a[i]).collect();
    let a_csc = CscMatrix::new(rows, nv, colptr, rowval, a_nz.clone());
    let q = vec![0.0; nv];
    let b = vec![1.0; rows];
    // Equilibration off: the data are already of order one, and updates need no rescaling.
    let settings = clarabel_settings(max_iter, false)?;
    let cones = [NonnegativeConeT(rows)];
    let solver = DefaultSolver::new(&p_csc, &q, &a_csc, &b, &cones, settings)
        .map_err(|e| MpcError::Setup(e.to_string()))?;
    Ok(Backend::Clarabel {
        solver: Box::new(solver),
        p_index,
        a_index,
        p_nz,
        a_nz,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::Unlimited;
    use approx::assert_relative_eq;

    const SOLVERS: [QpSolverKind; 2] = [QpSolverKind::ActiveSet, QpSolverKind::Clarabel];

    /// The paper's QP exactly: eq. 9-14 without the terminal term.
    fn params_with(adjust: bool, solver: QpSolverKind) -> WalkingParams {
        let mut p = WalkingParams::paper();
        p.mpc.footstep_adjustment = adjust;
        p.mpc.terminal_cp_weight = 0.0;
        p.mpc.solver = solver;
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
        for solver in SOLVERS {
            // A region wide enough that no constraint is active: Z = -H^-1 f, dF = 0.
            let mut p = params_with(true, solver);
            p.mpc.zmp_region_length_m = 1.0;
            let mut mpc = AxisMpc::new(&p).expect("setup");
            let inp = lateral_input(&mpc, 0.0);
            let sol = mpc.solve(&inp, &mut Unlimited).expect("solved").clone();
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
    }

    #[test]
    fn constrained_solution_satisfies_kkt_and_constraints() {
        for solver in SOLVERS {
            let mut mpc = AxisMpc::new(&params_with(true, solver)).expect("setup");
            // A desired ZMP 0.3 m to the right: the region binds and the footholds move.
            let inp = lateral_input(&mpc, -0.3);
            let sol = mpc.solve(&inp, &mut Unlimited).expect("solved").clone();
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
    }

    #[test]
    fn without_adjustment_the_zmp_saturates_at_the_region() {
        for solver in SOLVERS {
            let mut mpc = AxisMpc::new(&params_with(false, solver)).expect("setup");
            assert_eq!(mpc.adjustable(), 0);
            let inp = lateral_input(&mpc, -0.3);
            let sol = mpc.solve(&inp, &mut Unlimited).expect("solved").clone();
            for i in 0..mpc.horizon() {
                assert!(sol.zmp[i] >= inp.zmp_ref[i] - 0.01 - 1e-12);
                assert!(sol.zmp[i] <= inp.zmp_ref[i] + 0.01 + 1e-12);
            }
            // Later samples sit on the lower edge of the region, as close to Z_des as allowed.
            assert_relative_eq!(sol.zmp[8], inp.zmp_ref[8] - 0.01, epsilon = 1e-6);
            assert_kkt(&mpc, 1e-6);
        }
    }

    #[test]
    fn a_wider_region_at_some_samples_lets_the_zmp_go_there_only() {
        for solver in SOLVERS {
            let mut mpc = AxisMpc::new(&params_with(false, solver)).expect("setup");
            let mut inp = lateral_input(&mpc, -0.3);
            for i in 3..=10 {
                inp.region_half[i] = 0.05;
            }
            let sol = mpc.solve(&inp, &mut Unlimited).expect("solved").clone();
            for i in 0..mpc.horizon() {
                let h = inp.region_half[i];
                assert!((sol.zmp[i] - inp.zmp_ref[i]).abs() <= h + 1e-12, "{i}");
            }
            // Where the region is wide, the ZMP goes beyond the narrow one towards Z_des.
            assert!(sol.zmp[8] < inp.zmp_ref[8] - 0.03, "{}", sol.zmp[8]);
            assert_relative_eq!(sol.zmp[12], inp.zmp_ref[12] - 0.01, epsilon = 1e-6);
            assert_kkt(&mpc, 1e-6);
            // A region of no width is refused.
            inp.region_half[2] = 0.0;
            assert_eq!(
                mpc.solve(&inp, &mut Unlimited).err(),
                Some(MpcError::InvalidInput("region_half"))
            );
        }
    }

    #[test]
    fn non_finite_input_is_an_error_not_a_panic() {
        for solver in SOLVERS {
            let mut mpc = AxisMpc::new(&params_with(true, solver)).expect("setup");
            let mut inp = lateral_input(&mpc, 0.0);
            inp.state[1] = f64::NAN;
            assert_eq!(
                mpc.solve(&inp, &mut Unlimited).err(),
                Some(MpcError::InvalidInput("state"))
            );
            let mut inp = lateral_input(&mpc, 0.0);
            inp.zmp_des[3] = f64::INFINITY;
            assert_eq!(
                mpc.solve(&inp, &mut Unlimited).err(),
                Some(MpcError::InvalidInput("zmp_des"))
            );
            // The solver is still usable afterwards.
            assert!(mpc.solve(&lateral_input(&mpc, 0.0), &mut Unlimited).is_ok());
        }
    }

    #[test]
    fn short_first_interval_satisfies_kkt() {
        for solver in SOLVERS {
            let mut mpc = AxisMpc::new(&params_with(true, solver)).expect("setup");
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
            let sol = mpc.solve(&inp, &mut Unlimited).expect("solved").clone();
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
                mpc.solve(&inp, &mut Unlimited).err(),
                Some(MpcError::InvalidInput("variant"))
            );
        }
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
        let target = inp.terminal_cp
            + df.iter()
                .zip(&inp.terminal_cp_df)
                .map(|(d, w)| d * w)
                .sum::<f64>();
        cost += 0.5 * c.terminal_cp_weight * (xi - target).powi(2);
        cost + 0.5 * c.mu * df.iter().map(|d| d * d).sum::<f64>()
    }

    #[test]
    fn qp_objective_is_eq_9_with_the_terminal_term() {
        for solver in SOLVERS {
            let mut p = params_with(true, solver);
            p.mpc.terminal_cp_weight = 3.0e4;
            let mut mpc = AxisMpc::new(&p).expect("setup");
            for variant in [19, 4] {
                let mut inp = lateral_input(&mpc, -0.1);
                inp.variant = variant;
                inp.terminal_cp = -0.07;
                // The target moves with the footholds (eq. 17 is linear in them).
                inp.terminal_cp_df[0] = 0.3;
                inp.terminal_cp_df[1] = 0.55;
                mpc.solve(&inp, &mut Unlimited).expect("solved");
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
    }

    #[test]
    fn the_nominal_plan_is_centred_on_the_footholds_the_feet_go_to() {
        for solver in SOLVERS {
            let mut mpc = AxisMpc::new(&params_with(true, solver)).expect("setup");
            let inp = lateral_input(&mpc, 0.0);
            let df = [0.04, -0.02, 0.0, 0.0];
            let sol = mpc.nominal(&inp, df).expect("nominal").clone();
            assert_eq!(sol.df, df);
            for i in 0..mpc.horizon() {
                let shift = inp.selection[(i, 0)] * 0.04 - inp.selection[(i, 1)] * 0.02;
                assert_relative_eq!(sol.zmp[i], inp.zmp_ref[i] + shift, epsilon = 1e-15);
            }
            // The jerk puts the ZMP there (eq. 8).
            let model = CartTable::new(0.1, 0.77, 9.81);
            let mut x = inp.state;
            for i in 0..mpc.horizon() {
                x = model.step(&x, sol.jerk[i]);
                assert_relative_eq!(model.zmp(&x), sol.zmp[i], epsilon = 1e-9);
            }
            assert!(mpc.nominal(&inp, [f64::NAN, 0.0, 0.0, 0.0]).is_err());
        }
    }

    #[test]
    fn repeated_solves_reuse_the_structure() {
        for solver in SOLVERS {
            let mut mpc = AxisMpc::new(&params_with(true, solver)).expect("setup");
            let a = mpc
                .solve(&lateral_input(&mpc, -0.2), &mut Unlimited)
                .expect("a")
                .clone();
            let _ = mpc
                .solve(&lateral_input(&mpc, 0.1), &mut Unlimited)
                .expect("b");
            let c = mpc
                .solve(&lateral_input(&mpc, -0.2), &mut Unlimited)
                .expect("c")
                .clone();
            for i in 0..mpc.horizon() {
                assert_relative_eq!(a.zmp[i], c.zmp[i], epsilon = 1e-12);
            }
        }
    }
}
