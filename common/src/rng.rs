//! Seeded, version-stable randomness with named sub-streams.
//!
//! Every random draw in modbots comes from a [`Rng`] opened on a [`Stream`] of the experiment
//! seed. A stream is named by its purpose and the generation and individual it serves, so the
//! genome of an individual depends only on the seed, its parent and its index: never on how
//! many workers there are or which one finished first.
//!
//! # Why not `rand`'s samplers
//! `rand` reserves the right to change the values its distributions produce in minor releases.
//! modbots therefore uses only the raw 64-bit output of ChaCha8 (`rand_chacha`, pinned to an
//! exact version; ChaCha's output stream is fixed by the cipher itself) and implements the few
//! samplers it needs here, where they cannot drift:
//!
//! * [`Rng::uniform`]: `(x >> 11) · 2⁻⁵³`, 53 random bits in `[0, 1)`.
//! * [`Rng::below`]: unbiased integers by rejection (Lemire's multiply-shift with a threshold).
//! * [`Rng::normal`]: Box–Muller with `libm` (`sqrt`, `log`, `cos`), one value per call (the
//!   second value of the pair is discarded so that a draw always consumes exactly two words).
//!
//! # Stream keys
//! A stream's 256-bit ChaCha key is derived from `(seed, purpose, generation, individual)` by
//! SplitMix64 absorption: starting from the SplitMix64 mix of the seed, each part (the purpose as a fixed code, then
//! the numbers) is XORed into the state and the state replaced by the SplitMix64 output of it;
//! four further SplitMix64 outputs form the key.
//! The derivation is part of the file format in spirit: changing it changes every result, and the
//! golden-vector tests fail if it does.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// The named purposes a random stream can serve.
///
/// Each variant owns a disjoint family of streams of one experiment seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// The random genome of individual `individual` of the initial population
    /// (also `modbots genome random`, where `individual` counts the printed genomes).
    Initial {
        /// Position in the initial population.
        individual: u64,
    },
    /// The tournaments that pick the parents of generation `generation + 1`.
    Selection {
        /// The generation whose population is being selected from.
        generation: u64,
    },
    /// The control and body mutation of one offspring.
    Mutation {
        /// The generation the offspring belongs to (1 for the first offspring generation).
        generation: u64,
        /// The offspring's position in its generation.
        individual: u64,
    },
}

impl Stream {
    /// The fixed numeric codes absorbed into the key. Never renumber them.
    fn parts(self) -> [u64; 3] {
        match self {
            Stream::Initial { individual } => [1, 0, individual],
            Stream::Selection { generation } => [2, generation, 0],
            Stream::Mutation {
                generation,
                individual,
            } => [3, generation, individual],
        }
    }
}

/// One step of SplitMix64: advances `state` and returns a well-mixed word.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A deterministic random generator bound to one stream of one seed.
///
/// Cheap to create: open a fresh one for every purpose rather than sharing one across purposes.
#[derive(Debug, Clone)]
pub struct Rng {
    inner: ChaCha8Rng,
}

impl Rng {
    /// Opens `stream` of experiment `seed`.
    pub fn new(seed: u64, stream: Stream) -> Self {
        // Absorb: each part is XORed in and the result replaced by its SplitMix64 mix, so every
        // part reaches every bit of the state (a plain XOR-and-add would be linear and let
        // different tuples collide).
        let mut seed_state = seed;
        let mut state = splitmix64(&mut seed_state);
        for part in stream.parts() {
            let mut s = state ^ part;
            state = splitmix64(&mut s);
        }
        let mut key = [0u8; 32];
        for chunk in key.chunks_exact_mut(8) {
            chunk.copy_from_slice(&splitmix64(&mut state).to_le_bytes());
        }
        Rng {
            inner: ChaCha8Rng::from_seed(key),
        }
    }

    /// The next raw 64-bit word.
    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// A uniform `f64` in `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform `f64` in `[lo, hi)`.
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// `true` with probability `p` (a uniform draw below `p`, as `random() < p` in Python).
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }

    /// A uniform integer in `0..n`, without modulo bias.
    ///
    /// # Panics
    /// If `n == 0`: there is nothing to choose from, which is a caller bug.
    pub fn below(&mut self, n: usize) -> usize {
        assert!(n > 0, "Rng::below(0)");
        let n = n as u64;
        // Lemire: the high word of x·n is uniform once the low word clears the threshold.
        let threshold = n.wrapping_neg() % n;
        loop {
            let m = u128::from(self.next_u64()) * u128::from(n);
            if (m as u64) >= threshold {
                return (m >> 64) as usize;
            }
        }
    }

    /// A normal deviate with the given mean and standard deviation (Box–Muller, `libm`).
    pub fn normal(&mut self, mean: f64, sd: f64) -> f64 {
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        let radius = libm::sqrt(-2.0 * libm::log(u1));
        mean + sd * radius * libm::cos(core::f64::consts::TAU * u2)
    }

    /// A uniformly chosen element of a non-empty slice.
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }

    /// Fisher–Yates shuffle (from the back, as Python's `random.shuffle`).
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible() {
        let draw = || {
            let mut r = Rng::new(7, Stream::Initial { individual: 0 });
            (0..4).map(|_| r.next_u64()).collect::<Vec<_>>()
        };
        assert_eq!(draw(), draw());
    }

    /// No two (seed, stream) pairs of a realistic range share a stream: nearby seeds give
    /// independent runs, and no purpose reuses another's numbers.
    #[test]
    fn streams_are_distinct_across_seeds_and_purposes() {
        let mut seen = std::collections::HashSet::new();
        let mut count = 0;
        for seed in 0..12u64 {
            let mut streams = vec![];
            for i in 0..60 {
                streams.push(Stream::Initial { individual: i });
            }
            for g in 0..520 {
                streams.push(Stream::Selection { generation: g });
                for i in 0..50 {
                    streams.push(Stream::Mutation {
                        generation: g,
                        individual: i,
                    });
                }
            }
            for s in streams {
                let first = Rng::new(seed, s).next_u64();
                assert!(
                    seen.insert(first),
                    "seed {seed} {s:?} repeats another stream"
                );
                count += 1;
            }
        }
        assert_eq!(count, 12 * (60 + 520 * 51));
    }

    /// Any change of key derivation, ChaCha version or sampler shows up here.
    #[test]
    fn golden_draws() {
        let mut r = Rng::new(1, Stream::Initial { individual: 0 });
        let words: Vec<u64> = (0..2).map(|_| r.next_u64()).collect();
        let u = r.uniform();
        let k = r.below(10);
        let z = r.normal(0.0, 1.0);
        let golden = include_str!("../tests/golden/rng.txt");
        let got = format!("{words:?} {u:?} {k} {z:?}");
        assert_eq!(got, golden.trim(), "RNG stream drifted");
    }

    #[test]
    fn samplers_have_the_right_moments() {
        let mut r = Rng::new(3, Stream::Selection { generation: 9 });
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let z = r.normal(0.75, 0.35);
            s += z;
            s2 += z * z;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!((mean - 0.75).abs() < 0.004, "mean {mean}");
        assert!((var.sqrt() - 0.35).abs() < 0.004, "sd {}", var.sqrt());

        let mut counts = [0usize; 3];
        for _ in 0..30_000 {
            counts[r.below(3)] += 1;
        }
        for c in counts {
            assert!((c as f64 - 10_000.0).abs() < 400.0, "{counts:?}");
        }
    }
}
