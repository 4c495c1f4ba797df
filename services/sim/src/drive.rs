//! A simulated joint drive as the robot's drives behave on the bus: it latches the last command,
//! runs its own position loop (or passes a torque through) at 1 kHz, limits the torque, answers
//! every sync with its feedback, and falls back to a damped safe mode when commands stop.

use capstep_can::protocol::{
    DriveCommand, DriveFeedback, DriveMode, DriveStatus, FAULT_POSITION_LIMIT, FAULT_TORQUE_LIMIT,
    FAULT_WATCHDOG,
};

/// Gains and limits of a drive.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DriveParams {
    /// Position gain [N m/rad].
    pub kp: f64,
    /// Velocity gain [N m s/rad].
    pub kd: f64,
    /// Damping in the safe mode [N m s/rad].
    pub safe_damping: f64,
    /// Time without a command after which the drive goes to the safe mode \[ms\].
    pub watchdog_ms: u32,
}

/// One drive.
#[derive(Debug, Clone)]
pub struct Drive {
    params: DriveParams,
    torque_limit: f64,
    lower: f64,
    upper: f64,
    command: Option<DriveCommand>,
    /// A command arrived since the last sync.
    new_command: bool,
    last_command_tick: Option<u64>,
    mode: DriveMode,
    faults: u8,
    counter: u8,
    last_torque: f64,
}

impl Drive {
    /// A drive for a joint with these limits, damped until its first command.
    pub fn new(params: DriveParams, torque_limit: f64, lower: f64, upper: f64) -> Self {
        Self {
            params,
            torque_limit,
            lower,
            upper,
            command: None,
            new_command: false,
            last_command_tick: None,
            mode: DriveMode::Damped,
            faults: 0,
            counter: 0,
            last_torque: 0.0,
        }
    }

    /// A command arrived; the drive latches it at the next sync. After a watchdog fault the drive
    /// stays damped until it is reset by a command in [`DriveMode::Off`]: it never jumps back to
    /// a stale target by itself.
    pub fn on_command(&mut self, c: DriveCommand) {
        self.new_command = true;
        if self.faults & FAULT_WATCHDOG != 0 {
            if c.mode == DriveMode::Off {
                self.faults &= !FAULT_WATCHDOG;
                self.mode = DriveMode::Off;
            }
            return;
        }
        self.mode = c.mode;
        self.command = Some(c);
    }

    /// The torque for sync tick `tick` from the joint's position and velocity [N m].
    pub fn torque(&mut self, q: f64, qd: f64, tick: u64) -> f64 {
        if std::mem::take(&mut self.new_command) {
            self.last_command_tick = Some(tick);
        }
        let silent = self
            .last_command_tick
            .is_none_or(|t| tick.saturating_sub(t) > u64::from(self.params.watchdog_ms));
        if silent && self.last_command_tick.is_some() && self.faults & FAULT_WATCHDOG == 0 {
            self.faults |= FAULT_WATCHDOG;
            self.mode = DriveMode::Damped;
        }
        if q < self.lower - 0.02 || q > self.upper + 0.02 {
            self.faults |= FAULT_POSITION_LIMIT;
        }
        let raw = match (self.mode, self.command) {
            (DriveMode::Position, Some(c)) => {
                self.params.kp * (c.position - q) + self.params.kd * (c.velocity - qd) + c.torque_ff
            }
            (DriveMode::Torque, Some(c)) => c.torque_ff,
            (DriveMode::Off, _) => 0.0,
            _ => -self.params.safe_damping * qd,
        };
        let tau = raw.clamp(-self.torque_limit, self.torque_limit);
        if tau != raw {
            self.faults |= FAULT_TORQUE_LIMIT;
        } else {
            self.faults &= !FAULT_TORQUE_LIMIT;
        }
        self.last_torque = tau;
        tau
    }

    /// The feedback frame's content for the measured position and velocity.
    pub fn feedback(&mut self, q: f64, qd: f64) -> DriveFeedback {
        self.counter = (self.counter + 1) & 0xf;
        DriveFeedback {
            position: q,
            velocity: qd,
            torque: self.last_torque,
            state: if self.faults & FAULT_WATCHDOG != 0 {
                DriveMode::Fault
            } else {
                self.mode
            },
            counter: self.counter,
        }
    }

    /// The status frame's content at `tick`.
    pub fn status(&self, tick: u64) -> DriveStatus {
        DriveStatus {
            faults: self.faults,
            temperature: 35.0,
            bus_voltage: 48.0,
            command_age_ms: self
                .last_command_tick
                .map_or(65535.0, |t| tick.saturating_sub(t).min(65535) as f64),
        }
    }

    /// Mode it runs in now.
    pub fn mode(&self) -> DriveMode {
        self.mode
    }

    /// Fault bits.
    pub fn faults(&self) -> u8 {
        self.faults
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive() -> Drive {
        Drive::new(
            DriveParams {
                kp: 1000.0,
                kd: 10.0,
                safe_damping: 20.0,
                watchdog_ms: 20,
            },
            100.0,
            -1.0,
            1.0,
        )
    }

    fn cmd(mode: DriveMode, position: f64) -> DriveCommand {
        DriveCommand {
            position,
            velocity: 0.0,
            torque_ff: 0.0,
            mode,
            counter: 0,
        }
    }

    #[test]
    fn position_loop_limits_torque() {
        let mut d = drive();
        assert_eq!(d.torque(0.0, 1.0, 0), -20.0, "damped before any command");
        d.on_command(cmd(DriveMode::Position, 0.05));
        assert!((d.torque(0.0, 0.0, 1) - 50.0).abs() < 1e-9);
        d.on_command(cmd(DriveMode::Position, 0.5));
        assert_eq!(d.torque(0.0, 0.0, 2), 100.0);
        assert_ne!(d.faults() & FAULT_TORQUE_LIMIT, 0);
    }

    #[test]
    fn torque_mode_passes_the_feed_forward_within_the_limit() {
        let mut d = drive();
        let mut c = cmd(DriveMode::Torque, 0.7);
        c.torque_ff = 42.0;
        d.on_command(c);
        // The position set-point plays no part in torque mode.
        assert_eq!(d.torque(0.3, 1.0, 0), 42.0);
        c.torque_ff = -250.0;
        d.on_command(c);
        assert_eq!(
            d.torque(0.3, 1.0, 1),
            -100.0,
            "limited to the joint's torque"
        );
        assert_eq!(d.mode(), DriveMode::Torque);
        d.on_command(cmd(DriveMode::Off, 0.0));
        assert_eq!(d.torque(0.3, 1.0, 2), 0.0, "off: no torque");
    }

    #[test]
    fn watchdog_damps_and_latches_until_reset() {
        let mut d = drive();
        // Latched at the sync of tick 1000 (bus ticks are absolute).
        d.on_command(cmd(DriveMode::Position, 0.1));
        assert!(d.torque(0.0, 0.0, 1000) > 0.0);
        assert!(d.torque(0.0, 0.0, 1020) > 0.0, "within the watchdog time");
        assert_eq!(
            d.torque(0.0, 2.0, 1021),
            -40.0,
            "damped after 20 ms of silence"
        );
        assert_eq!(d.feedback(0.0, 2.0).state, DriveMode::Fault);
        d.on_command(cmd(DriveMode::Position, 0.1));
        assert_eq!(
            d.torque(0.0, 0.0, 1022),
            0.0,
            "a position command does not clear it"
        );
        d.on_command(cmd(DriveMode::Off, 0.0));
        d.on_command(cmd(DriveMode::Position, 0.1));
        assert!(d.torque(0.0, 0.0, 1024) > 0.0, "reset by Off, then follows");
        assert_eq!(d.faults() & FAULT_WATCHDOG, 0);
    }
}
