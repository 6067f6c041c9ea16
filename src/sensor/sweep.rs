//! Sequential gating: the gates of a sweep of delays, rounded to the
//! picosecond exactly as the device's UndGateSweep features step them.

use super::GateSpec;

/// Why a gate sweep is invalid.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SweepError {
    #[error("a gate sweep needs at least one step")]
    NoSteps,
    #[error("a one-step sweep cannot include both ends {start_ps} ps and {end_ps} ps")]
    OneStepTwoEnds { start_ps: u64, end_ps: u64 },
}

/// Sequential gating: `steps` gates of width `width_ps` whose delays go
/// from `start_delay_ps` to `end_delay_ps`, both included, evenly spaced
/// (rounded to the picosecond); `end < start` sweeps backwards. One step
/// needs `start == end`.
pub fn sweep(start_delay_ps: u64, end_delay_ps: u64, steps: u32, width_ps: u64) -> Result<GateSweep, SweepError> {
    if steps == 0 {
        return Err(SweepError::NoSteps);
    }
    if steps == 1 && start_delay_ps != end_delay_ps {
        return Err(SweepError::OneStepTwoEnds { start_ps: start_delay_ps, end_ps: end_delay_ps });
    }
    Ok(GateSweep { start: start_delay_ps, end: end_delay_ps, steps, width_ps, rise_ps: 0, fall_ps: 0, next: 0 })
}

/// The gates of a sweep, in order (see [`sweep`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GateSweep {
    start: u64,
    end: u64,
    steps: u32,
    width_ps: u64,
    rise_ps: u32,
    fall_ps: u32,
    next: u32,
}

impl GateSweep {
    /// The same sweep with trapezoidal gates.
    pub fn with_ramps(mut self, rise_ps: u32, fall_ps: u32) -> Self {
        self.rise_ps = rise_ps;
        self.fall_ps = fall_ps;
        self
    }

    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Gate number `i` (0-based; `i < steps`).
    pub fn gate(&self, i: u32) -> GateSpec {
        let delay = if self.steps == 1 {
            self.start
        } else {
            let span = self.end as i128 - self.start as i128;
            let den = (self.steps - 1) as i128;
            let num = span * i as i128;
            // Round half away from zero.
            let q = (2 * num + num.signum() * den) / (2 * den);
            (self.start as i128 + q) as u64
        };
        GateSpec { delay_ps: delay, width_ps: self.width_ps, rise_ps: self.rise_ps, fall_ps: self.fall_ps }
    }
}

impl Iterator for GateSweep {
    type Item = GateSpec;
    fn next(&mut self) -> Option<GateSpec> {
        if self.next >= self.steps {
            return None;
        }
        let g = self.gate(self.next);
        self.next += 1;
        Some(g)
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = (self.steps - self.next) as usize;
        (n, Some(n))
    }
}

impl ExactSizeIterator for GateSweep {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_inclusive_and_rounded() {
        let d: Vec<u64> = sweep(1000, 2000, 4, 50).unwrap().map(|g| g.delay_ps).collect();
        assert_eq!(d, vec![1000, 1333, 1667, 2000]);
        let d: Vec<u64> = sweep(2000, 1000, 3, 50).unwrap().map(|g| g.delay_ps).collect();
        assert_eq!(d, vec![2000, 1500, 1000]);
        assert_eq!(sweep(5, 5, 1, 7).unwrap().collect::<Vec<_>>(), vec![GateSpec::rect(5, 7)]);
        assert_eq!(sweep(0, 10, 0, 1).unwrap_err(), SweepError::NoSteps);
        assert!(sweep(0, 10, 1, 1).is_err());
        let s = sweep(0, u64::MAX, 3, 1).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s.clone().last().unwrap().delay_ps, u64::MAX);
        let g = sweep(0, 100, 2, 10).unwrap().with_ramps(3, 4).next().unwrap();
        assert_eq!((g.rise_ps, g.fall_ps), (3, 4));
    }
}
