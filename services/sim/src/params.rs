//! The simulator's parameters (`services/sim/config/sim.toml`), with a scenario's overrides.

use crate::drive::DriveParams;
use capstep_common::params::{
    Bound, ParamError, deserialize_table, merge_tables, parse_toml_table, range,
};

/// The documented defaults, compiled in.
pub const DEFAULT_SIM_TOML: &str = include_str!("../config/sim.toml");

/// Physics settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Physics {
    /// MuJoCo step \[s\]; must be the bus tick.
    pub timestep_s: f64,
    /// Sole-ground friction coefficient.
    pub friction: f64,
}

/// Drive settings (all joints).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Drives {
    /// Position gain [N m/rad].
    pub kp: f64,
    /// Velocity gain [N m s/rad].
    pub kd: f64,
    /// Safe-mode damping [N m s/rad].
    pub safe_damping: f64,
    /// Watchdog time \[ms\].
    pub watchdog_ms: u32,
    /// Reflected rotor inertia [kg m^2].
    pub armature_kgm2: f64,
}

/// Sensor noise (standard deviations) and latency.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Sensors {
    /// Noise seed.
    pub seed: u64,
    /// \[rad\]
    pub joint_position_noise_rad: f64,
    /// [rad/s]
    pub joint_velocity_noise_radps: f64,
    /// [rad/s]
    pub gyro_noise_radps: f64,
    /// A constant error of the gyro about its vertical, which gravity cannot show [rad/s].
    pub gyro_yaw_bias_radps: f64,
    /// [m/s^2]
    pub accel_noise_mps2: f64,
    /// \[N\]
    pub force_noise_n: f64,
    /// [N m]
    pub torque_noise_nm: f64,
    /// Ticks of delay of joint feedback.
    pub joint_latency_ticks: u32,
    /// Ticks of delay of the IMU.
    pub imu_latency_ticks: u32,
    /// Ticks of delay of the F/T sensors.
    pub ft_latency_ticks: u32,
}

/// All simulator parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimParams {
    /// Physics.
    pub physics: Physics,
    /// Drives.
    pub drives: Drives,
    /// Sensors.
    pub sensors: Sensors,
}

/// Most ticks of sensor latency the simulator models.
pub const MAX_LATENCY_TICKS: u32 = 20;

impl SimParams {
    /// The defaults with `overrides` (a table shaped like the file, e.g. a scenario's `[sim]`).
    ///
    /// # Errors
    /// [`ParamError`] naming the key (`sim.` prefixed) and its allowed range.
    pub fn with_overrides(overrides: &toml::Table) -> Result<Self, ParamError> {
        let mut base = parse_toml_table(DEFAULT_SIM_TOML)?;
        merge_tables(&mut base, overrides, "sim")?;
        let p: SimParams = deserialize_table(base)?;
        p.validate()?;
        Ok(p)
    }

    /// The defaults.
    ///
    /// # Errors
    /// Only if the shipped file is broken, which the crate's tests rule out.
    pub fn defaults() -> Result<Self, ParamError> {
        Self::with_overrides(&toml::Table::new())
    }

    /// Checks every value.
    ///
    /// # Errors
    /// [`ParamError::OutOfRange`] for the first value out of range.
    pub fn validate(&self) -> Result<(), ParamError> {
        use Bound::{Closed, Open};
        let (p, d, s) = (&self.physics, &self.drives, &self.sensors);
        range(
            "sim.physics.timestep_s",
            p.timestep_s,
            Closed(0.001),
            Closed(0.001),
            "s",
        )?;
        range(
            "sim.physics.friction",
            p.friction,
            Open(0.0),
            Closed(2.0),
            "",
        )?;
        range(
            "sim.drives.kp",
            d.kp,
            Closed(0.0),
            Closed(20000.0),
            "N m/rad",
        )?;
        range(
            "sim.drives.kd",
            d.kd,
            Closed(0.0),
            Closed(500.0),
            "N m s/rad",
        )?;
        range(
            "sim.drives.safe_damping",
            d.safe_damping,
            Closed(0.0),
            Closed(500.0),
            "N m s/rad",
        )?;
        range(
            "sim.drives.watchdog_ms",
            f64::from(d.watchdog_ms),
            Closed(2.0),
            Closed(1000.0),
            "ms",
        )?;
        range(
            "sim.drives.armature_kgm2",
            d.armature_kgm2,
            Closed(0.0),
            Closed(2.0),
            "kg m^2",
        )?;
        for (key, v) in [
            (
                "sim.sensors.joint_position_noise_rad",
                s.joint_position_noise_rad,
            ),
            (
                "sim.sensors.joint_velocity_noise_radps",
                s.joint_velocity_noise_radps,
            ),
            ("sim.sensors.gyro_noise_radps", s.gyro_noise_radps),
            ("sim.sensors.accel_noise_mps2", s.accel_noise_mps2),
            ("sim.sensors.force_noise_n", s.force_noise_n),
            ("sim.sensors.torque_noise_nm", s.torque_noise_nm),
        ] {
            range(key, v, Closed(0.0), Closed(10.0), "")?;
        }
        range(
            "sim.sensors.gyro_yaw_bias_radps",
            s.gyro_yaw_bias_radps,
            Closed(-1.0),
            Closed(1.0),
            "rad/s",
        )?;
        for (key, v) in [
            ("sim.sensors.joint_latency_ticks", s.joint_latency_ticks),
            ("sim.sensors.imu_latency_ticks", s.imu_latency_ticks),
            ("sim.sensors.ft_latency_ticks", s.ft_latency_ticks),
        ] {
            range(
                key,
                f64::from(v),
                Closed(0.0),
                Closed(f64::from(MAX_LATENCY_TICKS)),
                "ticks",
            )?;
        }
        Ok(())
    }

    /// The drive parameters.
    pub fn drive(&self) -> DriveParams {
        DriveParams {
            kp: self.drives.kp,
            kd: self.drives.kd,
            safe_damping: self.drives.safe_damping,
            watchdog_ms: self.drives.watchdog_ms,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_parse_and_overrides_are_checked() {
        let p = SimParams::defaults().expect("defaults");
        assert_eq!(p.physics.timestep_s, 0.001);
        let over: toml::Table = "drives = { kp = 100.0 }".parse().expect("toml");
        assert_eq!(
            SimParams::with_overrides(&over)
                .expect("override")
                .drives
                .kp,
            100.0
        );
        let bad: toml::Table = "drives = { kp = -1.0 }".parse().expect("toml");
        let e = SimParams::with_overrides(&bad).expect_err("range");
        assert!(e.to_string().contains("sim.drives.kp"), "{e}");
        let unknown: toml::Table = "drives = { kq = 1.0 }".parse().expect("toml");
        let e = SimParams::with_overrides(&unknown).expect_err("unknown");
        assert!(e.to_string().contains("sim.drives.kq"), "{e}");
    }
}
