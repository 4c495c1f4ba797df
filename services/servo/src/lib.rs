//! The servo process shell: bus in, [`ServoSupervisor::step`], bus out, every tick of 1 kHz. It
//! never waits for the pattern generator: each tick takes whatever plans and targets have arrived.

use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, BusError, Periodic, TICK_NS, monotonic_ns};
use capstep_common::servo::{HoldReason, PlanWindow, ServoDecision, ServoState, ServoSupervisor};
use capstep_msg::topics;
use capstep_msg::{JointTargets, MAX_JOINTS, PatternPlan, ServoCommand, ServoStatus};

/// The window of ticks a plan message covers.
pub fn plan_window(p: &PatternPlan) -> PlanWindow {
    let n = f64::from(p.n.max(1));
    let end_s = p.t0 + p.first + (n - 1.0) * p.ts;
    let per_s = 1e9 / TICK_NS as f64;
    PlanWindow {
        computed_at: p.header.tick,
        valid_from: p.valid_from_tick,
        valid_until: (end_s * per_s).floor().max(0.0) as u64,
    }
}

/// The servo node: the supervisor plus what it consumed, as a plain value with a step. The
/// process feeds it from the bus; a replay feeds it from a log.
#[derive(Debug, Clone, Default)]
pub struct ServoNode {
    sup: ServoSupervisor<MAX_JOINTS>,
    plan_seq_from: u64,
    plan_seq: u64,
    targets_seq_from: u64,
    targets_seq: u64,
    /// Joints of the newest targets (the drives' count).
    count: u32,
}

impl ServoNode {
    /// A node in `Inactive`.
    pub fn new() -> Self {
        Self::default()
    }

    /// A plan arrived.
    pub fn on_plan(&mut self, p: &PatternPlan) {
        self.sup.on_plan(plan_window(p));
        if self.plan_seq_from == 0 {
            self.plan_seq_from = p.header.seq;
        }
        self.plan_seq = p.header.seq;
    }

    /// Joint targets arrived.
    pub fn on_targets(&mut self, t: &JointTargets) {
        self.sup.on_targets(t.header.tick, t.position);
        self.count = t.count;
        if self.targets_seq_from == 0 {
            self.targets_seq_from = t.header.seq;
        }
        self.targets_seq = t.header.seq;
    }

    /// Sequence numbers of the newest plan and targets consumed.
    pub fn consumed(&self) -> (u64, u64) {
        (self.plan_seq, self.targets_seq)
    }

    /// Decides tick `tick`: the drive command (header left for the publisher) and the decision.
    pub fn step(&mut self, tick: u64) -> (ServoCommand, ServoDecision<MAX_JOINTS>) {
        let d = self.sup.step(tick);
        let cmd = ServoCommand {
            plan_seq_from: self.plan_seq_from,
            plan_seq: self.plan_seq,
            targets_seq_from: self.targets_seq_from,
            targets_seq: self.targets_seq,
            count: self.count,
            mode: match d.state {
                ServoState::Inactive => 0,
                ServoState::Following => 1,
                ServoState::Holding => 2,
            },
            position: d.command,
            ..ServoCommand::default()
        };
        (cmd, d)
    }
}

/// Runs the servo until the process is asked to stop (or for `max_ticks`).
pub fn run(bus: &Bus, config: &BusConfig, max_ticks: Option<u64>) -> Result<(), BusError> {
    let mut plans = bus.subscriber(&topics::PLAN_PATTERN)?;
    let mut targets = bus.subscriber(&topics::IK_JOINTS)?;
    let mut command = bus.publisher(&topics::SERVO_COMMAND)?;
    let mut status = bus.publisher(&topics::SERVO_STATUS)?;
    capstep_bus::realtime_setup_from_env();
    let mut node = ServoNode::new();
    let mut lp = Periodic::aligned(config.epoch_ns(), Duration::from_nanos(TICK_NS));
    let start = config.tick_now();
    let mut last_ns = monotonic_ns();
    while bus.wait(Duration::ZERO) {
        let tick = lp.wait();
        if max_ticks.is_some_and(|m| tick.saturating_sub(start) >= m) {
            break;
        }
        let now = monotonic_ns();
        let period_us = (now - last_ns) as f64 * 1e-3;
        last_ns = now;
        while let Some(p) = plans.receive()? {
            node.on_plan(&p);
        }
        while let Some(t) = targets.receive()? {
            node.on_targets(&t);
        }
        let (cmd, d) = node.step(tick);
        command.publish(tick, cmd)?;
        status.publish(
            tick,
            ServoStatus {
                state: d.state.code(),
                reason: HoldReason::code(d.reason),
                plan_age_ticks: d.plan_age_ticks,
                missed_ticks: lp.missed(),
                period_us,
                ..ServoStatus::default()
            },
        )?;
    }
    Ok(())
}

/// The servo's command line (no arguments), on the bus named by the environment.
pub fn main_from_args(args: &[String]) -> ExitCode {
    if !args.is_empty() {
        eprintln!("servo: takes no arguments");
        return ExitCode::from(2);
    }
    let Some(cfg) = BusConfig::from_env() else {
        eprintln!("servo: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    match Bus::open(&cfg, "servo").and_then(|bus| run(&bus, &cfg, None)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("servo: {e}");
            ExitCode::FAILURE
        }
    }
}
