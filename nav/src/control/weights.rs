//! Phase 2 of a call: the rollouts' costs become importance weights, and the nominal sequence
//! moves to their weighted mean.

use super::critics::LANES;
use super::rollout;
use super::{Block, MIN_TEMPERATURE, Mppi, NEGLIGIBLE_EXPONENT, StopReason, lanes_of};

impl Mppi {
    /// Phase 2: gathers the totals and turns them into normalized importance weights.
    ///
    /// The footprint is a hard constraint: when some rollouts keep clear, the others weigh
    /// nothing, and the temperature and the best cost are those of the clear ones.
    pub(super) fn update_weights(&mut self) -> Result<(), StopReason> {
        for b in &self.blocks {
            let first = b.first_chunk * LANES;
            self.totals[first..first + b.totals.len()].copy_from_slice(&b.totals);
            self.clear[first..first + b.clear.len()].copy_from_slice(&b.clear);
        }
        self.clear_count = self.clear.iter().filter(|&&c| c).count();
        if let Some((sample, &cost)) = self.totals.iter().enumerate().find(|(_, c)| !c.is_finite())
        {
            return Err(StopReason::CostNotFinite {
                sample,
                cost: f64::from(cost),
            });
        }
        let lambda = self.temperature();
        self.lambda_used = lambda;
        let only_clear = self.clear_count > 0;
        let min = self
            .totals
            .iter()
            .zip(&self.clear)
            .filter(|(_, ok)| **ok || !only_clear)
            .map(|(&c, _)| c)
            .fold(f32::INFINITY, f32::min);
        let inv_lambda = (1.0 / lambda) as f32;
        let mut sum = 0.0f64;
        for ((w, &c), &ok) in self.weights.iter_mut().zip(&self.totals).zip(&self.clear) {
            if only_clear && !ok {
                *w = 0.0;
                continue;
            }
            let x = (c - min) * inv_lambda;
            // Past e^-60 a weight is 0: it could not change the mean, and denormal weights would
            // make every product with them dozens of times slower.
            *w = if x < NEGLIGIBLE_EXPONENT {
                (-x).exp()
            } else {
                0.0
            };
            sum += f64::from(*w);
        }
        // The cheapest sample has weight 1 before normalizing, so the sum is at least 1.
        let inv = (1.0 / sum) as f32;
        for w in &mut self.weights {
            *w *= inv;
        }
        Ok(())
    }

    /// The temperature of this call's weights.
    ///
    /// `params.lambda` is relative: the temperature is `lambda · (mean − min)` of the sampled
    /// costs, so the weights keep their shape whatever the scale of the critics' weights, and a
    /// sample as costly as the average weighs `e^(−1/lambda)` of the best one. A spread of 0
    /// (every sample equal) gives equal weights.
    pub(super) fn temperature(&self) -> f64 {
        let only_clear = self.clear_count > 0;
        let counted = || {
            self.totals
                .iter()
                .zip(&self.clear)
                .filter(move |(_, ok)| **ok || !only_clear)
                .map(|(&c, _)| c)
        };
        let min = counted().fold(f32::INFINITY, f32::min);
        let (sum, n) = counted().fold((0.0f64, 0usize), |(s, n), c| {
            (s + f64::from(c - min), n + 1)
        });
        let spread = sum / n.max(1) as f64;
        (self.params.lambda * spread).max(MIN_TEMPERATURE)
    }

    /// Phase 3 (parallel): the weighted mean of the sampled controls becomes the new sequence.
    ///
    /// Each block re-makes its chunks' controls from the noise and sums them per lane
    /// (vectorized); the lanes and blocks are added in a fixed order, so the result does not
    /// depend on the thread count. A chunk whose weights are all zero adds nothing and is skipped.
    pub(super) fn weighted_mean(&mut self) {
        let mut blocks = std::mem::take(&mut self.blocks);
        let problem = self.problem();
        let (offsets, scales, weights) = (&self.offsets, &self.scales, &self.weights);
        let (nominal_v, nominal_w) = (&self.nominal_v, &self.nominal_omega);
        self.threads.for_each(&mut blocks, |b| {
            rollout::with_best_simd(AccumulateBlock {
                problem: &problem,
                nominal: (nominal_v, nominal_w),
                noise: (offsets, scales),
                weights,
                b,
            });
        });
        self.blocks = blocks;
        let steps = self.cfg.steps;
        for t in 0..steps {
            let (mut sv, mut sw) = (0.0f64, 0.0f64);
            for b in &self.blocks {
                for lane in 0..LANES {
                    sv += f64::from(b.acc_v[t][lane]);
                    sw += f64::from(b.acc_omega[t][lane]);
                }
            }
            self.next_v[t] = sv as f32;
            self.next_omega[t] = sw as f32;
        }
    }
}

/// [`accumulate_block`] as an operation for [`rollout::with_best_simd`].
struct AccumulateBlock<'a, 'p> {
    problem: &'a rollout::Problem<'p>,
    nominal: (&'a [f32], &'a [f32]),
    noise: (&'a [u32], &'a [f32]),
    weights: &'a [f32],
    b: &'a mut Block,
}

impl pulp::WithSimd for AccumulateBlock<'_, '_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        accumulate_block(self.problem, self.nominal, self.noise, self.weights, self.b);
    }
}

/// One block's part of the weighted mean: its chunks' controls, made again from the noise rows
/// and scales, summed per step and lane with the weights (chunks of zero weight skipped).
#[inline(always)]
fn accumulate_block(
    problem: &rollout::Problem<'_>,
    (nominal_v, nominal_w): (&[f32], &[f32]),
    (offsets, scales): (&[u32], &[f32]),
    weights: &[f32],
    b: &mut Block,
) {
    b.acc_v.fill([0.0; LANES]);
    b.acc_omega.fill([0.0; LANES]);
    for c in 0..b.chunks {
        let first = (b.first_chunk + c) * LANES;
        let mut w = [0.0f32; LANES];
        w.copy_from_slice(&weights[first..first + LANES]);
        if w.iter().all(|&x| x == 0.0) {
            continue;
        }
        let (o, s) = lanes_of(offsets, scales, first);
        let (av, aw) = (&mut b.acc_v, &mut b.acc_omega);
        rollout::accumulate_chunk(problem, nominal_v, nominal_w, o, &s, &w, av, aw);
    }
}
