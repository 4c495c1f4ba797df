//! The pattern-generator process shell: every 5 ms, the latest state estimate in,
//! [`PatternGenerator::tick`], the plan out, valid from 5 ticks later (logical execution time).
//!
//! For tests it can stall: `--stall-ms X --stall-every N` sleeps X ms every N ticks, as a slow
//! solve would.

use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, BusError, Periodic, TICK_NS};
use capstep_common::footstep::WalkRequest;
use capstep_common::params::WalkingParams;
use capstep_common::pattern::{ComEstimate, PatternGenerator, PlanSource, TickOutput};
use capstep_common::{Axis, Side};
use capstep_msg::topics;
use capstep_msg::{MAX_PLAN_INTERVALS, PatternPlan};

/// Ticks of logical execution time: a plan from tick k is used from tick k + 5.
pub const LET_TICKS: u64 = 5;

/// Options of the process.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// The walk.
    pub walk: WalkRequest,
    /// Stall length [ms] (0: none).
    pub stall_ms: u64,
    /// Stall every this many 200 Hz ticks.
    pub stall_every: u64,
}

/// The plan message of a tick; `t_offset` turns the generator's time into bus time [s].
pub fn plan_message(out: &TickOutput, t_offset: f64, tick: u64) -> PatternPlan {
    let p = &out.plan;
    let mut m = PatternPlan {
        valid_from_tick: tick + LET_TICKS,
        t0: p.t0 + t_offset,
        first: p.first,
        ts: p.ts,
        h_over_g: p.h_over_g,
        n: p.n.min(MAX_PLAN_INTERVALS) as u32,
        source: match out.source {
            PlanSource::Solved => 0,
            PlanSource::LastPlan => 1,
            PlanSource::Nominal => 2,
        },
        contact: out.contact,
        zmp_des: [out.axes[0].zmp_des, out.axes[1].zmp_des],
        ..PatternPlan::default()
    };
    for axis in Axis::BOTH {
        let a = axis.index();
        let x = p.state0(axis);
        m.state0[a] = [x[0], x[1], x[2]];
        for (i, u) in p.jerks(axis).iter().take(MAX_PLAN_INTERVALS).enumerate() {
            m.jerk[a][i] = *u;
        }
        m.feet[a] = out.feet[a].pos;
    }
    m
}

/// Runs the generator until the process is asked to stop.
pub fn run(bus: &Bus, config: &BusConfig, opts: &Options) -> Result<(), String> {
    let params = WalkingParams::paper();
    let mut pg = PatternGenerator::new(&params, &opts.walk).map_err(|e| e.to_string())?;
    let e = |e: BusError| e.to_string();
    let mut estimates = bus.subscriber(&topics::STATE_ESTIMATE).map_err(e)?;
    let mut plans = bus.publisher(&topics::PLAN_PATTERN).map_err(e)?;
    let period_ticks = (params.timing.control_period_s * 1e9 / TICK_NS as f64).round() as u64;
    let mut lp = Periodic::aligned(
        config.epoch_ns(),
        Duration::from_nanos(TICK_NS * period_ticks),
    );
    let mut com = ComEstimate {
        pos: [0.0; 2],
        vel: [0.0; 2],
    };
    let mut start = None;
    while bus.wait(Duration::ZERO) {
        let k = lp.wait();
        let tick = k * period_ticks;
        let start_tick = *start.get_or_insert(tick);
        if let Some(est) = estimates.latest().map_err(e)? {
            com = ComEstimate {
                pos: [est.com_pos[0], est.com_pos[1]],
                vel: [est.com_vel[0], est.com_vel[1]],
            };
        }
        let t = (tick - start_tick) as f64 * TICK_NS as f64 * 1e-9;
        if opts.stall_ms > 0 && opts.stall_every > 0 && k.is_multiple_of(opts.stall_every) {
            std::thread::sleep(Duration::from_millis(opts.stall_ms));
        }
        match pg.tick(t, &com, [0.0; 2]) {
            Ok(out) => {
                let offset = start_tick as f64 * TICK_NS as f64 * 1e-9;
                plans
                    .publish(tick, plan_message(&out, offset, tick))
                    .map_err(e)?;
            }
            Err(err) => eprintln!("pattern-gen: tick {tick}: {err}"),
        }
    }
    Ok(())
}

/// The command line: `[--steps N] [--step-length M] [--step-width M] [--stall-ms X --stall-every N]`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    let mut opts = Options {
        walk: WalkRequest {
            steps: 1000,
            step_length_m: 0.0,
            step_width_m: 0.22,
            first_swing: Side::Left,
            start_delay_s: 1.0,
        },
        stall_ms: 0,
        stall_every: 0,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let v = it.next();
        let ok = match (a.as_str(), v) {
            ("--steps", Some(v)) => v.parse().map(|x| opts.walk.steps = x).is_ok(),
            ("--step-length", Some(v)) => v.parse().map(|x| opts.walk.step_length_m = x).is_ok(),
            ("--step-width", Some(v)) => v.parse().map(|x| opts.walk.step_width_m = x).is_ok(),
            ("--stall-ms", Some(v)) => v.parse().map(|x| opts.stall_ms = x).is_ok(),
            ("--stall-every", Some(v)) => v.parse().map(|x| opts.stall_every = x).is_ok(),
            _ => false,
        };
        if !ok {
            eprintln!(
                "pattern-gen: bad argument {a}: usage: [--steps N] [--step-length M] [--step-width M] [--stall-ms X --stall-every N]"
            );
            return ExitCode::from(2);
        }
    }
    let Some(cfg) = BusConfig::from_env() else {
        eprintln!("pattern-gen: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    let result = Bus::open(&cfg, "pattern-gen")
        .map_err(|e| e.to_string())
        .and_then(|bus| run(&bus, &cfg, &opts));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pattern-gen: {e}");
            ExitCode::FAILURE
        }
    }
}
