//! Capture-point control (paper section 2.5.1 and 3.2, eq. 18-22).
//!
//! The CP error `dxi = xi - xi_ref` is driven to zero by moving the desired ZMP:
//! `z_des = z_ref + k_cp dxi` (eq. 19), written `z_des = z_ref + dz` with `dz = k_cp dxi` (eq. 20).
//! If the robot realises `z_des`, eq. 17 for the robot and for the reference gives
//! `dxid = omega (dxi - (z_des - z_ref)) = -omega (k_cp - 1) dxi`: the error decays at the rate
//! `omega (k_cp - 1)`, which is the closed loop of eq. 18 and why `k_cp > 1` is required.
//! The same `dz` shifts the whole horizon, `Z_des = Z_ref + dZ` (eq. 21-22).

use crate::params::CpParams;

/// Capture-point controller with a dead zone on the error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CpController {
    feedback: bool,
    k_cp: f64,
    dead_zone: f64,
}

impl CpController {
    /// From validated parameters.
    pub fn new(params: &CpParams) -> Self {
        Self {
            feedback: params.feedback,
            k_cp: params.k_cp,
            dead_zone: params.dead_zone_m,
        }
    }

    /// `dz = k_cp * dead_zone(dxi)` (eq. 19-20). The dead zone is continuous: errors inside
    /// `+-dead_zone` give 0, larger ones are reduced by `dead_zone`, so `dz` never jumps.
    /// With feedback off it is 0.
    pub fn delta_zmp(&self, cp_error: f64) -> f64 {
        if !self.feedback {
            return 0.0;
        }
        self.k_cp * dead_zone(cp_error, self.dead_zone)
    }

    /// Decay rate of the CP error in closed loop, `omega (k_cp - 1)` [1/s].
    pub fn decay_rate(&self, omega: f64) -> f64 {
        omega * (self.k_cp - 1.0)
    }
}

/// Continuous dead zone of half-width `width`.
pub fn dead_zone(value: f64, width: f64) -> f64 {
    if value > width {
        value - width
    } else if value < -width {
        value + width
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lipm::cp_velocity;

    #[test]
    fn dead_zone_is_continuous_and_odd() {
        assert_eq!(dead_zone(0.005, 0.01), 0.0);
        assert_eq!(dead_zone(-0.01, 0.01), 0.0);
        assert!((dead_zone(0.03, 0.01) - 0.02).abs() < 1e-15);
        assert!((dead_zone(-0.03, 0.01) + 0.02).abs() < 1e-15);
    }

    #[test]
    fn cp_error_decays_at_omega_times_k_minus_one() {
        // Robot and reference CP both follow eq. 17; the robot realises z_des of eq. 19.
        let omega = (9.81f64 / 0.77).sqrt();
        for k_cp in [1.5, 2.0, 3.0] {
            let ctl = CpController::new(&CpParams {
                feedback: true,
                k_cp,
                dead_zone_m: 0.0,
                filter_cutoff_hz: 3.56,
                ..crate::params::WalkingParams::paper().cp
            });
            let (mut xi, mut xi_ref) = (0.08, 0.0);
            let dt = 1e-5;
            let t_end = 0.5;
            let steps = (t_end / dt) as usize;
            for i in 0..steps {
                // A reference ZMP that moves, to show the law does not depend on it.
                let z_ref = 0.05 * (i as f64 * dt * 3.0).sin();
                let z_des = z_ref + ctl.delta_zmp(xi - xi_ref);
                xi += dt * cp_velocity(xi, z_des, omega);
                xi_ref += dt * cp_velocity(xi_ref, z_ref, omega);
            }
            let expected = 0.08 * (-ctl.decay_rate(omega) * t_end).exp();
            let got = xi - xi_ref;
            assert!(
                (got - expected).abs() < 1e-4 * 0.08,
                "k_cp {k_cp}: {got} vs {expected}"
            );
        }
    }

    #[test]
    fn gain_below_one_would_diverge() {
        // The same loop with k_cp = 0.5 (refused by validation) grows: the bound is meaningful.
        let omega = (9.81f64 / 0.77).sqrt();
        let ctl = CpController {
            feedback: true,
            k_cp: 0.5,
            dead_zone: 0.0,
        };
        let mut e = 0.01;
        for _ in 0..1000 {
            e += 1e-3 * cp_velocity(e, ctl.delta_zmp(e), omega);
        }
        assert!(e > 0.05);
    }
}
