//! `capstep run --lockstep` / `--single-process`: the whole stack in one process, as nodes under
//! the lockstep driver, recorded to MCAP.
//!
//! Each 1 ms tick: can-io and the simulated robot read their in-process CAN channels (can-io sends
//! the sync; the robot latches the commands, steps the physics and answers with the devices'
//! frames; can-io publishes the samples), then the estimator, the controller (pattern-gen, wbik,
//! servo) or the script, can-io (which sends the command) and the recorder step. In lockstep mode
//! the ticks run back to back in one thread, so a scenario gives the same log bit for bit on
//! every run; in realtime mode each tick starts at its deadline on the wall clock.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use capstep_bus::Periodic;
use capstep_can::CanError;
use capstep_can::local_bus::{LocalCan, LocalChannel};
use capstep_can_io::CanIoNode;
use capstep_estimator::{EstimatorNode, EstimatorParams};
use capstep_msg::topics::{
    CAN_STATUS, PLAN_PATTERN, SENSORS_FT, SENSORS_IMU, SENSORS_JOINTS, SIM_TRUTH, STATE_ESTIMATE,
};
use capstep_node::lockstep::{Lockstep, NodeId};
use capstep_node::{Context, Input, Node, Ports, StepError};
use capstep_pattern_gen::PatternGenNode;
use capstep_recorder::RecorderNode;
use capstep_robot::RobotModel;
use capstep_servo::ServoNode;
use capstep_sim::node::{SimError, SimNode};
use capstep_sim::scenario::Driver;
pub use capstep_sim::scenario::{Faults, SimScenario};
use capstep_sim::script::{Script, ScriptNode};
use capstep_wbik::WbikNode;
use serde::{Deserialize, Serialize};

use capstep_common::lipm::capture_point;
use capstep_common::qp::QpStatus;
use capstep_common::stats::Percentiles;

use super::outcome::{EstimatorAccuracy, Outcome, RunSamples, TouchdownErrors, touchdown_errors};

/// How to run.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Back-to-back ticks, deterministic (true) or paced by the wall clock (false).
    pub lockstep: bool,
    /// Output directory (`run.mcap`, `summary.json`, the plots).
    pub out: PathBuf,
    /// Whether to record the run to `run.mcap` (a sweep that only needs the summary records
    /// nothing: the summary and the plots come from what the run collects).
    pub log: bool,
    /// Whether to draw the plots of a walking run into the output directory.
    pub plots: bool,
    /// Where to write every QP of the pattern generator (`--dump-qp`, see
    /// [`crate::runs::offline::QpDumpLine`]).
    pub dump_qp: Option<PathBuf>,
}

/// Why a run could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum SimRunError {
    /// The simulated robot.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// can-io.
    #[error(transparent)]
    CanIo(#[from] capstep_can_io::CanIoError),
    /// The virtual bus.
    #[error(transparent)]
    Can(#[from] CanError),
    /// The script's postures.
    #[error("script: {0}")]
    Script(#[from] capstep_robot::LegIkError),
    /// The robot model.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
    /// The whole-body IK.
    #[error("wbik: {0}")]
    Wbik(#[from] capstep_wbik::WbikError),
    /// pattern-gen refused the scenario's walk or parameters.
    #[error("pattern-gen: {0}")]
    Pattern(#[from] capstep_common::pattern::PatternError),
    /// The lockstep driver could not connect a node.
    #[error("lockstep: {0}")]
    Lockstep(#[from] capstep_node::lockstep::LockstepError),
    /// Writing the outputs.
    #[error("{path}: {message}")]
    Output {
        /// File.
        path: String,
        /// What failed.
        message: String,
    },
}

/// What `summary.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SimSummary {
    /// Scenario name.
    pub scenario: String,
    /// "lockstep", "realtime" (one process) or "process-group".
    pub mode: String,
    /// Whether the robot fell (pelvis below [`super::outcome::FALL_PELVIS_HEIGHT_M`], or anything but the
    /// soles touching the ground).
    pub fell: bool,
    /// When \[s\].
    pub fell_at_s: Option<f64>,
    /// Simulated time \[s\].
    pub simulated_s: f64,
    /// Ticks run.
    pub ticks: u64,
    /// Mean of the vertical ground force on both soles over the last second \[N\].
    pub contact_force_sum_n: f64,
    /// The robot's weight m g \[N\].
    pub weight_n: f64,
    /// Simulated time over wall time.
    pub sim_realtime_factor: f64,
    /// Frames can-io refused (unknown id, wrong length, out of range).
    pub can_frames_rejected: u64,
    /// Expected frames that did not arrive in their tick.
    pub can_frames_missing: u64,
    /// Gaps in the devices' rolling counters.
    pub can_counter_gaps: u64,
    /// Servo commands can-io sent in the tick they were computed for, answering that tick's
    /// sensor frames, and those it sent a tick or more later (process groups; 0 in one process).
    pub can_commands_on_time_late: [u64; 2],
    /// Ticks without a complete joint / IMU / F/T sample.
    pub sample_gaps: [u64; 3],
    /// Highest sole height of the right and left foot \[m\].
    pub max_sole_height_m: [f64; 2],
    /// Impulse of each push [N s].
    pub push_impulses_ns: Vec<f64>,
    /// Time of one tick in one process, every node's read phase and step \[us\].
    pub tick_us: Percentiles,
    /// Load of each CAN channel at the DBC's cycle times.
    pub bus_load: BTreeMap<String, f64>,
    /// The estimator against the ground truth.
    pub estimator: EstimatorAccuracy,
    /// Lift-offs of either foot (a sole's load falling below 2 % of m g after it carried 20 %).
    pub steps_taken: u64,
    /// Largest horizontal distance of the true capture point from the soles' mid-point \[m\].
    pub max_cp_offset_m: f64,
    /// Largest filtered capture-point error the pattern generator acted on, |measured -
    /// reference| (eq. 19), over the plans of the run \[m\] (walking scenarios; 0 otherwise).
    pub max_cp_error_m: f64,
    /// Largest footstep adjustment |dF| (eq. 11) of the next movable foothold over the plans of
    /// the run \[m\].
    pub footstep_adjustment_max_m: f64,
    /// Where the feet landed against where the plans put them (walking scenarios).
    pub touchdown_error: TouchdownErrors,
    /// Compute time of the pattern generator per 200 Hz tick (CP control and both QPs) \[us\].
    pub mpc_tick_us: Percentiles,
    /// The QP solver named by the plans (`active-set`, `clarabel`; empty without plans).
    pub mpc_solver: String,
    /// Plans that are not a fresh solve (the last plan reused, or the nominal plan).
    pub mpc_fallback_plans: u64,
    /// Solves that ran out of their wall-time bound (`mpc.solver_time_limit_s`).
    pub mpc_time_limits: u64,
    /// Walk requests pattern-gen refused (each also said in the log).
    pub walk_requests_refused: u64,
    /// Velocity commands that lapsed unrenewed after `drive.command_timeout_s`, stopping the
    /// robot.
    pub velocity_commands_timed_out: u64,
    /// Period of the servo's 1 kHz loop \[us\] (process groups; zero counts in one process).
    pub servo_period_us: Percentiles,
    /// 1 kHz ticks the servo's loop missed (process groups; in one process paced by the wall
    /// clock, the periods its loop skipped; 0 in lockstep).
    pub servo_missed_ticks: u64,
    /// Share of the machine's CPU time its hypervisor took while a process group ran (the
    /// launch's `steal`; 0 in one process): time in which no real-time loop could run.
    #[serde(default)]
    pub machine_steal: f64,
    /// From an ankle F/T sample's stamp to the stamp of the first servo command following
    /// targets computed from it \[us\] (process groups; zero counts in one process, where no time
    /// passes within a tick): [`crate::replay::ft_to_command_us`].
    pub ft_to_command_us: Percentiles,
    /// Compute time of the controller's nodes per call \[us\] (walking scenarios; zero counts
    /// otherwise): the estimator and whole-body IK every tick, the pattern generator (CP control
    /// and both MPC QPs) every 5 ms.
    pub controller_us: ControllerTiming,
}

/// What the pattern generator's plans in a log say about a walk.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlanMetrics {
    /// Largest |filtered CP error| \[m\].
    pub max_cp_error_m: f64,
    /// Largest |dF| of the next movable foothold \[m\].
    pub footstep_adjustment_max_m: f64,
    /// Number of plans.
    pub plans: usize,
    /// The solver the plans name.
    pub solver: &'static str,
    /// Plans that reused the last plan or fell back to the nominal one.
    pub fallback_plans: u64,
    /// Axis solves stopped by the time bound.
    pub time_limits: u64,
    /// The true touchdowns against the planned ones.
    pub touchdowns: TouchdownErrors,
    /// Walk requests pattern-gen refused, over its restarts.
    pub walks_refused: u64,
    /// Velocity commands that lapsed unrenewed, over its restarts.
    pub commands_timed_out: u64,
}

/// The total of a counter that each run of a process starts from 0, from its samples in order:
/// where it drops, a new run began, and the last run's count is kept.
fn over_restarts(counts: impl IntoIterator<Item = u64>) -> u64 {
    let (done, last) = counts.into_iter().fold((0u64, 0u64), |(done, last), c| {
        if c < last {
            (done + last, c)
        } else {
            (done, c)
        }
    });
    done + last
}

impl PlanMetrics {
    /// From a run's plans, and its ground truth for the touchdowns before `until_s` (a robot of
    /// weight `weight_n`).
    pub fn of(samples: &RunSamples, weight_n: f64, until_s: f64) -> Self {
        let plans = &samples.plans;
        let touchdowns = touchdown_errors(plans, &samples.truth, weight_n, until_s);
        let norm = |v: [f64; 2]| v[0].hypot(v[1]);
        plans.iter().fold(
            Self {
                plans: plans.len(),
                touchdowns,
                walks_refused: over_restarts(plans.iter().map(|p| p.walks_refused)),
                commands_timed_out: over_restarts(plans.iter().map(|p| p.commands_timed_out)),
                ..Self::default()
            },
            |m, p| Self {
                solver: capstep_pattern_gen::solver_kind(p.solver).name(),
                fallback_plans: m.fallback_plans + u64::from(p.source != 0),
                time_limits: m.time_limits
                    + p.qp_status
                        .iter()
                        .filter(|&&s| s == QpStatus::TimeLimit.code())
                        .count() as u64,
                max_cp_error_m: m.max_cp_error_m.max(norm(p.cp_error)),
                footstep_adjustment_max_m: m.footstep_adjustment_max_m.max(norm(p.foothold_shift)),
                ..m
            },
        )
    }
}

/// Compute time of the 1 kHz controller nodes in a single-process run.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct ControllerTiming {
    /// State estimator, per tick.
    pub estimator: Percentiles,
    /// Whole-body IK, per tick.
    pub wbik: Percentiles,
    /// Servo decision, per tick.
    pub servo: Percentiles,
}

/// The robot's CAN channels and their loads (`common/can`'s DBC and bus layout).
///
/// # Errors
/// The built-in DBC or layout is invalid.
pub fn bus_layout() -> Result<capstep_can::load::Layout, SimRunError> {
    let dbc = capstep_can::dbc::Dbc::parse(capstep_can::ROBOT_DBC)
        .map_err(capstep_sim::node::SimError::from)?;
    Ok(capstep_can::load::Layout::robot(&dbc).map_err(capstep_sim::node::SimError::from)?)
}

/// A finished run.
#[derive(Debug)]
pub struct SimRun {
    /// The summary (also written to `summary.json`).
    pub summary: SimSummary,
    /// The log's path, if the run was recorded ([`SimOptions::log`]).
    pub mcap: Option<PathBuf>,
}

/// The estimator of a run: the node itself, or (`[ideal] state`) the node wrapped so that what
/// it publishes is the simulator's truth.
enum Estimation {
    Real(NodeId<EstimatorNode>),
    Ideal(NodeId<IdealEstimator>),
}

/// The walking controller's nodes, stepped by the lockstep driver in data-flow order: the
/// pattern generator every 5 ms, the whole-body IK and the servo every tick.
struct Controller {
    pattern: NodeId<PatternGenNode>,
    wbik: NodeId<WbikNode>,
    servo: NodeId<ServoNode>,
}

enum Drive {
    /// The scenario's script in the servo's place.
    Script,
    Controller(Controller),
}

fn output_err(path: &Path, e: impl std::fmt::Display) -> SimRunError {
    SimRunError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// The joints' limits for the servo; `ideal_speed` (`[ideal] servo_speed`) lifts the speed limit
/// (a joint then moves a metre of angle per millisecond: any decided position in one tick).
fn servo_limits(model: &RobotModel, ideal_speed: bool) -> Vec<capstep_common::servo::JointLimit> {
    let mut limits = capstep_servo::joint_limits(model);
    if ideal_speed {
        for l in &mut limits {
            l.velocity = 1000.0;
        }
    }
    limits
}

/// The simulator's truth as a state estimate (`[ideal] state`): CoM, its velocity and capture
/// point (eq. 15, omega from the true CoM height), the soles (left, right) and their contacts (a
/// sole carrying a tenth of the weight `weight_n`), with the estimate's provenance kept.
fn ideal_estimate(
    estimate: &capstep_msg::StateEstimate,
    truth: &capstep_msg::types::SimTruth,
    weight_n: f64,
    gravity: f64,
) -> capstep_msg::StateEstimate {
    let omega = (gravity / truth.com[2].max(0.1)).sqrt();
    let sole = |k: usize| {
        [
            truth.sole_position[3 * k],
            truth.sole_position[3 * k + 1],
            truth.sole_position[3 * k + 2],
        ]
    };
    let loaded = |k: usize| truth.sole_force[3 * k + 2] > 0.1 * weight_n;
    capstep_msg::StateEstimate {
        base_orientation: truth.base_orientation,
        com_pos: truth.com,
        com_vel: truth.com_velocity,
        cp: [0, 1].map(|a| capture_point(truth.com[a], truth.com_velocity[a], omega)),
        // The truth lists the right sole first, an estimate the left.
        contact: [loaded(1), loaded(0)],
        feet: [sole(1), sole(0)],
        base_pos: truth.base_position,
        ..*estimate
    }
}

/// The estimator whose published estimate is the simulator's truth (`[ideal] state`, one process
/// only); the estimator's own estimate is kept for the accuracy summary.
struct IdealEstimator {
    inner: EstimatorNode,
    scratch: capstep_estimator::node::EstimatorOutputs,
    weight_n: f64,
    gravity: f64,
    /// The estimator's own estimate of the last step.
    real: Option<capstep_msg::StateEstimate>,
}

/// The ideal estimator's inputs: the estimator's, and the truth.
#[derive(Debug)]
struct IdealInputs {
    estimator: capstep_estimator::node::EstimatorInputs,
    truth: Input<capstep_msg::types::SimTruth>,
}

impl Ports for IdealInputs {
    fn visit<V: capstep_node::PortVisitor>(&mut self, v: &mut V) {
        self.estimator.visit(v);
        capstep_node::Port::accept(&mut self.truth, v);
    }
    fn read<V: capstep_node::PortReader>(&self, v: &mut V) {
        self.estimator.read(v);
        capstep_node::Port::show(&self.truth, v);
    }
}

impl Node for IdealEstimator {
    type Inputs = IdealInputs;
    type Outputs = capstep_estimator::node::EstimatorOutputs;

    fn name(&self) -> &'static str {
        "estimator"
    }

    fn ports(&self) -> (IdealInputs, Self::Outputs) {
        let (estimator, outputs) = self.inner.ports();
        (
            IdealInputs {
                estimator,
                truth: Input::new(&SIM_TRUTH).latest_only(),
            },
            outputs,
        )
    }

    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &IdealInputs,
        out: &mut Self::Outputs,
    ) -> Result<(), StepError> {
        self.inner.step(ctx, &inputs.estimator, &mut self.scratch)?;
        for (_, e) in self.scratch.estimate.drain(ctx.tick) {
            self.real = Some(e);
            if let Some(truth) = inputs.truth.latest() {
                out.estimate
                    .push(ideal_estimate(&e, truth, self.weight_n, self.gravity));
            }
        }
        Ok(())
    }
}

/// Writes what the lockstep run published in a tick to the log, topic by topic of the table.
/// Runs `scenario`.
///
/// # Errors
/// [`SimRunError`] when the robot, the bus or the outputs cannot be set up or written.
pub fn run_sim(scenario: &SimScenario, options: &SimOptions) -> Result<SimRun, SimRunError> {
    let model = RobotModel::builtin()?;
    let names: Vec<&str> = model.joints().map(|j| j.name.as_str()).collect();
    // Both ends of the CAN bus in this process: each channel an in-process one, with the
    // shared-memory bus's semantics (what one node sends the other receives, in order; a full
    // queue drops its oldest frame) and no iceoryx2 sample per frame.
    let layout = bus_layout()?;
    let mut sim_side: Vec<LocalCan> = Vec::new();
    let mut io_side: Vec<LocalCan> = Vec::new();
    for c in &layout.channels {
        let channel = LocalChannel::new(&c.name);
        sim_side.push(channel.join());
        io_side.push(channel.join());
    }
    let weight = model.total_mass() * 9.81;
    let estimator = EstimatorNode::new(&model, EstimatorParams::for_walking(&scenario.walking))
        .map_err(|e| SimRunError::Output {
            path: "estimator".into(),
            message: e.to_string(),
        })?;
    // The nodes run by the lockstep driver, in data-flow order. can-io and the simulated robot
    // read their channels first in each tick (the sync, the devices' answers: the sensors'
    // topics), then every node steps; can-io's step sends the servo's (or the script's) command,
    // which the drives latch for the next tick.
    let mut ls = Lockstep::new(true);
    let walking = matches!(scenario.driver, Driver::Walk(_));
    let estimation = if walking && scenario.ideal.state {
        let (_, scratch) = estimator.ports();
        Estimation::Ideal(ls.add(IdealEstimator {
            inner: estimator,
            scratch,
            weight_n: weight,
            gravity: scenario.walking.model.gravity_mps2,
            real: None,
        })?)
    } else {
        Estimation::Real(ls.add(estimator)?)
    };
    let driver = match scenario.driver {
        Driver::Script(config) => {
            ls.add(ScriptNode::new(Script::new(
                &model,
                config,
                scenario.initial.com_height_m,
                scenario.initial.half_width_m,
            )?))?;
            Drive::Script
        }
        Driver::Walk(walk) => Drive::Controller(Controller {
            pattern: ls.add(PatternGenNode::with_params(&scenario.walking, &walk)?)?,
            wbik: ls.add(WbikNode::from_params(&model, &scenario.walking)?)?,
            servo: ls.add(ServoNode::new(servo_limits(
                &model,
                scenario.ideal.servo_speed,
            )))?,
        }),
    };
    ls.add(CanIoNode::new(&names, Box::new(io_side))?)?;
    ls.add(SimNode::new(&model, scenario, Box::new(sim_side))?)?;

    std::fs::create_dir_all(&options.out).map_err(|e| output_err(&options.out, e))?;
    let mut dump = match &options.dump_qp {
        Some(p) => Some((
            crate::runs::output::create(p).map_err(|e| output_err(p, e))?,
            p.as_path(),
        )),
        None => None,
    };
    let mcap_path = options.out.join("run.mcap");
    let recorder = if options.log {
        let file = std::fs::File::create(&mcap_path).map_err(|e| output_err(&mcap_path, e))?;
        let mut meta = BTreeMap::new();
        meta.insert("scenario".to_string(), scenario.text.clone());
        meta.insert("sim_params".to_string(), format!("{:?}", scenario.params));
        meta.insert(
            "mode".to_string(),
            if options.lockstep {
                "lockstep"
            } else {
                "realtime"
            }
            .into(),
        );
        meta.insert(
            crate::replay::WALKING_PARAMS_KEY.to_string(),
            scenario.walking.to_toml_string(),
        );
        meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").into());
        // Last, so that it records each tick after every node stepped.
        Some(
            ls.add(
                RecorderNode::new(
                    std::io::BufWriter::new(file),
                    &meta,
                    capstep_record::TimeBase::LOCKSTEP,
                )
                .map_err(|e| output_err(&mcap_path, e))?
                // The compression on the other core, not in the loop's thread.
                .on_worker(),
            )?,
        )
    } else {
        None
    };
    let mut s_estimate = ls.subscriber(&STATE_ESTIMATE, None)?;
    // Every estimate published, for the plots (an ideal estimator's run plots what it published).
    let mut s_estimate_all = ls.subscriber(&STATE_ESTIMATE, None)?;
    let mut s_plan = ls.subscriber(&PLAN_PATTERN, None)?;
    let mut s_truth = ls.subscriber(&SIM_TRUTH, None)?;
    let mut s_joints = ls.subscriber(&SENSORS_JOINTS, None)?;
    let mut s_imu = ls.subscriber(&SENSORS_IMU, None)?;
    let mut s_ft = ls.subscriber(&SENSORS_FT, None)?;
    let mut s_status = ls.subscriber(&CAN_STATUS, None)?;

    let ticks = (scenario.duration_s * 1000.0).round() as u64;
    let mut tick_us = Vec::with_capacity(ticks as usize);
    let mut load = Vec::new();
    let mut gaps = [0u64; 3];
    let mut outcome = Outcome::new(weight, scenario.initial.com_height_m);
    // Sized up front: growing vectors of whole samples copied them again and again.
    let mut samples = RunSamples::with_capacity(ticks as usize);
    let mut last_status = capstep_msg::CanStatus::default();
    let mut periodic = (!options.lockstep).then(|| Periodic::new(Duration::from_millis(1)));
    let started = Instant::now();
    let n = names.len();
    for tick in 0..ticks {
        if let Some(p) = periodic.as_mut() {
            p.wait();
        }
        let t0 = Instant::now();
        ls.step(tick);
        tick_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let Some(truth) = ls.latest(&mut s_truth, tick) else {
            return Err(output_err(
                Path::new("sim/truth"),
                format!("the simulated robot did not run tick {tick}"),
            ));
        };
        let joints = ls.latest(&mut s_joints, tick);
        gaps[0] += u64::from(!joints.is_some_and(|j| j.fresh[..n].iter().all(|&f| f)));
        gaps[1] += u64::from(ls.latest(&mut s_imu, tick).is_none());
        gaps[2] += u64::from(ls.latest(&mut s_ft, tick).is_none());
        if let Some(s) = ls.latest(&mut s_status, tick) {
            last_status = s;
        }
        let estimate = match &estimation {
            Estimation::Real(_) => ls.latest(&mut s_estimate, tick),
            Estimation::Ideal(id) => ls.node(id).real,
        };
        if let Some(e) = &estimate {
            outcome.add_estimate(e, &truth);
        }
        if let Some(e) = ls.latest(&mut s_estimate_all, tick) {
            samples.estimates.push(e);
        }
        let plan = ls.latest(&mut s_plan, tick);
        if let Some(p) = plan {
            samples.plans.push(p);
        }
        if let (Drive::Controller(c), Some((w, path))) = (&driver, dump.as_mut())
            && let Some(p) = plan
        {
            let pattern = ls.node(&c.pattern);
            crate::runs::offline::dump_qp(
                w,
                tick / pattern.period_ticks(),
                tick as f64 * 1e-3,
                pattern.generator(),
                capstep_pattern_gen::plan_source(p.source),
            )
            .map_err(|e| output_err(path, e))?;
        }
        outcome.add_truth(&truth);
        samples.truth.push(truth);
        if tick + 1000 >= ticks {
            load.push(truth.sole_force[2] + truth.sole_force[5]);
        }
    }
    // The loop's time: closing the log (its last chunk, its summary) is not part of it.
    let wall = started.elapsed().as_secs_f64();
    ls.finish();
    if let Some(recorder) = &recorder
        && let Some(Err(e)) = ls.node_mut(recorder).take_closed()
    {
        return Err(output_err(&mcap_path, e));
    }
    if let Some((mut w, p)) = dump {
        std::io::Write::flush(&mut w).map_err(|e| output_err(p, e))?;
    }
    let s = last_status;
    let summary = SimSummary {
        scenario: scenario.name.clone(),
        mode: if options.lockstep {
            "lockstep"
        } else {
            "realtime"
        }
        .into(),
        fell: outcome.fell_at_s.is_some(),
        fell_at_s: outcome.fell_at_s,
        simulated_s: ticks as f64 * 1e-3,
        ticks,
        contact_force_sum_n: if load.is_empty() {
            0.0
        } else {
            load.iter().sum::<f64>() / load.len() as f64
        },
        weight_n: weight,
        sim_realtime_factor: ticks as f64 * 1e-3 / wall.max(1e-9),
        can_frames_rejected: s.unknown_id + s.wrong_length + s.out_of_range,
        can_frames_missing: s.missing,
        can_counter_gaps: s.counter_gaps,
        can_commands_on_time_late: [0, 0],
        sample_gaps: gaps,
        max_sole_height_m: outcome.max_sole_height_m,
        push_impulses_ns: scenario.events.impulses(),
        tick_us: Percentiles::of(&mut tick_us),
        bus_load: layout
            .loads
            .iter()
            .map(|l| (l.name.clone(), l.load))
            .collect(),
        estimator: outcome.accuracy(),
        steps_taken: outcome.steps_taken,
        max_cp_offset_m: outcome.max_cp_offset_m,
        max_cp_error_m: 0.0,
        footstep_adjustment_max_m: 0.0,
        touchdown_error: TouchdownErrors::default(),
        mpc_tick_us: match &driver {
            Drive::Controller(c) => Percentiles::of(&mut ls.step_times_us(&c.pattern).to_vec()),
            Drive::Script => Percentiles::default(),
        },
        mpc_solver: String::new(),
        mpc_fallback_plans: 0,
        mpc_time_limits: 0,
        walk_requests_refused: 0,
        velocity_commands_timed_out: 0,
        servo_period_us: Percentiles::default(),
        // Paced by the wall clock, a period the loop was too late for is skipped, a tick the
        // servo missed.
        servo_missed_ticks: periodic.as_ref().map_or(0, Periodic::missed),
        machine_steal: 0.0,
        ft_to_command_us: Percentiles::default(),
        controller_us: match &driver {
            Drive::Controller(c) => {
                let times = |v: &[f64]| Percentiles::of(&mut v.to_vec());
                ControllerTiming {
                    estimator: times(match &estimation {
                        Estimation::Real(id) => ls.step_times_us(id),
                        Estimation::Ideal(id) => ls.step_times_us(id),
                    }),
                    wbik: times(ls.step_times_us(&c.wbik)),
                    servo: times(ls.step_times_us(&c.servo)),
                }
            }
            Drive::Script => ControllerTiming::default(),
        },
    };
    let mut summary = summary;
    if matches!(scenario.driver, Driver::Walk(_)) {
        let until = summary.fell_at_s.unwrap_or(f64::INFINITY);
        let m = PlanMetrics::of(&samples, weight, until);
        summary.touchdown_error = m.touchdowns;
        summary.max_cp_error_m = m.max_cp_error_m;
        summary.footstep_adjustment_max_m = m.footstep_adjustment_max_m;
        summary.mpc_solver = m.solver.into();
        summary.mpc_fallback_plans = m.fallback_plans;
        summary.mpc_time_limits = m.time_limits;
        summary.walk_requests_refused = m.walks_refused;
        summary.velocity_commands_timed_out = m.commands_timed_out;
        if options.plots {
            crate::runs::plot::plot_sim(&samples, &scenario.walking, &options.out)
                .map_err(|e| output_err(&options.out, e))?;
        }
    }
    let path = options.out.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| output_err(&path, e))?;
    std::fs::write(&path, json + "\n").map_err(|e| output_err(&path, e))?;
    Ok(SimRun {
        summary,
        mcap: recorder.map(|_| mcap_path),
    })
}

#[cfg(test)]
mod tests {
    use super::over_restarts;

    #[test]
    fn a_counter_is_totalled_over_the_runs_of_its_process() {
        assert_eq!(over_restarts([]), 0);
        assert_eq!(over_restarts([0, 0, 1, 1, 3]), 3);
        // Restarted after 3, and after 2: 3 + 2 + 1.
        assert_eq!(over_restarts([1, 3, 0, 0, 2, 0, 1]), 6);
    }
}
