//! Damping controller of the stabilizer (paper section 3.5, eq. 25):
//! `deltad = k_damping (sigma_d - sigma_m) - delta / T_r`.
//!
//! `sigma` is a foot force [N] or torque [N m] and `delta` the correction of the foot's height [m]
//! or angle [rad] that the whole-body IK adds. `T_r` pulls `delta` back to the neutral point: small
//! in swing (retrieve it quickly), larger in support.

use crate::params::StabilizerParams;

/// One damping controller (one force or torque channel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampingController {
    gain: f64,
    tr_support: f64,
    tr_swing: f64,
    delta: f64,
}

impl DampingController {
    /// From validated parameters, at the neutral point.
    pub fn new(params: &StabilizerParams) -> Self {
        Self {
            gain: params.damping_gain,
            tr_support: params.recovery_time_support_s,
            tr_swing: params.recovery_time_swing_s,
            delta: 0.0,
        }
    }

    /// Advances eq. 25 by `dt` [s] with `desired` and `measured` held over the step; the update
    /// is the exact solution of the linear ODE, stable for any `dt`. Non-finite inputs leave the
    /// state unchanged.
    pub fn update(&mut self, dt: f64, desired: f64, measured: f64, swing: bool) -> f64 {
        let tr = if swing {
            self.tr_swing
        } else {
            self.tr_support
        };
        let err = desired - measured;
        if !(dt.is_finite() && dt >= 0.0 && err.is_finite()) {
            return self.delta;
        }
        let decay = (-dt / tr).exp();
        self.delta = decay * self.delta + tr * (1.0 - decay) * self.gain * err;
        self.delta
    }

    /// Current correction.
    pub fn delta(&self) -> f64 {
        self.delta
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> StabilizerParams {
        StabilizerParams {
            damping_gain: 0.001,
            recovery_time_support_s: 0.5,
            recovery_time_swing_s: 0.05,
        }
    }

    #[test]
    fn matches_eq_25_integrated_finely() {
        let mut exact = DampingController::new(&params());
        let mut euler = 0.0;
        let p = params();
        for k in 0..2000 {
            let meas = 100.0 * (k as f64 * 0.001).sin();
            exact.update(0.001, 150.0, meas, false);
            for _ in 0..100 {
                euler +=
                    1e-5 * (p.damping_gain * (150.0 - meas) - euler / p.recovery_time_support_s);
            }
        }
        assert!(
            (exact.delta() - euler).abs() < 1e-6,
            "{} vs {euler}",
            exact.delta()
        );
    }

    #[test]
    fn steady_state_and_return_to_neutral() {
        let mut c = DampingController::new(&params());
        for _ in 0..10_000 {
            c.update(0.001, 10.0, 0.0, false);
        }
        // Steady state of eq. 25: delta = k T_r (sigma_d - sigma_m).
        assert!((c.delta() - 0.001 * 0.5 * 10.0).abs() < 1e-9);
        // In swing with no error it returns to neutral with T_r = 0.05 s.
        for _ in 0..50 {
            c.update(0.001, 0.0, 0.0, true);
        }
        assert!((c.delta() - 0.005 * (-1.0f64).exp()).abs() < 1e-9);
        assert_eq!(c.update(0.001, f64::NAN, 0.0, true), c.delta());
    }
}
