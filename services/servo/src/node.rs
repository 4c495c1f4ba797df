//! The servo node: every tick of 1 kHz, [`ServoSupervisor::step`] on whatever plans, targets and
//! joint samples have arrived. It never waits for the pattern generator.

use capstep_bus::TICK_NS;
use capstep_common::servo::{
    CommandShaper, HoldReason, JointLimit, PlanWindow, ServoDecision, ServoState, ServoSupervisor,
};
use capstep_msg::topics::{IK_JOINTS, PLAN_PATTERN, SENSORS_JOINTS, SERVO_COMMAND, SERVO_STATUS};
use capstep_msg::{JointState, JointTargets, MAX_JOINTS, PatternPlan, ServoCommand, ServoStatus};
use capstep_node::{Context, Input, Node, Output, StepError};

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

/// The servo node: the supervisor, the command shaper and what it consumed, as a plain value with
/// a step. The process feeds it from the bus; a replay feeds it from a log.
#[derive(Debug, Clone)]
pub struct ServoNode {
    sup: ServoSupervisor<MAX_JOINTS>,
    shaper: CommandShaper<MAX_JOINTS>,
    plan_seq_from: u64,
    plan_seq: u64,
    targets_seq_from: u64,
    targets_seq: u64,
    /// Joints of the newest targets (the drives' count).
    count: u32,
    /// The first complete joint sample: the posture held until the first targets.
    power_on: Option<JointState>,
    /// Sequence number of the newest joint sample (0: none).
    joints_seq: u64,
    /// The drives' torques in it, where fresh.
    torque: [Option<f64>; MAX_JOINTS],
    /// Clock reading of the last step \[ns\], for the period in the status.
    last_step_ns: Option<u64>,
    /// The newest joint sample reports a drive in its watchdog fault.
    faulted: bool,
    /// The newest joint sample, where every joint was fresh.
    measured: Option<JointState>,
    /// After a re-enable: the posture measured then, held until the servo follows again.
    reenabled: Option<[f64; MAX_JOINTS]>,
    /// Re-enable sequences run.
    reenables: u64,
    /// The mode of the last command.
    last_mode: u8,
}

/// The drives' state code of a watchdog fault in [`JointState::drive_state`].
const DRIVE_FAULT: u8 = capstep_can::protocol::DriveMode::Fault as u8;
/// The drives' state code of their safe mode, in which they start.
const DRIVE_DAMPED: u8 = capstep_can::protocol::DriveMode::Damped as u8;

impl ServoNode {
    /// A node in `Inactive` for joints with `limits` (in the robot's joint order).
    pub fn new(limits: Vec<JointLimit>) -> Self {
        Self {
            sup: ServoSupervisor::new(),
            shaper: CommandShaper::new(limits, TICK_NS as f64 * 1e-9),
            plan_seq_from: 0,
            plan_seq: 0,
            targets_seq_from: 0,
            targets_seq: 0,
            count: 0,
            power_on: None,
            joints_seq: 0,
            torque: [None; MAX_JOINTS],
            last_step_ns: None,
            faulted: false,
            measured: None,
            reenabled: None,
            reenables: 0,
            last_mode: 0,
        }
    }

    /// Joint-ticks at which the position, speed or torque limit changed the command.
    pub fn limited(&self) -> u64 {
        self.shaper.limited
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

    /// A joint sample arrived. The first one with every joint fresh is the posture the servo
    /// holds until its first targets, so that a robot standing at start stays standing while the
    /// controller comes up, instead of sinking into the damped drives. The newest one's torques
    /// are the torque limit's measurement (a joint not fresh in it has none).
    pub fn on_joints(&mut self, j: &JointState) {
        let n = (j.count as usize).min(MAX_JOINTS);
        let complete = n > 0 && j.fresh[..n].iter().all(|&f| f);
        if self.power_on.is_none() && complete {
            self.power_on = Some(*j);
            // Whatever it commands first is shaped from there (a restarted servo may follow at
            // once: its targets are already coming).
            self.shaper.reset(&j.position);
            // Drives still damped were never commanded: this servo powers the robot on, which
            // may have sagged meanwhile, and raises it softly. Drives in position control hold
            // what another life of the servo commanded, on a robot under control whose targets
            // have moved on: taken over at once.
            if (0..n).all(|k| j.drive_state[k] == DRIVE_DAMPED) {
                self.shaper.start_softly();
            }
        }
        self.joints_seq = j.header.seq;
        for k in 0..MAX_JOINTS {
            self.torque[k] = (k < n && j.fresh[k]).then_some(j.effort[k]);
        }
        self.faulted = (0..n).any(|k| j.fresh[k] && j.drive_state[k] == DRIVE_FAULT);
        if complete {
            self.measured = Some(*j);
        }
    }

    /// Whether the power-on posture is known.
    pub fn has_power_on_posture(&self) -> bool {
        self.power_on.is_some()
    }

    /// Sequence numbers of the newest plan and targets consumed.
    pub fn consumed(&self) -> (u64, u64) {
        (self.plan_seq, self.targets_seq)
    }

    /// Decides tick `tick`: the drive command (header left for the publisher) and the decision.
    pub fn decide(&mut self, tick: u64) -> (ServoCommand, ServoDecision<MAX_JOINTS>) {
        let d = self.sup.step(tick);
        let mut cmd = ServoCommand {
            plan_seq_from: self.plan_seq_from,
            plan_seq: self.plan_seq,
            targets_seq_from: self.targets_seq_from,
            targets_seq: self.targets_seq,
            joints_seq: self.joints_seq,
            count: self.count,
            mode: match d.state {
                ServoState::Inactive => 0,
                ServoState::Following => 1,
                ServoState::Holding => 2,
            },
            position: d.command,
            ..ServoCommand::default()
        };
        // Drives that tripped their watchdog (commands missing while can-io or the servo was
        // down) stay damped until re-enabled, and only this way: their power stage off for a
        // tick, which clears the fault, then position control at the posture measured then, held
        // until the servo follows again (the command shaper takes it from there to the targets).
        if self.faulted
            && let Some(j) = self.measured
        {
            // Once per sequence, however many ticks the drives take to answer it.
            if self.reenabled.is_none() {
                self.reenables += 1;
                tracing::warn!(
                    tick,
                    reenables = self.reenables,
                    "drives in their watchdog fault: switched off, then held at the measured posture"
                );
            }
            self.faulted = false;
            self.reenabled = Some(j.position);
            self.shaper.reset(&j.position);
            cmd.mode = 3;
            cmd.count = j.count;
            cmd.position = j.position;
            cmd.hold_joints_seq = j.header.seq;
            self.last_mode = cmd.mode;
            return (cmd, d);
        }
        // The first command after a re-enable is the posture measured then, whatever follows.
        let first_after_reset = self.reenabled.is_some() && self.last_mode == 3;
        match (d.state, &self.power_on, self.reenabled) {
            (ServoState::Following, _, _) if !first_after_reset => {
                self.reenabled = None;
                cmd.position = self.shaper.shape(&d.command, &self.torque);
            }
            (_, _, Some(p)) => {
                cmd.mode = 2;
                cmd.count = self.measured.map_or(cmd.count, |j| j.count);
                cmd.position = p;
            }
            (ServoState::Inactive, Some(j), None) => {
                cmd.mode = 2;
                cmd.count = j.count;
                cmd.position = j.position;
                cmd.hold_joints_seq = j.header.seq;
                self.shaper.reset(&j.position);
            }
            (ServoState::Inactive, None, None) => {}
            (ServoState::Holding | ServoState::Following, _, None) => {
                cmd.position = self.shaper.shape(&d.command, &self.torque);
            }
        }
        self.last_mode = cmd.mode;
        (cmd, d)
    }
}

/// The limits of the robot model's joints, in its joint order.
pub fn joint_limits(model: &capstep_robot::RobotModel) -> Vec<JointLimit> {
    model
        .joints()
        .map(|j| JointLimit {
            lower: j.lower,
            upper: j.upper,
            velocity: j.velocity,
            effort: j.effort,
        })
        .collect()
}

capstep_node::ports! {
    /// The servo's inputs.
    pub struct ServoInputs {
        /// The plans (their windows of validity).
        plans: Input<PatternPlan>,
        /// Joint targets.
        targets: Input<JointTargets>,
        /// Joint samples (the power-on posture, the torques).
        joints: Input<JointState>,
    }
}

capstep_node::ports! {
    /// The servo's outputs.
    pub struct ServoOutputs {
        /// The drives' command, every tick.
        command: Output<ServoCommand>,
        /// State and timing, every tick.
        status: Output<ServoStatus>,
    }
}

impl Node for ServoNode {
    type Inputs = ServoInputs;
    type Outputs = ServoOutputs;

    fn name(&self) -> &'static str {
        "servo"
    }

    fn ports(&self) -> (ServoInputs, ServoOutputs) {
        (
            ServoInputs {
                plans: Input::new(&PLAN_PATTERN),
                targets: Input::new(&IK_JOINTS).trigger(),
                joints: Input::new(&SENSORS_JOINTS),
            },
            ServoOutputs {
                command: Output::new(&SERVO_COMMAND),
                status: Output::new(&SERVO_STATUS),
            },
        )
    }

    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &ServoInputs,
        out: &mut ServoOutputs,
    ) -> Result<(), StepError> {
        let now = ctx.clock.now_ns();
        let period_us = self
            .last_step_ns
            .map_or(0.0, |last| now.saturating_sub(last) as f64 * 1e-3);
        self.last_step_ns = Some(now);
        for p in inputs.plans.samples() {
            self.on_plan(p);
        }
        for t in inputs.targets.samples() {
            self.on_targets(t);
        }
        for j in inputs.joints.samples() {
            self.on_joints(j);
        }
        let (cmd, d) = self.decide(ctx.tick);
        out.command.push(cmd);
        out.status.push(ServoStatus {
            state: d.state.code(),
            reason: HoldReason::code(d.reason),
            plan_age_ticks: d.plan_age_ticks,
            missed_ticks: ctx.missed_periods,
            period_us,
            ..ServoStatus::default()
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_common::servo::SOFT_START_SPEED_RADPS;

    fn joints(seq: u64, fresh: usize) -> JointState {
        let mut j = JointState {
            count: 13,
            ..JointState::default()
        };
        j.header.seq = seq;
        for k in 0..13 {
            j.fresh[k] = k < fresh;
            j.position[k] = 0.01 * k as f64 + 0.001 * seq as f64;
        }
        j
    }

    #[test]
    fn holds_the_first_complete_measured_posture_until_the_first_targets() {
        let model = capstep_robot::RobotModel::builtin().expect("model");
        let mut node = ServoNode::new(joint_limits(&model));
        assert_eq!(node.decide(0).0.mode, 0, "nothing measured: disabled");
        node.on_joints(&joints(1, 12));
        assert_eq!(
            node.decide(1).0.mode,
            0,
            "one joint not fresh: not a posture"
        );
        node.on_joints(&joints(2, 13));
        node.on_joints(&joints(3, 13));
        let (cmd, d) = node.decide(2);
        assert_eq!(d.state, ServoState::Inactive);
        assert_eq!((cmd.mode, cmd.count, cmd.hold_joints_seq), (2, 13, 2));
        assert_eq!(
            cmd.position,
            joints(2, 13).position,
            "the first complete sample"
        );
        // With a valid plan and fresh targets it follows them, from the held posture of its
        // damped drives (a power-on) at no more than the soft start's speed until it has met them
        // or 0.5 s passed (within each joint's range), then at each joint's speed limit.
        let reached = follow_from_power_on(&mut node, 3000);
        assert!(
            reached
                .iter()
                .all(|v| v.abs() <= SOFT_START_SPEED_RADPS + 1e-9),
            "{reached:?}"
        );
        assert!(node.limited() > 0);
    }

    /// Follows targets 0.53 rad (joint 3) and beyond the range (joint 5) from the posture
    /// `node` holds, from tick 3 for `ticks`; returns the fastest speed of each joint
    /// \[rad/s\] in the first 0.5 s (a soft start's longest) until it met its target, and checks
    /// the range and that they were met.
    fn follow_from_power_on(node: &mut ServoNode, ticks: u64) -> Vec<f64> {
        let model = capstep_robot::RobotModel::builtin().expect("model");
        node.on_plan(&PatternPlan {
            n: 100,
            ts: 0.1,
            first: 0.1,
            valid_from_tick: 3,
            ..PatternPlan::default()
        });
        let limits = joint_limits(&model);
        let mut t = JointTargets {
            count: 13,
            ..JointTargets::default()
        };
        t.position[3] = -0.5;
        t.position[5] = 10.0;
        let goal: Vec<f64> = (0..limits.len())
            .map(|k| t.position[k].clamp(limits[k].lower, limits[k].upper))
            .collect();
        let mut last = joints(2, 13).position;
        let mut fastest = vec![0.0_f64; limits.len()];
        for tick in 3..3 + ticks {
            t.header.tick = tick;
            node.on_targets(&t);
            let (cmd, _) = node.decide(tick);
            assert_eq!((cmd.mode, cmd.hold_joints_seq), (1, 0));
            let met = (0..limits.len()).all(|k| last[k] == goal[k]);
            for (k, l) in limits.iter().enumerate() {
                let v = (cmd.position[k] - last[k]).abs() / 1e-3;
                assert!(v <= l.velocity + 1e-9, "joint {k}: {v} rad/s");
                assert!((l.lower..=l.upper).contains(&cmd.position[k]));
                if !met && tick < 3 + 500 {
                    fastest[k] = fastest[k].max(v);
                }
            }
            last = cmd.position;
        }
        assert_eq!(last[3], -0.5, "reached");
        assert_eq!(last[5], limits[5].upper, "clamped to the range");
        fastest
    }

    #[test]
    fn drives_already_in_position_control_are_taken_over_at_the_joints_speed() {
        // A restarted servo: its first sample shows the drives holding the last life's command.
        let model = capstep_robot::RobotModel::builtin().expect("model");
        let mut node = ServoNode::new(joint_limits(&model));
        let mut j = joints(2, 13);
        j.drive_state = [capstep_can::protocol::DriveMode::Position as u8; MAX_JOINTS];
        node.on_joints(&j);
        // Met within 0.3 s, where the soft start's 0.5 rad/s would take 2.5 s (joint 5, 1.25 rad).
        let fastest = follow_from_power_on(&mut node, 300);
        assert!(fastest[3] > 3.0, "{fastest:?}");
    }

    #[test]
    fn the_newest_joint_sample_s_torques_limit_the_command() {
        let model = capstep_robot::RobotModel::builtin().expect("model");
        let limits = joint_limits(&model);
        let mut node = ServoNode::new(limits.clone());
        node.on_joints(&joints(1, 13));
        assert_eq!(node.decide(0).0.mode, 2, "holding the power-on posture");
        node.on_plan(&PatternPlan {
            n: 10,
            ts: 0.1,
            first: 0.1,
            valid_from_tick: 1,
            ..PatternPlan::default()
        });
        let mut t = JointTargets {
            count: 13,
            ..JointTargets::default()
        };
        let held = joints(1, 13).position;
        t.position = held;
        t.position[2] += 0.3;
        t.position[4] += 0.3;
        // Joint 2's drive at its torque limit in the sample, joint 4 not fresh in it.
        let mut j = joints(2, 13);
        j.effort[2] = limits[2].effort;
        j.fresh[4] = false;
        j.effort[4] = limits[4].effort;
        node.on_joints(&j);
        for tick in 1..50 {
            t.header.tick = tick;
            node.on_targets(&t);
            let (cmd, _) = node.decide(tick);
            assert_eq!(cmd.joints_seq, 2);
            assert_eq!(cmd.position[2], held[2], "tick {tick}: saturated, held");
            assert!(cmd.position[4] > held[4], "no torque known: follows");
        }
        // The next sample: the load eased, the command moves on.
        let mut j = joints(3, 13);
        j.effort[2] = 0.5 * limits[2].effort;
        node.on_joints(&j);
        t.header.tick = 50;
        node.on_targets(&t);
        let (cmd, _) = node.decide(50);
        assert_eq!(cmd.joints_seq, 3);
        assert!(cmd.position[2] > held[2]);
    }
}
