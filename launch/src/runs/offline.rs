//! The offline closed loop of `capstep pattern`: the pattern generator against an ideal LIPM plant.
//!
//! Every `timing.control_period_s` (200 Hz) the generator gets the plant's CoM position and
//! velocity and returns a plan; the plant then runs for the period in 1 ms steps with the
//! scenario's push forces on the CoM, realising exactly (an ideal ZMP tracker) either the plan's
//! output ZMP or the desired ZMP of eq. 20 limited to the soles (see [`PlantZmp`]). A ZMP-offset
//! disturbance enters the desired ZMP, as in the paper's Figure 7.
//! The plan is applied in the tick it was computed (no logical-execution delay here), like the
//! paper's simulation.
//!
//! "Fell" is defined by [`capstep_common::capture::capturable`]: at some tick, on some axis, no
//! sequence of allowed footholds at the plan's step timing, with the ZMP anywhere on the sole,
//! could bring the capture point to rest. The plant itself never topples, so this is the
//! definition; the run stops half a second after it.

use std::io::Write;
use std::time::Instant;

use capstep_common::capture::{AxisSituation, capturable};
use capstep_common::footstep::FootstepPlan;
use capstep_common::lipm::LipmPlant;
use capstep_common::pattern::{
    ComEstimate, PatternError, PatternGenerator, PlanSource, TickOutput,
};
use capstep_common::plane::{angle_diff, outer_box, rotate, unrotate};
use capstep_common::stats::Percentiles;
use capstep_common::{Axis, Side};
use serde::Serialize;

use crate::runs::scenario::{Disturbance, PlantZmp, Scenario};

/// Integration step of the plant \[s\].
pub const PLANT_STEP_S: f64 = 0.001;
/// How long a run continues after the fall is detected \[s\].
pub const AFTER_FALL_S: f64 = 0.5;

/// Why a run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The pattern generator refused the scenario or produced no plan.
    #[error(transparent)]
    Pattern(#[from] PatternError),
    /// The control period is not a whole number of plant steps.
    #[error(
        "timing.control_period_s = {0} s must be a whole number of {PLANT_STEP_S} s plant steps"
    )]
    Period(f64),
    /// An observer (e.g. the QP dump) failed.
    #[error("{0}")]
    Observer(String),
}

/// One row of the time series, at a pattern tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Row {
    /// Time \[s\].
    pub t: f64,
    /// Per axis (x, y): plant CoM \[m\].
    pub com: [f64; 2],
    /// Plant CoM velocity [m/s].
    pub com_vel: [f64; 2],
    /// Plant capture point \[m\].
    pub cp: [f64; 2],
    /// Reference capture point \[m\].
    pub cp_ref: [f64; 2],
    /// Filtered CP error fed to the CP controller \[m\].
    pub cp_error: [f64; 2],
    /// dz (CP control plus injected offset) \[m\].
    pub dz: [f64; 2],
    /// Reference ZMP \[m\].
    pub zmp_ref: [f64; 2],
    /// Desired ZMP (eq. 20) \[m\].
    pub zmp_des: [f64; 2],
    /// Output ZMP: the pattern's (MPC's) ZMP \[m\].
    pub zmp: [f64; 2],
    /// ZMP the plant realises \[m\].
    pub plant_zmp: [f64; 2],
    /// Allowed ZMP region of the MPC (eq. 12), lower bound \[m\].
    pub region_lo: [f64; 2],
    /// Upper bound \[m\].
    pub region_hi: [f64; 2],
    /// Support polygon of the soles on the ground, lower bound \[m\].
    pub support_lo: [f64; 2],
    /// Upper bound \[m\].
    pub support_hi: [f64; 2],
    /// Left foot (x, y, z) \[m\].
    pub left: [f64; 3],
    /// Right foot (x, y, z) \[m\].
    pub right: [f64; 3],
    /// Push force on the CoM \[N\].
    pub push: [f64; 2],
    /// Where the plan came from.
    pub source: PlanSource,
}

/// A foothold in the summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FootholdReport {
    /// Stepping order.
    pub index: usize,
    /// Foot.
    pub side: Side,
    /// Planner's position (x, y) \[m\].
    pub reference: [f64; 2],
    /// Where it ended up (x, y) \[m\]: landed, or the current target if the run ended first.
    pub adjusted: [f64; 2],
    /// Touchdown time \[s\] (None for the initial feet).
    pub touchdown_s: Option<f64>,
}

/// A push in the summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PushReport {
    /// Start \[s\].
    pub start_s: f64,
    /// Duration \[s\].
    pub duration_s: f64,
    /// Impulse (x, y) [N s].
    pub impulse_ns: [f64; 2],
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Whether the capture point became uncapturable (see the module documentation).
    pub fell: bool,
    /// When \[s\].
    pub fell_at_s: Option<f64>,
    /// Simulated time \[s\].
    pub simulated_s: f64,
    /// Pattern ticks.
    pub ticks: u64,
    /// Largest distance of the output ZMP outside the MPC's allowed region (eq. 12), checked
    /// every plant step \[m\]; 0 when never outside.
    pub max_zmp_violation_m: f64,
    /// Largest distance of the output ZMP outside the soles on the ground \[m\].
    pub max_support_violation_m: f64,
    /// Largest distance of the desired ZMP outside the soles on the ground \[m\]: how far the
    /// capture-point controller asked for more than the feet could give.
    pub max_zmp_des_outside_soles_m: f64,
    /// Largest |xi - xi_ref| per axis \[m\].
    pub max_cp_error_m: [f64; 2],
    /// Largest |adjusted - reference| of a foothold per axis \[m\].
    pub footstep_adjustment_max_m: [f64; 2],
    /// Every foothold.
    pub footholds: Vec<FootholdReport>,
    /// Pushes.
    pub pushes: Vec<PushReport>,
    /// Wall time of `PatternGenerator::tick` (both axes' QP build and solve) \[us\].
    pub mpc_solve_us: Percentiles,
    /// Ticks whose QP failed.
    pub qp_failures: u64,
    /// Ticks that reused the last plan.
    pub fallback_last_plan: u64,
    /// Ticks that used the nominal plan.
    pub fallback_nominal: u64,
    /// Solver iterations per solve (active-set changes or interior-point steps), (median, max).
    pub qp_iterations: (u32, u32),
    /// What the MPC's inner boxes left of the ZMP regions over the horizon (their share of the
    /// regions' area, [`capstep_common::pattern::TickOutput::region_share`]), the smallest of a
    /// tick and the mean over the ticks: the cost of solving in the support's frame while the
    /// feet turn (1 walking straight).
    pub region_share_min: f64,
    /// The mean.
    pub region_share_mean: f64,
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct Run {
    /// The time series, one row per tick.
    pub rows: Vec<Row>,
    /// Wall time of each tick's `PatternGenerator::tick` \[us\].
    pub tick_us: Vec<f64>,
    /// The summary.
    pub summary: Summary,
}

/// Called after each tick with its index, time, the generator and its output (for `--dump-qp`).
pub type Observer<'a> =
    dyn FnMut(u64, f64, &PatternGenerator, &TickOutput) -> Result<(), String> + 'a;

/// The soles under the robot at `t` as one box along the axes of the frame of heading `yaw`
/// (per axis, lowest and highest): each sole (half extents `half`) by the box of its corners in
/// that frame, exact for a sole of that heading. With `yaw` the support's, it is the support in
/// the frame the MPC solves in; with 0, the support's extent in the world's axes (the plots').
pub fn support_box(plan: &FootstepPlan, t: f64, yaw: f64, half: [f64; 2]) -> [(f64, f64); 2] {
    let (idx, count) = plan.stance(t);
    let mut b = [(f64::INFINITY, f64::NEG_INFINITY); 2];
    for &j in &idx[..count] {
        let f = &plan.footholds()[j];
        let p = unrotate(yaw, f.position());
        let extent = outer_box(half, angle_diff(f.yaw, yaw));
        for a in 0..2 {
            b[a] = (b[a].0.min(p[a] - extent[a]), b[a].1.max(p[a] + extent[a]));
        }
    }
    b
}

/// Runs `scenario`; `observer` sees every tick.
pub fn run(scenario: &Scenario, mut observer: Option<&mut Observer<'_>>) -> Result<Run, RunError> {
    let p = scenario.params;
    let period = p.timing.control_period_s;
    let substeps = (period / PLANT_STEP_S).round() as usize;
    if substeps == 0 || ((substeps as f64) * PLANT_STEP_S - period).abs() > 1e-12 {
        return Err(RunError::Period(period));
    }
    let mut pg = PatternGenerator::new(&p, &scenario.walk)?;
    if let Some(v) = scenario.velocity {
        let walk = capstep_common::footstep::Walk::Velocity(v);
        pg = PatternGenerator::from_stance(&p, &walk, pg.final_stance())?;
    }
    let omega = p.model.omega();
    let start = pg.footsteps().zmp_ref(0.0, Axis::X);
    let start_y = pg.footsteps().zmp_ref(0.0, Axis::Y);
    let mut plant = [
        LipmPlant::new(start, omega, p.model.mass_kg),
        LipmPlant::new(start_y, omega, p.model.mass_kg),
    ];
    let half_region = 0.5 * p.mpc.zmp_region_length_m;
    let ticks = (scenario.duration_s / period).round() as u64;
    let mut rows = Vec::with_capacity(ticks as usize);
    let mut solve_us = Vec::with_capacity(ticks as usize);
    let mut iters = Vec::with_capacity(2 * ticks as usize);
    let mut max_zmp_violation: f64 = 0.0;
    let mut max_support_violation: f64 = 0.0;
    let mut max_des_outside: f64 = 0.0;
    let mut max_cp_error = [0.0f64; 2];
    let (mut share_min, mut share_sum) = (1.0f64, 0.0);
    let mut fell_at = None;
    let mut ran = 0;

    for k in 0..ticks {
        let t = k as f64 * period;
        if fell_at.is_some_and(|tf: f64| t > tf + AFTER_FALL_S) {
            break;
        }
        ran = k + 1;
        let est = ComEstimate {
            pos: [plant[0].pos, plant[1].pos],
            vel: [plant[0].vel, plant[1].vel],
        };
        let clock = Instant::now();
        let out = pg.tick(t, &est, scenario.zmp_offset(t))?;
        solve_us.push(clock.elapsed().as_secs_f64() * 1e6);
        share_min = share_min.min(out.region_share);
        share_sum += out.region_share;
        if out.source == PlanSource::Solved {
            iters.extend(out.iterations);
        }
        if let Some(obs) = observer.as_mut() {
            obs(k, t, &pg, &out).map_err(RunError::Observer)?;
        }

        let plan = pg.footsteps();
        let mut row = Row {
            t,
            com: est.pos,
            com_vel: est.vel,
            left: out.feet[0].pos,
            right: out.feet[1].pos,
            push: scenario.push_force(t),
            source: out.source,
            ..Row::default()
        };
        // The checks and the plant's ZMP limits hold in the support's frame, the MPC's, where
        // the soles are boxes (the LIPM is the same along any horizontal axes); with no yaw it
        // is the world's, bit for bit.
        let yaw = out.frame_yaw;
        let half = [p.foot.half_extent(Axis::X), p.foot.half_extent(Axis::Y)];
        let world_box = support_box(plan, t, 0.0, half);
        let frame_box = support_box(plan, t, yaw, half);
        let cp = unrotate(yaw, [out.axes[0].cp, out.axes[1].cp]);
        for axis in Axis::BOTH {
            let a = axis.index();
            let r = &out.axes[a];
            row.cp[a] = r.cp;
            row.cp_ref[a] = r.cp_ref;
            row.cp_error[a] = r.cp_error;
            row.dz[a] = r.dz;
            row.zmp_ref[a] = r.zmp_ref;
            row.zmp_des[a] = r.zmp_des;
            row.zmp[a] = r.zmp_cmd;
            row.region_lo[a] = r.region.0;
            row.region_hi[a] = r.region.1;
            row.support_lo[a] = world_box[a].0;
            row.support_hi[a] = world_box[a].1;
            max_cp_error[a] = max_cp_error[a].max((r.cp - r.cp_ref).abs());
            if fell_at.is_none() && !axis_capturable(&pg, t, axis, yaw, cp[a], frame_box[a]) {
                fell_at = Some(t);
            }
        }
        rows.push(row);

        let both = |f: &dyn Fn(Axis) -> f64| unrotate(yaw, [f(Axis::X), f(Axis::Y)]);
        // eq. 20's shift, in the frame.
        let dz = both(&|axis| out.axes[axis.index()].dz);
        // The ZMP the plant realises at `t`, in the frame: the plan's, moved by what of the
        // desired ZMP lies beyond the region about the reference, within the soles.
        let robot = |t: f64| -> [f64; 2] {
            let z = both(&|axis| out.plan.sample(axis, t).zmp);
            match scenario.plant.zmp {
                PlantZmp::Pattern => z,
                PlantZmp::Stabilizer => {
                    let c = both(&|axis| plan.zmp_ref(t, axis));
                    let b = support_box(plan, t, yaw, half);
                    [0, 1].map(|a| {
                        let z_des = c[a] + dz[a];
                        let excess = z_des - z_des.clamp(c[a] - half_region, c[a] + half_region);
                        (z[a] + excess).clamp(b[a].0, b[a].1)
                    })
                }
            }
        };
        // The plant runs for one period; the ZMPs are checked every plant step.
        for s in 0..substeps {
            let ts = t + s as f64 * PLANT_STEP_S;
            let force = scenario.push_force(ts);
            let z = both(&|axis| out.plan.sample(axis, ts).zmp);
            let c = both(&|axis| plan.zmp_ref(ts, axis));
            let b = support_box(plan, ts, yaw, half);
            for a in 0..2 {
                max_zmp_violation = max_zmp_violation.max((z[a] - c[a]).abs() - half_region);
                max_support_violation = max_support_violation.max(b[a].0 - z[a]).max(z[a] - b[a].1);
                let z_des = c[a] + dz[a];
                max_des_outside = max_des_outside.max(b[a].0 - z_des).max(z_des - b[a].1);
            }
            let z_robot = rotate(yaw, robot(ts));
            for axis in Axis::BOTH {
                let a = axis.index();
                plant[a].step(
                    PLANT_STEP_S,
                    |tau| rotate(yaw, robot(ts + tau))[a],
                    force[a],
                );
                if s == 0
                    && let Some(r) = rows.last_mut()
                {
                    r.plant_zmp[a] = z_robot[a];
                }
            }
        }
    }

    let plan = pg.footsteps();
    let footholds: Vec<FootholdReport> = plan
        .footholds()
        .iter()
        .enumerate()
        .map(|(j, f)| FootholdReport {
            index: j,
            side: f.side,
            reference: f.reference,
            adjusted: pg.target(j),
            touchdown_s: plan.touchdown_time(j),
        })
        .collect();
    let mut adj = [0.0f64; 2];
    for f in &footholds {
        for a in 0..2 {
            adj[a] = adj[a].max((f.adjusted[a] - f.reference[a]).abs());
        }
    }
    let pushes = scenario
        .disturbances
        .iter()
        .filter_map(|d| match *d {
            Disturbance::Push {
                force_n,
                start_s,
                duration_s,
            } => Some(PushReport {
                start_s,
                duration_s,
                impulse_ns: [force_n[0] * duration_s, force_n[1] * duration_s],
            }),
            Disturbance::ZmpOffset { .. } => None,
        })
        .collect();
    let c = pg.counters();
    let it = Percentiles::of(&mut iters.iter().map(|&v| f64::from(v)).collect::<Vec<_>>());
    let summary = Summary {
        scenario: scenario.name.clone(),
        fell: fell_at.is_some(),
        fell_at_s: fell_at,
        simulated_s: ran as f64 * period,
        ticks: c.ticks,
        max_zmp_violation_m: max_zmp_violation.max(0.0),
        max_support_violation_m: max_support_violation.max(0.0),
        max_zmp_des_outside_soles_m: max_des_outside.max(0.0),
        max_cp_error_m: max_cp_error,
        footstep_adjustment_max_m: adj,
        footholds,
        pushes,
        mpc_solve_us: Percentiles::of(&mut solve_us.clone()),
        qp_failures: c.qp_failures,
        fallback_last_plan: c.fallback_last_plan,
        fallback_nominal: c.fallback_nominal,
        qp_iterations: (it.median as u32, it.max as u32),
        region_share_min: share_min,
        region_share_mean: share_sum / ran.max(1) as f64,
    };
    Ok(Run {
        rows,
        tick_us: solve_us,
        summary,
    })
}

/// The capturability test of one axis of the frame of heading `yaw` at `t`, where `cp` and
/// `support` are given (see the module documentation).
fn axis_capturable(
    pg: &PatternGenerator,
    t: f64,
    axis: Axis,
    yaw: f64,
    cp: f64,
    support: (f64, f64),
) -> bool {
    let p = pg.params();
    let plan = pg.footsteps();
    let next = plan.next_touchdown(t);
    let n = plan.footholds().len();
    let a = axis.index();
    let lim = p.step_limits;
    let situation = AxisSituation {
        cp,
        support,
        sole_half: p.foot.half_extent(axis),
        time_to_touchdown: plan.touchdown_time(next).map(|t1| t1 - t),
        steps_left: n - next,
        step_period: p.timing.step_period_s(),
        predecessor: if next < n {
            unrotate(yaw, plan.footholds()[next - 1].position())[a]
        } else {
            0.0
        },
    };
    let reach = |k: usize, prev: f64| match axis {
        Axis::X => (prev + lim.sagittal_min_m, prev + lim.sagittal_max_m),
        Axis::Y => {
            let sign = plan
                .footholds()
                .get(next + k)
                .map_or(1.0, |f| f.side.lateral_sign());
            (
                prev + sign * lim.lateral_min_m,
                prev + sign * lim.lateral_max_m,
            )
        }
    };
    capturable(&situation, p.model.omega(), reach)
}

/// One line of `--dump-qp`: the QP of one axis at one tick, as dense data.
#[derive(Debug, Serialize)]
pub struct QpDumpLine<'a> {
    /// Tick index.
    pub tick: u64,
    /// Time \[s\].
    pub t: f64,
    /// "x" or "y".
    pub axis: &'static str,
    /// Number of ZMP samples N; the first N variables are Z, the rest dF.
    pub horizon: usize,
    /// The problem `min 1/2 v'Hv + f'v  s.t.  A v <= b` (eq. 11-14, 23).
    #[serde(flatten)]
    pub qp: &'a capstep_common::mpc::DenseQp,
    /// The solver that produced `solution` (`active-set` or `clarabel`).
    pub solver: &'static str,
    /// The solver's primal solution v.
    pub solution: &'a [f64],
    /// The solver's multipliers of the rows of A (for checking the KKT conditions).
    pub multipliers: &'a [f64],
    /// How the tick's plan was obtained.
    pub status: &'a str,
}

/// Writes the tick's two QPs as JSON lines to `w`.
pub fn dump_qp(
    w: &mut impl Write,
    tick: u64,
    t: f64,
    pg: &PatternGenerator,
    source: PlanSource,
) -> std::io::Result<()> {
    let source = format!("{source:?}");
    let qps = pg.dense_problems();
    let sols = pg.raw_solutions();
    for axis in Axis::BOTH {
        let a = axis.index();
        let line = QpDumpLine {
            tick,
            t,
            axis: axis.name(),
            horizon: pg.params().mpc.horizon_steps,
            qp: &qps[a],
            solver: pg.params().mpc.solver.name(),
            solution: &sols[a].0,
            multipliers: &sols[a].1,
            status: &source,
        };
        serde_json::to_writer(&mut *w, &line)?;
        writeln!(w)?;
    }
    Ok(())
}
