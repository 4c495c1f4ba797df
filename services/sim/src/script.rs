//! Scripted joint targets for open-loop tests of the robot on its bus (no walking controller):
//! stand still, or shift the weight onto one foot, lift the other, put it down, and do the same
//! on the other side. Targets come from the leg IK of the robot model.

use capstep_common::params::{Bound, ParamError, range};
use capstep_robot::{LegIk, LegIkError, RobotModel, Side, stand};
use nalgebra::{Isometry3, Vector3};

/// Which script.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ScriptKind {
    /// Hold the standing posture.
    Stand,
    /// Weight shift and one step in place with each foot.
    StepInPlace,
}

/// A script's settings (`[script]` of a `capstep sim` scenario).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptConfig {
    /// What to do.
    pub kind: ScriptKind,
    /// Standing still before the first move \[s\].
    pub start_s: f64,
    /// Duration of one weight shift \[s\].
    pub shift_s: f64,
    /// Duration of lifting (and of lowering) a foot \[s\].
    pub lift_s: f64,
    /// Time the foot stays up \[s\].
    pub hold_s: f64,
    /// Sole clearance at the top \[m\].
    pub step_height_m: f64,
}

impl ScriptConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`ParamError`] naming the key.
    pub fn validate(&self) -> Result<(), ParamError> {
        use Bound::{Closed, Open};
        range(
            "script.start_s",
            self.start_s,
            Closed(0.0),
            Closed(60.0),
            "s",
        )?;
        range(
            "script.shift_s",
            self.shift_s,
            Closed(0.3),
            Closed(10.0),
            "s",
        )?;
        range("script.lift_s", self.lift_s, Closed(0.1), Closed(5.0), "s")?;
        range("script.hold_s", self.hold_s, Closed(0.0), Closed(10.0), "s")?;
        range(
            "script.step_height_m",
            self.step_height_m,
            Open(0.0),
            Closed(0.15),
            "m",
        )?;
        Ok(())
    }

    /// Time the script takes after its start \[s\].
    pub fn length_s(&self) -> f64 {
        match self.kind {
            ScriptKind::Stand => 0.0,
            // Per side: shift over, lift, hold, lower, shift back.
            ScriptKind::StepInPlace => 2.0 * (2.0 * self.shift_s + 2.0 * self.lift_s + self.hold_s),
        }
    }
}

/// Joint targets over time.
#[derive(Debug, Clone)]
pub struct Script {
    ik: LegIk,
    config: ScriptConfig,
    pelvis: Isometry3<f64>,
    half_width: f64,
    /// Pelvis shift that puts the CoM over a sole centre (positive: over the left sole).
    shift: f64,
    q_stand: Vec<f64>,
}

fn smooth(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    0.5 - 0.5 * (std::f64::consts::PI * s).cos()
}

impl Script {
    /// Prepares the script for the standing posture of `com_height` and `half_width`.
    ///
    /// # Errors
    /// [`LegIkError`] when the posture or a shifted one cannot be reached.
    pub fn new(
        model: &RobotModel,
        config: ScriptConfig,
        com_height: f64,
        half_width: f64,
    ) -> Result<Self, LegIkError> {
        let (pelvis, q_stand) = stand(model, com_height, half_width)?;
        let mut s = Self {
            ik: LegIk::new(model)?,
            config,
            pelvis,
            half_width,
            shift: 0.0,
            q_stand,
        };
        // Fixed-point on the pelvis shift: CoM y over the left sole with the right foot up.
        let mut shift = half_width;
        for _ in 0..20 {
            let q = s.posture(shift, Side::Right, config.step_height_m)?;
            let p = s.pelvis_at(shift);
            let com = model.com(&model.stance(&p, &q));
            shift += half_width - com.y;
        }
        s.shift = shift;
        Ok(s)
    }

    fn pelvis_at(&self, shift: f64) -> Isometry3<f64> {
        Isometry3::translation(0.0, shift, 0.0) * self.pelvis
    }

    fn posture(&self, shift: f64, lifted: Side, height: f64) -> Result<Vec<f64>, LegIkError> {
        let pelvis = self.pelvis_at(shift);
        let mut q = self.q_stand.clone();
        for side in [Side::Right, Side::Left] {
            let y = match side {
                Side::Right => -self.half_width,
                Side::Left => self.half_width,
            };
            let z = if side == lifted { height } else { 0.0 };
            let sole = Isometry3::translation(0.0, y, z);
            self.ik.solve(side, &pelvis, &sole, &mut q)?;
        }
        Ok(q)
    }

    /// Pelvis shift (+: left) and which foot is up how far, at time `t`.
    fn phase(&self, t: f64) -> (f64, Side, f64) {
        let c = &self.config;
        let mut t = t - c.start_s;
        if c.kind == ScriptKind::Stand || t < 0.0 {
            return (0.0, Side::Right, 0.0);
        }
        let side_len = 2.0 * c.shift_s + 2.0 * c.lift_s + c.hold_s;
        // First the right foot steps (weight on the left), then the left.
        for (lifted, sign) in [(Side::Right, 1.0), (Side::Left, -1.0)] {
            if t < side_len {
                let shift = sign * self.shift;
                let h = c.step_height_m;
                let up = c.shift_s;
                let top = up + c.lift_s;
                let down = top + c.hold_s;
                let back = down + c.lift_s;
                return if t < up {
                    (shift * smooth(t / c.shift_s), lifted, 0.0)
                } else if t < top {
                    (shift, lifted, h * smooth((t - up) / c.lift_s))
                } else if t < down {
                    (shift, lifted, h)
                } else if t < back {
                    (shift, lifted, h * (1.0 - smooth((t - down) / c.lift_s)))
                } else {
                    (shift * (1.0 - smooth((t - back) / c.shift_s)), lifted, 0.0)
                };
            }
            t -= side_len;
        }
        (0.0, Side::Right, 0.0)
    }

    /// Joint positions at time `t` and their rates (dof order).
    ///
    /// # Errors
    /// [`LegIkError`] if a posture of the script is unreachable (ruled out at construction for
    /// the extreme postures).
    pub fn targets(&self, t: f64) -> Result<(Vec<f64>, Vec<f64>), LegIkError> {
        let at = |t: f64| {
            let (shift, side, h) = self.phase(t);
            self.posture(shift, side, h)
        };
        let dt = 5e-4;
        let q = at(t)?;
        let (a, b) = (at(t - dt)?, at(t + dt)?);
        let qd = a
            .iter()
            .zip(&b)
            .map(|(a, b)| (b - a) / (2.0 * dt))
            .collect();
        Ok((q, qd))
    }

    /// The servo command of time `t`: the targets in position mode.
    ///
    /// # Errors
    /// As [`Self::targets`].
    pub fn command(&self, t: f64) -> Result<capstep_msg::ServoCommand, LegIkError> {
        let (q, qd) = self.targets(t)?;
        let n = q.len().min(capstep_msg::MAX_JOINTS);
        let mut cmd = capstep_msg::ServoCommand {
            count: n as u32,
            mode: 1,
            ..capstep_msg::ServoCommand::default()
        };
        cmd.position[..n].copy_from_slice(&q[..n]);
        cmd.velocity[..n].copy_from_slice(&qd[..n]);
        Ok(cmd)
    }

    /// The standing pelvis pose.
    pub fn pelvis(&self) -> Isometry3<f64> {
        self.pelvis
    }

    /// The standing joint positions.
    pub fn standing(&self) -> &[f64] {
        &self.q_stand
    }

    /// Planned sole height of each foot (right, left) at `t`.
    pub fn sole_heights(&self, t: f64) -> [f64; 2] {
        let (_, side, h) = self.phase(t);
        match side {
            Side::Right => [h, 0.0],
            Side::Left => [0.0, h],
        }
    }

    /// Pelvis shift (+: left) at `t`.
    pub fn shift_at(&self, t: f64) -> Vector3<f64> {
        Vector3::new(0.0, self.phase(t).0, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_in_place_lifts_each_foot_once_over_the_other() {
        let model = RobotModel::builtin().expect("model");
        let c = ScriptConfig {
            kind: ScriptKind::StepInPlace,
            start_s: 1.0,
            shift_s: 1.0,
            lift_s: 0.5,
            hold_s: 0.5,
            step_height_m: 0.05,
        };
        c.validate().expect("valid");
        let s = Script::new(&model, c, 0.77, 0.11).expect("script");
        assert!(s.shift > 0.05 && s.shift < 0.15, "shift {}", s.shift);
        // Right foot at the top, CoM over the left sole.
        let t = 1.0 + 1.0 + 0.5 + 0.25;
        assert_eq!(s.sole_heights(t), [0.05, 0.0]);
        let (q, _) = s.targets(t).expect("targets");
        let st = model.stance(&s.pelvis_at(s.shift_at(t).y), &q);
        assert!((model.com(&st).y - 0.11).abs() < 1e-6);
        let right = st[model.link("r_sole").expect("sole")].translation.vector;
        assert!((right.z - 0.05).abs() < 1e-9);
        // Then the left foot, and standing again at the end.
        assert_eq!(s.sole_heights(1.0 + c.length_s() / 2.0 + 1.75), [0.0, 0.05]);
        let (end, _) = s.targets(1.0 + c.length_s() + 0.1).expect("end");
        for (a, b) in end.iter().zip(s.standing()) {
            assert!((a - b).abs() < 1e-9);
        }
    }
}

capstep_node::ports! {
    /// The script's output.
    pub struct ScriptOutputs {
        /// The drives' commands, every tick.
        command: Output<capstep_msg::ServoCommand>,
    }
}

/// The script as a node: each tick, the command of the time since its first step, in the place
/// of the servo.
#[derive(Debug)]
pub struct ScriptNode {
    script: Script,
    start: u64,
}

impl ScriptNode {
    /// Runs `script`.
    pub fn new(script: Script) -> Self {
        Self { script, start: 0 }
    }
}

impl capstep_node::Node for ScriptNode {
    type Inputs = ();
    type Outputs = ScriptOutputs;

    fn name(&self) -> &'static str {
        "script"
    }

    fn ports(&self) -> ((), ScriptOutputs) {
        (
            (),
            ScriptOutputs {
                command: capstep_node::Output::new(&capstep_msg::topics::SERVO_COMMAND),
            },
        )
    }

    fn activate(&mut self, tick: u64) {
        self.start = tick;
    }

    fn step(
        &mut self,
        ctx: &capstep_node::Context<'_>,
        _: &(),
        out: &mut ScriptOutputs,
    ) -> Result<(), capstep_node::StepError> {
        let t = ctx.tick.saturating_sub(self.start) as f64 * 1e-3;
        out.command.push(self.script.command(t)?);
        Ok(())
    }
}
