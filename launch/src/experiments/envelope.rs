//! `capstep envelope`: the largest push the controller recovers from, per gait phase, on either
//! plant (the ideal LIPM of `capstep pattern` or the simulated robot in lockstep).
//!
//! For each push start time, a run with that one push (of a fixed duration, in a fixed
//! direction, at the CoM or pelvis) is repeated with the impulse rising on a grid until a run
//! falls, then bisected between the last impulse recovered and that one. So every impulse of the
//! grid below the answer is recovered. A bisection over the whole range assumes that the outcome
//! is monotone in the impulse, and late in single support on the robot it is not: it reported the
//! top of a recovered island above impulses that fall. The scenario's own disturbances are
//! dropped; the walk, the parameters and the simulator settings are the file's, so a variant of
//! the controller is measured by a variant of the file (`[params]`). Runs of different phases go
//! on in parallel threads, one per core.
//!
//! The robot's runs write no log while they search ([`Logs`]): once a start time's search is
//! over, its smallest push that fell is run again with its log (lockstep runs are the same bit
//! for bit), so that the fall that bounds each cell can be looked at; `--keep-logs` keeps every
//! run's.

use std::path::{Path, PathBuf};

use capstep_common::capture::{PushAt, impulse_bound};
use capstep_common::footstep::FootstepPlan;
use capstep_sim::scenario::Push;
use serde::{Deserialize, Serialize};

use crate::runs::scenario::{Disturbance, Scenario};
use crate::runs::simrun::{SimOptions, SimScenario, run_sim};

/// The plant a sweep runs on.
#[derive(Debug, Clone)]
pub enum Plant {
    /// The ideal LIPM of `capstep pattern` (its scenario files have `[plant]`).
    Lipm(Box<Scenario>),
    /// The simulated robot, in lockstep.
    Robot(Box<SimScenario>),
}

impl Plant {
    /// Loads a scenario file of either kind: one with a `[plant]` table is a LIPM scenario.
    ///
    /// # Errors
    /// The file cannot be read or is invalid (the message names the file and the key).
    pub fn load(path: &Path) -> Result<Self, capstep_sim::scenario::ScenarioError> {
        let (text, file) = capstep_sim::scenario::read_scenario_text(path)?;
        let table: toml::Table = capstep_common::params::parse_toml_table(&text)
            .map_err(|e| capstep_sim::scenario::ScenarioError::param(&file, "", e))?;
        if table.contains_key("plant") {
            Scenario::parse(&text, &file).map(|s| Self::Lipm(Box::new(s)))
        } else {
            SimScenario::parse(&text, &file).map(|s| Self::Robot(Box::new(s)))
        }
    }

    /// "lipm" or "robot".
    pub fn kind(&self) -> &'static str {
        match self {
            Plant::Lipm(_) => "lipm",
            Plant::Robot(_) => "robot",
        }
    }

    /// The scenario's name.
    pub fn name(&self) -> &str {
        match self {
            Plant::Lipm(s) => &s.name,
            Plant::Robot(s) => &s.name,
        }
    }

    /// The footstep plan of its walk and the parameters, if it walks a planned request.
    pub(crate) fn plan(&self) -> Option<(FootstepPlan, &capstep_common::params::WalkingParams)> {
        let (walk, params) = match self {
            Plant::Lipm(s) if s.velocity.is_none() => (&s.walk, &s.params),
            Plant::Robot(s) => match &s.driver {
                capstep_sim::scenario::Driver::Walk(w) => (w, &s.walking),
                capstep_sim::scenario::Driver::Script(_) => return None,
            },
            Plant::Lipm(_) => return None,
        };
        FootstepPlan::new(walk, params).ok().map(|p| (p, params))
    }

    /// The walking parameters its runs use.
    pub fn params(&self) -> &capstep_common::params::WalkingParams {
        match self {
            Plant::Lipm(s) => &s.params,
            Plant::Robot(s) => &s.walking,
        }
    }

    /// The walking parameters its runs use (to measure a variant of the controller).
    pub fn params_mut(&mut self) -> &mut capstep_common::params::WalkingParams {
        match self {
            Plant::Lipm(s) => &mut s.params,
            Plant::Robot(s) => &mut s.walking,
        }
    }
}

/// A variant of the controller a sweep measures: the scenario file's parameters with at most one
/// change, so that what a mechanism adds is the difference of two rows of one run.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// The file's parameters.
    #[default]
    AsShipped,
    /// Footstep adjustment off (`mpc.footstep_adjustment = false`): the ZMP-constrained MPC of
    /// the paper's Figure 4 with the ankle and the stabilizer only.
    AdjustmentOff,
    /// Step-timing adaptation on (`timing.adaptation = true`).
    TimingOn,
    /// Step-timing adaptation off (`timing.adaptation = false`).
    TimingOff,
}

impl Variant {
    /// The command's default: as shipped, footstep adjustment off, and the timing adaptation
    /// switched the other way from the file's.
    pub fn standard(params: &capstep_common::params::WalkingParams) -> Vec<Self> {
        let timing = if params.timing.adaptation {
            Self::TimingOff
        } else {
            Self::TimingOn
        };
        vec![Self::AsShipped, Self::AdjustmentOff, timing]
    }

    /// Its name on the command line and in the outputs.
    pub fn name(self) -> &'static str {
        match self {
            Self::AsShipped => "as-shipped",
            Self::AdjustmentOff => "adjustment-off",
            Self::TimingOn => "timing-on",
            Self::TimingOff => "timing-off",
        }
    }

    /// The parameter it changes, as a scenario's `[params]` would.
    pub fn change(self) -> &'static str {
        match self {
            Self::AsShipped => "the file's parameters",
            Self::AdjustmentOff => "`mpc.footstep_adjustment = false`",
            Self::TimingOn => "`timing.adaptation = true`",
            Self::TimingOff => "`timing.adaptation = false`",
        }
    }

    /// Applies the change to `params`.
    pub fn apply(self, params: &mut capstep_common::params::WalkingParams) {
        match self {
            Self::AsShipped => {}
            Self::AdjustmentOff => params.mpc.footstep_adjustment = false,
            Self::TimingOn => params.timing.adaptation = true,
            Self::TimingOff => params.timing.adaptation = false,
        }
    }
}

/// The standard sweep's first push start \[s\]: walking in place from 1 s, at 4 s the gait is
/// periodic.
pub const FIRST_START_S: f64 = 4.0;
/// The standard sweep's spacing of push starts \[s\].
pub const EVERY_S: f64 = 0.2;
/// The standard sweep's push starts: two gait cycles of 0.8 s.
pub const STARTS: u32 = 8;
/// The standard sweep's largest impulse tried [N s].
pub const MAX_IMPULSE_NS: f64 = 120.0;
/// The standard sweep's spacing of rising impulses [N s].
pub const SCAN_NS: f64 = 3.75;
/// The standard sweep's bisection steps after the scan.
pub const BISECTIONS: u32 = 1;
/// The standard sweep's push duration \[s\].
pub const PUSH_S: f64 = 0.2;
/// The standard sweep's time after the push to judge the recovery \[s\]: about six steps. Judged
/// after 3 s, runs that had drifted sideways and fell later counted as recovered.
pub const SETTLE_S: f64 = 5.0;

/// Most rising impulses of one start time.
const MAX_SCAN_RUNS: f64 = 10_000.0;

/// What a sweep measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    /// The variant of the controller, applied to the plant's parameters.
    #[serde(default)]
    pub variant: Variant,
    /// Push start times \[s\].
    pub starts_s: Vec<f64>,
    /// Horizontal direction of the push (x, y), a unit vector.
    pub direction: [f64; 2],
    /// Push duration \[s\].
    pub duration_s: f64,
    /// Largest impulse tried [N s]; a push this strong that is recovered is reported as it.
    pub max_impulse_ns: f64,
    /// Spacing of the rising impulses [N s].
    pub scan_ns: f64,
    /// Bisection steps after the scan: the answer is within `scan_ns / 2^steps`.
    pub steps: u32,
    /// Simulated time after the push ends before a run counts as recovered \[s\].
    pub settle_s: f64,
}

/// Which of a sweep's robot runs keep their outputs (log, summary, plots) in the output
/// directory. The LIPM's runs write none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Logs {
    /// None: only the outcome counts (a benchmark's sweep).
    None,
    /// At each start time, the smallest push that fell, run again with its log into
    /// `falls/start-Ts-JNs/` (the command's default).
    #[default]
    Falls,
    /// Every run's, into `runs/start-Ts-JNs/` (`--keep-logs`), and the falls' as with
    /// [`Logs::Falls`].
    All,
}

/// The directory of the run at `start_s` with `impulse_ns` under `dir`.
pub fn run_dir(dir: &Path, start_s: f64, impulse_ns: f64) -> PathBuf {
    // Fine enough for starts 0.1 ms apart and the 20 bisections the sweep allows.
    dir.join(format!("start-{start_s:.4}s-{impulse_ns:.6}Ns"))
}

/// The largest impulse recovered at each start time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    /// Scenario name.
    pub scenario: String,
    /// "lipm" or "robot".
    pub plant: String,
    /// What was measured.
    pub sweep: Sweep,
    /// Largest recovered impulse per start time [N s] (0: not even the weakest push tried).
    pub recovered_ns: Vec<f64>,
    /// Smallest impulse tried that fell, per start time [N s] (none: the largest tried was
    /// recovered).
    pub fell_ns: Vec<Option<f64>>,
    /// The capturability bound per start time [N s] with the gait's fixed timing
    /// ([`capstep_common::capture::impulse_bound`], to the sweep's resolution; none for a walk
    /// it does not plan, such as a velocity command or a script).
    pub bound_ns: Vec<Option<f64>>,
    /// Runs made.
    pub runs: usize,
}

/// Why a sweep failed.
#[derive(Debug, thiserror::Error)]
pub enum EnvelopeError {
    /// A run could not be carried out.
    #[error("run at {start_s} s with {impulse_ns} N s: {message}")]
    Run {
        /// Push start \[s\].
        start_s: f64,
        /// Impulse [N s].
        impulse_ns: f64,
        /// What failed.
        message: String,
    },
    /// A debris run could not be carried out.
    #[error("run with a box of {height_m} m: {message}")]
    DebrisRun {
        /// The box's height \[m\].
        height_m: f64,
        /// What failed.
        message: String,
    },
    /// The sweep's settings are out of range.
    #[error("{0}")]
    Settings(String),
}

impl Sweep {
    /// The standard sweep (`capstep envelope`'s defaults) towards `direction`.
    pub fn standard(direction: [f64; 2]) -> Self {
        Self {
            variant: Variant::AsShipped,
            starts_s: (0..STARTS)
                .map(|k| FIRST_START_S + f64::from(k) * EVERY_S)
                .collect(),
            direction,
            duration_s: PUSH_S,
            max_impulse_ns: MAX_IMPULSE_NS,
            scan_ns: SCAN_NS,
            steps: BISECTIONS,
            settle_s: SETTLE_S,
        }
    }

    fn check(&self) -> Result<(), EnvelopeError> {
        let bad = |m: String| Err(EnvelopeError::Settings(m));
        let norm = self.direction[0].hypot(self.direction[1]);
        if (norm - 1.0).abs().partial_cmp(&1e-9) != Some(std::cmp::Ordering::Less) {
            return bad(format!(
                "direction {:?} must be a unit vector",
                self.direction
            ));
        }
        if !(self.duration_s > 0.0 && self.duration_s <= 2.0) {
            return bad(format!(
                "push duration {} s must lie in (0, 2] s",
                self.duration_s
            ));
        }
        if !(self.max_impulse_ns > 0.0 && self.max_impulse_ns <= 1000.0) {
            return bad(format!(
                "largest impulse {} N s must lie in (0, 1000] N s",
                self.max_impulse_ns
            ));
        }
        let fewest = self.max_impulse_ns / MAX_SCAN_RUNS;
        if !(self.scan_ns >= fewest && self.scan_ns <= self.max_impulse_ns) {
            return bad(format!(
                "impulse spacing {} N s must lie in [{fewest}, {}] N s (the largest impulse, in at \
                 most {MAX_SCAN_RUNS} steps)",
                self.scan_ns, self.max_impulse_ns
            ));
        }
        check_judgement(self.steps, self.settle_s)?;
        if self.starts_s.is_empty() || !self.starts_s.iter().all(|t| *t > 0.0 && *t < 600.0) {
            return bad("push start times must lie in (0, 600) s".into());
        }
        Ok(())
    }
}

/// The search's bisection steps and the time a run is judged after its disturbance, as a push
/// sweep and a debris sweep allow them.
pub(crate) fn check_judgement(steps: u32, settle_s: f64) -> Result<(), EnvelopeError> {
    if steps > 20 {
        return Err(EnvelopeError::Settings(format!(
            "{steps} bisection steps must lie in 0..=20"
        )));
    }
    if !(settle_s > 0.0 && settle_s <= 30.0) {
        return Err(EnvelopeError::Settings(format!(
            "settle time {settle_s} s must lie in (0, 30] s"
        )));
    }
    Ok(())
}

/// Whether `plant` recovers from one push of `impulse_ns` starting at `start_s`; `out` is the
/// robot run's output directory, and with `log` the run writes its log and plots there.
fn recovers(
    plant: &Plant,
    sweep: &Sweep,
    start_s: f64,
    impulse_ns: f64,
    out: &Path,
    log: bool,
) -> Result<bool, EnvelopeError> {
    let f = impulse_ns / sweep.duration_s;
    let force = [f * sweep.direction[0], f * sweep.direction[1]];
    let end = start_s + sweep.duration_s + sweep.settle_s;
    let err = |message: String| EnvelopeError::Run {
        start_s,
        impulse_ns,
        message,
    };
    match plant {
        Plant::Lipm(s) => {
            let mut s = (**s).clone();
            s.disturbances = vec![Disturbance::Push {
                force_n: [force[0], force[1], 0.0],
                start_s,
                duration_s: sweep.duration_s,
            }];
            s.duration_s = end;
            let run = crate::runs::offline::run(&s, None).map_err(|e| err(e.to_string()))?;
            Ok(!run.summary.fell)
        }
        Plant::Robot(s) => {
            let mut s = (**s).clone();
            s.events.pushes = vec![Push {
                force_n: [force[0], force[1], 0.0],
                start_s,
                duration_s: sweep.duration_s,
                phase: None,
            }];
            s.events.debris.clear();
            s.duration_s = end;
            robot_recovers(&s, out, log).map_err(err)
        }
    }
}

/// Whether the robot's lockstep run of `s` ends standing; `out` is its output directory, and
/// with `log` it writes its log and plots there.
pub(crate) fn robot_recovers(s: &SimScenario, out: &Path, log: bool) -> Result<bool, String> {
    let run = run_sim(
        s,
        &SimOptions {
            log,
            plots: log,
            lockstep: true,
            out: out.to_path_buf(),
            dump_qp: None,
        },
    )
    .map_err(|e| e.to_string())?;
    Ok(!run.summary.fell)
}

/// What the search found at one start time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Found {
    /// The largest impulse recovered (0 if the first fell, the largest tried if it was
    /// recovered).
    pub(crate) recovered: f64,
    /// The smallest impulse that fell.
    pub(crate) fell: Option<f64>,
    /// Runs made.
    pub(crate) runs: usize,
}

/// The rising grid of a search and its bisection: `scan, 2 scan, ...` up to `max`, then `steps`
/// halvings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Grid {
    pub(crate) max: f64,
    pub(crate) scan: f64,
    pub(crate) steps: u32,
}

impl Sweep {
    fn grid(&self) -> Grid {
        Grid {
            max: self.max_impulse_ns,
            scan: self.scan_ns,
            steps: self.steps,
        }
    }
}

/// At one start time: the impulses `scan, 2 scan, ...` (the last at most `max`) until one falls,
/// then bisection between the last recovered and it, to `scan / 2^steps`; then, as `logs` asks,
/// the smallest that fell again with its log into `out/falls`. `out` receives the runs' outputs
/// (kept in `out/runs` with [`Logs::All`], else in `scratch`).
fn largest_recovered(
    plant: &Plant,
    sweep: &Sweep,
    start_s: f64,
    out: &Path,
    scratch: &Path,
    logs: Logs,
) -> Result<Found, EnvelopeError> {
    let robot = matches!(plant, Plant::Robot(_));
    let found = search(sweep.grid(), |j| match logs {
        Logs::All if robot => recovers(
            plant,
            sweep,
            start_s,
            j,
            &run_dir(&out.join("runs"), start_s, j),
            true,
        ),
        _ => recovers(plant, sweep, start_s, j, scratch, false),
    })?;
    if let (Some(j), true, Logs::Falls | Logs::All) = (found.fell, robot, logs) {
        let dir = run_dir(&out.join("falls"), start_s, j);
        if recovers(plant, sweep, start_s, j, &dir, true)? {
            return Err(EnvelopeError::Run {
                start_s,
                impulse_ns: j,
                message: "fell in the search and was recovered when run again with its log: \
                          the runs are not repeatable"
                    .into(),
            });
        }
    }
    Ok(found)
}

/// The search of [`largest_recovered`] over any test of a disturbance's size (`recovers`), on
/// `grid`.
pub(crate) fn search<E>(
    grid: Grid,
    mut recovers: impl FnMut(f64) -> Result<bool, E>,
) -> Result<Found, E> {
    let max = grid.max;
    let (mut lo, mut runs) = (0.0, 0);
    let mut hi = 0.0;
    for k in 1u32.. {
        hi = (f64::from(k) * grid.scan).min(max);
        runs += 1;
        if !recovers(hi)? {
            break;
        }
        lo = hi;
        if hi >= max {
            return Ok(Found {
                recovered: max,
                fell: None,
                runs,
            });
        }
    }
    for _ in 0..grid.steps {
        let mid = 0.5 * (lo + hi);
        runs += 1;
        if recovers(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(Found {
        recovered: lo,
        fell: Some(hi),
        runs,
    })
}

/// Runs the sweep, the start times shared among the cores, into `out`: the runs' outputs that
/// `logs` keeps, and a scratch directory per thread (removed at the end). `done` is called as
/// each start time's search ends (from the thread that ran it).
///
/// # Errors
/// [`EnvelopeError`]: bad settings, or a run failed.
pub fn sweep(
    plant: &Plant,
    sweep: &Sweep,
    out: &Path,
    logs: Logs,
    done: &(dyn Fn() + Sync),
) -> Result<Envelope, EnvelopeError> {
    sweep.check()?;
    let mut varied = plant.clone();
    sweep.variant.apply(varied.params_mut());
    varied.params_mut().validate().map_err(|e| {
        EnvelopeError::Settings(format!(
            "the variant {} ({}): {e}",
            sweep.variant.name(),
            sweep.variant.change()
        ))
    })?;
    let plant = &varied;
    let scratch = out.join("scratch");
    let results = on_cores(
        sweep.starts_s.len(),
        |i, worker| {
            let dir = scratch.join(format!("worker-{worker}"));
            largest_recovered(plant, sweep, sweep.starts_s[i], out, &dir, logs)
        },
        done,
    );
    let _ = std::fs::remove_dir_all(&scratch);
    let resolution = sweep.scan_ns / f64::from(1u32 << sweep.steps);
    let planned = plant.plan();
    let bound = sweep
        .starts_s
        .iter()
        .map(|&start_s| {
            let (plan, params) = planned.as_ref()?;
            let push = PushAt {
                start_s,
                duration_s: sweep.duration_s,
                direction: sweep.direction,
            };
            Some(impulse_bound(
                plan,
                params,
                &push,
                sweep.max_impulse_ns,
                resolution,
            ))
        })
        .collect();
    let mut recovered = vec![0.0; sweep.starts_s.len()];
    let mut fell = vec![None; sweep.starts_s.len()];
    let mut runs = 0;
    for (i, r) in results.into_iter().enumerate() {
        let f = r?;
        recovered[i] = f.recovered;
        fell[i] = f.fell;
        runs += f.runs;
    }
    Ok(Envelope {
        scenario: plant.name().to_string(),
        plant: plant.kind().to_string(),
        sweep: sweep.clone(),
        recovered_ns: recovered,
        fell_ns: fell,
        bound_ns: bound,
        runs,
    })
}

/// `job(i, worker)` for `i` in `0..n`, shared among one thread per core (`worker` numbers the
/// thread), the results in the order of `i`; `done` is called as each job ends.
pub(crate) fn on_cores<T: Send, E: Send + From<String>>(
    n: usize,
    job: impl Fn(usize, usize) -> Result<T, E> + Sync,
    done: &(dyn Fn() + Sync),
) -> Vec<Result<T, E>> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(n)
        .max(1);
    let job = &job;
    let mut results: Vec<(usize, Result<T, E>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                scope.spawn(move || {
                    let mut r = Vec::new();
                    for i in (k..n).step_by(threads) {
                        r.push((i, job(i, k)));
                        done();
                    }
                    r
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| {
                h.join()
                    .unwrap_or_else(|_| vec![(0, Err(E::from("a sweep thread panicked".into())))])
            })
            .collect()
    });
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}

impl From<String> for EnvelopeError {
    fn from(message: String) -> Self {
        Self::Settings(message)
    }
}

/// The envelope as a table: one column per start time.
pub fn table(e: &Envelope) -> String {
    let label = format!("{} ({}, {})", e.scenario, e.plant, e.sweep.variant.name());
    let w = label.len().max(28);
    let mut head = format!("{:<w$}", "push start [s]");
    let mut row = format!("{label:<w$}");
    let mut bound = format!("{:<w$}", "capturability bound");
    let mut ratio = format!("{:<w$}", "recovered / bound");
    for (k, (t, v)) in e.sweep.starts_s.iter().zip(&e.recovered_ns).enumerate() {
        head.push_str(&format!(" {t:>6.2}"));
        row.push_str(&format!(" {v:>6.1}"));
        let b = e.bound_ns.get(k).copied().flatten();
        bound.push_str(&b.map_or(format!(" {:>6}", "-"), |b| format!(" {b:>6.1}")));
        ratio.push_str(&b.map_or(format!(" {:>6}", "-"), |b| {
            format!(" {:>5.0}%", 100.0 * v / b.max(1e-9))
        }));
    }
    format!(
        "largest impulse recovered [N s], push of {} s towards ({:.2}, {:.2}), to {:.2} N s\n{head}\n{row}\n{bound}\n{ratio}",
        e.sweep.duration_s,
        e.sweep.direction[0],
        e.sweep.direction[1],
        e.sweep.scan_ns / f64::from(1u32 << e.sweep.steps)
    )
}

/// Whether two sweeps are the same but for what JSON's decimal numbers may have changed in their
/// last bit.
pub fn same_sweep(a: &Sweep, b: &Sweep) -> bool {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0);
    let all_close =
        |x: &[f64], y: &[f64]| x.len() == y.len() && x.iter().zip(y).all(|(&x, &y)| close(x, y));
    all_close(&a.starts_s, &b.starts_s)
        && all_close(&a.direction, &b.direction)
        && all_close(
            &[a.duration_s, a.max_impulse_ns, a.scan_ns, a.settle_s],
            &[b.duration_s, b.max_impulse_ns, b.scan_ns, b.settle_s],
        )
        && a.steps == b.steps
        && a.variant == b.variant
}

/// Joins the envelopes of single cells into the whole sweep: `cells[k]` is what cell `k` wrote
/// (one envelope of one start), `expected[k]` the one-start sweep cell `k` is on the command line,
/// and `groups` says which cells make each envelope (the ones of its variant and direction, in
/// order). The result carries the command line's sweeps.
///
/// # Errors
/// A cell of another scenario or sweep than asked for, or of another number of cells.
pub fn merge(
    cells: &[Envelope],
    expected: &[Sweep],
    scenario: &str,
    groups: &[(Variant, [f64; 2])],
) -> Result<Vec<Envelope>, String> {
    if cells.len() != expected.len() {
        return Err(format!(
            "{} cells, the sweep has {}",
            cells.len(),
            expected.len()
        ));
    }
    for (k, (c, want)) in cells.iter().zip(expected).enumerate() {
        if c.scenario != scenario || !same_sweep(&c.sweep, want) {
            return Err(format!(
                "cell {k} is of another sweep: {} {:?}, asked for {scenario} {want:?}",
                c.scenario, c.sweep
            ));
        }
    }
    let mut out = Vec::new();
    for &(v, d) in groups {
        let mine: Vec<(&Envelope, &Sweep)> = cells
            .iter()
            .zip(expected)
            .filter(|(_, s)| s.direction == d && s.variant == v)
            .collect();
        let Some(&(first, sweep)) = mine.first() else {
            return Err(format!("no cell of the variant {} towards {d:?}", v.name()));
        };
        out.push(Envelope {
            sweep: Sweep {
                starts_s: mine.iter().flat_map(|(_, s)| s.starts_s.clone()).collect(),
                ..sweep.clone()
            },
            recovered_ns: mine
                .iter()
                .flat_map(|(c, _)| c.recovered_ns.clone())
                .collect(),
            fell_ns: mine.iter().flat_map(|(c, _)| c.fell_ns.clone()).collect(),
            bound_ns: mine.iter().flat_map(|(c, _)| c.bound_ns.clone()).collect(),
            runs: mine.iter().map(|(c, _)| c.runs).sum(),
            ..first.clone()
        });
    }
    Ok(out)
}

/// The envelopes of named directions as CSV: one row per variant, direction and push start.
pub fn csv(envelopes: &[(&str, &Envelope)]) -> String {
    let mut out = String::from(
        "variant,direction,direction_x,direction_y,start_s,recovered_ns,fell_ns,bound_ns,share_of_bound\n",
    );
    let opt = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v}"));
    for (name, e) in envelopes {
        let [dx, dy] = e.sweep.direction;
        for (k, (&t, &v)) in e.sweep.starts_s.iter().zip(&e.recovered_ns).enumerate() {
            let bound = e.bound_ns.get(k).copied().flatten();
            out.push_str(&format!(
                "{},{name},{dx},{dy},{t},{v},{},{},{}\n",
                e.sweep.variant.name(),
                opt(e.fell_ns.get(k).copied().flatten()),
                opt(bound),
                opt(bound.map(|b| v / b.max(1e-9)))
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep_of(max: f64, scan: f64, steps: u32) -> Sweep {
        Sweep {
            variant: Variant::AsShipped,
            starts_s: vec![4.0],
            direction: [-1.0, 0.0],
            duration_s: 0.2,
            max_impulse_ns: max,
            scan_ns: scan,
            steps,
            settle_s: 3.0,
        }
    }

    /// The search on a plant that recovers every impulse up to `boundary`, and the impulses it
    /// tried.
    fn search_up_to(s: &Sweep, boundary: f64) -> ((f64, usize), Vec<f64>, Option<f64>) {
        let mut tried = Vec::new();
        let r = search(s.grid(), |j| {
            tried.push(j);
            Ok::<_, ()>(j <= boundary)
        })
        .expect("no error");
        ((r.recovered, r.runs), tried, r.fell)
    }

    #[test]
    fn the_search_brackets_the_boundary_to_its_resolution() {
        let s = sweep_of(120.0, 7.5, 3);
        let ((v, runs), tried, fell) = search_up_to(&s, 37.3);
        // Scan 7.5 ... 37.5 (the first to fall), then 3 halvings of [30, 37.5].
        assert_eq!(&tried[..5], &[7.5, 15.0, 22.5, 30.0, 37.5]);
        assert_eq!(runs, 8);
        assert_eq!(runs, tried.len());
        assert!(v <= 37.3 && v > 37.3 - 7.5 / 8.0, "{v}");
        // The smallest that fell is the bracket's top, one resolution above the answer.
        let fell = fell.expect("one fell");
        assert!(fell > 37.3 && (fell - v - 7.5 / 8.0).abs() < 1e-9, "{fell}");
        let smallest = tried
            .iter()
            .copied()
            .filter(|&j| j > 37.3)
            .fold(f64::INFINITY, f64::min);
        assert_eq!(fell, smallest);
        assert!(tried.iter().all(|&j| j <= 120.0));
    }

    #[test]
    fn the_search_ends_at_its_limits() {
        // The first impulse falls: the answer lies below the first step of the scan.
        let s = sweep_of(120.0, 7.5, 4);
        let ((v, runs), _, _) = search_up_to(&s, 2.0);
        assert!(v <= 2.0 && v > 2.0 - 7.5 / 16.0, "{v}");
        assert_eq!(runs, 5);
        // Nothing is recovered: 0.
        assert_eq!(search_up_to(&s, -1.0).0.0, 0.0);
        // Everything is: the largest impulse tried, the scan's last step cut to it.
        let ((v, runs), tried, fell) = search_up_to(&sweep_of(20.0, 7.5, 4), 1e9);
        assert_eq!((v, runs, fell), (20.0, 3, None));
        assert_eq!(tried, vec![7.5, 15.0, 20.0]);
    }

    #[test]
    fn a_failed_run_ends_the_search_with_its_error() {
        let s = sweep_of(120.0, 7.5, 3);
        let mut calls = 0;
        let r = search(s.grid(), |_| {
            calls += 1;
            if calls == 3 { Err("run 3") } else { Ok(true) }
        });
        assert_eq!(r.map(|f| f.runs), Err("run 3"));
        assert_eq!(calls, 3);
    }
}
