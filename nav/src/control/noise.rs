//! Smooth sampling noise: pools of coloured (first-order autoregressive) Gaussian noise, made
//! once, from which each chunk of eight rollouts reads a window at a random row. A pool holds
//! eight independent sequences interleaved (`row · 8 + lane`), so a chunk's noise at one step is
//! one contiguous load.
//!
//! An AR(1) sequence `e_t = a·e_{t−1} + √(1−a²)·w_t` with white `w_t` has unit variance and
//! correlation `a` between neighbouring steps, so the sampled commands do not chatter. Because
//! the pool is stationary, any window of it is a sample of the same process. Drawing windows
//! instead of fresh numbers keeps the random-number generation out of the control loop.

use super::critics::LANES;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// The number of rows of each pool; a row holds one value of each of the eight lane sequences.
pub(crate) const POOL_ROWS: usize = 1 << 13;

/// The two noise pools and the generator of offsets into them.
#[derive(Debug, Clone)]
pub(crate) struct NoisePool {
    pub v: Vec<f32>,
    pub omega: Vec<f32>,
    rng: rand_pcg::Pcg32,
}

impl NoisePool {
    /// Pools of unit-variance AR(1) noise (eight interleaved sequences each) with neighbour correlation `smoothing` ∈ [0, 1).
    pub(crate) fn new(seed: u64, smoothing: f64) -> Self {
        let mut rng = rand_pcg::Pcg32::seed_from_u64(seed);
        let a = smoothing;
        let b = (1.0 - a * a).sqrt();
        let channel = |rng: &mut rand_pcg::Pcg32| {
            let mut e = [0.0f64; LANES];
            for x in &mut e {
                *x = rng.sample(StandardNormal);
            }
            let mut pool = Vec::with_capacity(POOL_ROWS * LANES);
            for _ in 0..POOL_ROWS {
                for x in &mut e {
                    let w: f64 = rng.sample(StandardNormal);
                    *x = a * *x + b * w;
                    pool.push(*x as f32);
                }
            }
            pool
        };
        let v = channel(&mut rng);
        let omega = channel(&mut rng);
        Self { v, omega, rng }
    }

    /// Fills `offsets` with random starting rows for windows of `steps` rows.
    pub(crate) fn draw_offsets(&mut self, steps: usize, offsets: &mut [u32]) {
        let span = (POOL_ROWS - steps) as u32;
        for o in offsets {
            *o = self.rng.random_range(0..span);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Checks the pool's mean, variance and neighbour correlation.
    fn check(smoothing: f64) {
        let p = NoisePool::new(7, smoothing);
        for lane in 0..LANES {
            for c in [&p.v, &p.omega] {
                let c: Vec<f32> = c.iter().skip(lane).step_by(LANES).copied().collect();
                let n = c.len() as f64;
                let mean = c.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
                let var = c
                    .iter()
                    .map(|&x| (f64::from(x) - mean).powi(2))
                    .sum::<f64>()
                    / n;
                let cov = c
                    .windows(2)
                    .map(|w| (f64::from(w[0]) - mean) * (f64::from(w[1]) - mean))
                    .sum::<f64>()
                    / (n - 1.0);
                assert!(mean.abs() < 0.25, "mean {mean}");
                assert!((var - 1.0).abs() < 0.25, "variance {var}");
                assert!(
                    (cov / var - smoothing).abs() < 0.08,
                    "correlation {}",
                    cov / var
                );
            }
        }
    }

    #[test]
    fn pools_are_unit_variance_coloured_noise() {
        check(0.0);
        check(0.8);
    }

    #[test]
    fn offsets_leave_room_for_a_window() {
        let mut p = NoisePool::new(1, 0.5);
        let mut offsets = vec![0; 1000];
        p.draw_offsets(56, &mut offsets);
        assert!(offsets.iter().all(|&o| o as usize + 56 <= POOL_ROWS));
        assert!(offsets.iter().any(|&o| o != offsets[0]));
    }
}
