//! The open-loop sine controller (`docs/reference.md` §4.1): y = A·sin(f·t + φ) + O per module.

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Fixed angular frequency in rad/s ("to enable synchronization"): a period of π s.
pub const FREQUENCY: f64 = 2.0;
/// Amplitude bounds; mutation reflects at them.
pub const AMPLITUDE_BOUNDS: (f64, f64) = (0.0, 3.0);
/// Offset bounds; mutation reflects at them.
pub const OFFSET_BOUNDS: (f64, f64) = (-1.0, 1.0);

/// One module's sine parameters. The frequency is fixed and not a gene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SineParams {
    /// A ∈ [0, 3], initially U(0, 1).
    pub amplitude: f64,
    /// φ, unbounded, initially U(−1, 1).
    pub phase: f64,
    /// O ∈ [−1, 1], initially U(−1, 1).
    pub offset: f64,
}

/// Which sine parameters a mutation changed (for the mutation log).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SineMutations {
    /// Amplitude perturbations.
    pub amplitude: u32,
    /// Phase perturbations.
    pub phase: u32,
    /// Offset perturbations.
    pub offset: u32,
}

/// Reflects `v` into `[lo, hi]` (v ← 2·bound − v until it lies inside).
///
/// Repeated reflection is periodic with period 2·(hi − lo); a value further out than one period
/// is first folded by that period (mathematically the same, and it keeps huge perturbations
/// from needing millions of reflections, or from never moving in floating point).
pub fn reflect(mut v: f64, lo: f64, hi: f64) -> f64 {
    let period = 2.0 * (hi - lo);
    if v < lo - period || v > hi + period {
        v = lo + (v - lo).rem_euclid(period);
    }
    while v < lo || v > hi {
        if v > hi {
            v = 2.0 * hi - v;
        }
        if v < lo {
            v = 2.0 * lo - v;
        }
    }
    v
}

impl SineParams {
    /// Initial draw: A ~ U(0, 1), φ ~ U(−1, 1), O ~ U(−1, 1).
    pub fn random(rng: &mut Rng) -> Self {
        SineParams {
            amplitude: rng.uniform_range(0.0, 1.0),
            phase: rng.uniform_range(-1.0, 1.0),
            offset: rng.uniform_range(-1.0, 1.0),
        }
    }

    /// Perturbs each parameter independently with probability `p` by N(0, σ), reflecting A and O
    /// at their bounds.
    pub fn mutate(&mut self, p: f64, sigma: f64, rng: &mut Rng) -> SineMutations {
        let mut done = SineMutations::default();
        if rng.chance(p) {
            let (lo, hi) = AMPLITUDE_BOUNDS;
            self.amplitude = reflect(self.amplitude + rng.normal(0.0, sigma), lo, hi);
            done.amplitude += 1;
        }
        if rng.chance(p) {
            self.phase += rng.normal(0.0, sigma);
            done.phase += 1;
        }
        if rng.chance(p) {
            let (lo, hi) = OFFSET_BOUNDS;
            self.offset = reflect(self.offset + rng.normal(0.0, sigma), lo, hi);
            done.offset += 1;
        }
        done
    }

    /// The output at controller time `t` seconds (t = call number × control step).
    pub fn output(&self, t: f64) -> f64 {
        self.amplitude * libm::sin(FREQUENCY * t + self.phase) + self.offset
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflection_folds_back_into_the_interval() {
        assert_eq!(reflect(3.5, 0.0, 3.0), 2.5);
        assert_eq!(reflect(-0.25, 0.0, 3.0), 0.25);
        assert_eq!(reflect(1.5, -1.0, 1.0), 0.5);
        assert_eq!(reflect(-3.5, -1.0, 1.0), 0.5); // -3.5 -> 1.5 -> 0.5
        assert_eq!(reflect(0.3, -1.0, 1.0), 0.3);
        // Far outside: folded by the period, then reflected; never hangs.
        assert_eq!(reflect(12.5, 0.0, 3.0), 0.5); // 12.5 -> 0.5 (two periods of 6)
        assert!((0.0..=3.0).contains(&reflect(1e17, 0.0, 3.0)));
        assert!((-1.0..=1.0).contains(&reflect(-1e300, -1.0, 1.0)));
    }

    #[test]
    fn output_is_the_sine_law() {
        let s = SineParams {
            amplitude: 0.5,
            phase: 0.25,
            offset: -0.1,
        };
        let t = 0.2 * 7.0;
        assert!((s.output(t) - (0.5 * (2.0 * t + 0.25f64).sin() - 0.1)).abs() < 1e-15);
    }
}
