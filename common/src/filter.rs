//! First-order low-pass filter (paper section 3.6: the CP error is filtered with a 3.56 Hz
//! cut-off at 200 Hz).

/// Why a filter could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// The cut-off must lie in (0, sample rate / 2).
    #[error("cut-off {cutoff_hz} Hz must lie in (0, {nyquist_hz}) Hz for a {sample_hz} Hz filter")]
    BadCutoff {
        /// Requested cut-off \[Hz\].
        cutoff_hz: f64,
        /// Sample rate \[Hz\].
        sample_hz: f64,
        /// Half the sample rate \[Hz\].
        nyquist_hz: f64,
    },
}

/// `y_k = y_{k-1} + a (x_k - y_{k-1})` with `a = 1 - exp(-2 pi f_c / f_s)`: the exact discrete
/// pole of `1 / (1 + s / (2 pi f_c))`. The first sample initialises the state, so there is no
/// start-up transient from zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    a: f64,
    y: Option<f64>,
    /// Non-finite samples in a row, and how many are bridged by holding the output.
    bad: u32,
    max_hold: u32,
}

impl LowPass {
    /// A filter with cut-off `cutoff_hz` for samples at `sample_hz`.
    pub fn new(cutoff_hz: f64, sample_hz: f64) -> Result<Self, FilterError> {
        let nyquist_hz = sample_hz / 2.0;
        if !(cutoff_hz.is_finite()
            && sample_hz.is_finite()
            && cutoff_hz > 0.0
            && cutoff_hz < nyquist_hz)
        {
            return Err(FilterError::BadCutoff {
                cutoff_hz,
                sample_hz,
                nyquist_hz,
            });
        }
        // One time constant: longer than that, the held value says nothing about the input.
        let tau_samples = sample_hz / (2.0 * std::f64::consts::PI * cutoff_hz);
        Ok(Self {
            a: 1.0 - (-2.0 * std::f64::consts::PI * cutoff_hz / sample_hz).exp(),
            y: None,
            bad: 0,
            max_hold: tau_samples.ceil().max(1.0) as u32,
        })
    }

    /// Filters one sample. A non-finite sample is ignored and the last output returned, so one
    /// bad value cannot poison the state; after more than one time constant of them in a row the
    /// state is forgotten (output 0) and the next finite sample starts the filter again, instead
    /// of holding a value that no longer says anything.
    pub fn update(&mut self, x: f64) -> f64 {
        if !x.is_finite() {
            self.bad = self.bad.saturating_add(1);
            if self.bad > self.max_hold {
                self.y = None;
            }
            return self.y.unwrap_or(0.0);
        }
        self.bad = 0;
        let y = match self.y {
            None => x,
            Some(y) => y + self.a * (x - y),
        };
        self.y = Some(y);
        y
    }

    /// Last output (0 before the first sample).
    pub fn value(&self) -> f64 {
        self.y.unwrap_or(0.0)
    }

    /// Forgets the state.
    pub fn reset(&mut self) {
        self.y = None;
        self.bad = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_of_bad_samples_is_bridged_for_one_time_constant_then_forgotten() {
        let mut f = LowPass::new(3.56, 200.0).expect("filter");
        for _ in 0..200 {
            f.update(0.05);
        }
        // 200 / (2 pi 3.56) = 8.9 samples: nine are bridged with the last output.
        for k in 0..9 {
            assert_eq!(f.update(f64::NAN), f.value(), "sample {k}");
            assert!((f.value() - 0.05).abs() < 1e-9);
        }
        assert_eq!(f.update(f64::INFINITY), 0.0);
        assert_eq!(f.value(), 0.0);
        // The next finite sample starts it again, with no transient from the old state.
        assert_eq!(f.update(-0.02), -0.02);
        // A single bad sample in between is still ignored.
        assert_eq!(f.update(f64::NAN), -0.02);
        assert_eq!(f.update(-0.02), -0.02);
    }

    #[test]
    fn step_response_has_the_time_constant_of_the_cutoff() {
        let mut f = LowPass::new(3.56, 200.0).expect("filter");
        f.update(0.0);
        let tau = 1.0 / (2.0 * std::f64::consts::PI * 3.56);
        let n = (tau * 200.0).round() as usize;
        let mut y = 0.0;
        for _ in 0..n {
            y = f.update(1.0);
        }
        // One time constant: 1 - 1/e, to the rounding of tau to whole samples.
        assert!((y - (1.0 - (-1.0f64).exp())).abs() < 0.02, "{y}");
    }

    #[test]
    fn gain_at_cutoff_is_minus_3_db() {
        let fs = 200.0;
        let fc = 3.56;
        let mut f = LowPass::new(fc, fs).expect("filter");
        let mut peak: f64 = 0.0;
        for k in 0..4000 {
            let t = k as f64 / fs;
            let y = f.update((2.0 * std::f64::consts::PI * fc * t).sin());
            if k > 2000 {
                peak = peak.max(y.abs());
            }
        }
        assert!((peak - 0.5f64.sqrt()).abs() < 0.02, "{peak}");
    }

    #[test]
    fn bad_cutoff_and_bad_samples() {
        assert!(LowPass::new(150.0, 200.0).is_err());
        assert!(LowPass::new(0.0, 200.0).is_err());
        assert!(LowPass::new(f64::NAN, 200.0).is_err());
        let mut f = LowPass::new(3.56, 200.0).expect("filter");
        f.update(1.0);
        assert_eq!(f.update(f64::NAN), 1.0);
        assert_eq!(f.value(), 1.0);
    }
}
