//! The linear traversability reward of eq. (3): `−Σ_{i=1}^{N} μ(p_i)` (weight `W_μ`).

use super::{Critic, LANES, Lanes, RefView, rows};

/// Rewards rollouts through ground with high μ; outside the map μ is 0, so no reward.
#[derive(Debug, Default)]
pub struct TractionMu;

impl Critic for TractionMu {
    fn name(&self) -> &'static str {
        "traction_mu"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, _reference: &RefView<'_>, out: &mut [f32; LANES]) {
        for mu in rows(lanes.mu).take(lanes.steps) {
            for (o, &m) in out.iter_mut().zip(mu) {
                *o -= m;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{Chunk, check};
    use super::*;

    #[test]
    fn rewards_mu_along_the_whole_rollout() {
        let mut c = Chunk::zeros(3);
        // Lane 1 crosses grass (0.8) then a wall (0); lane 2 leaves the map (0) at the end.
        Chunk::put(&mut c.mu, 1, 1, 0.8);
        Chunk::put(&mut c.mu, 2, 1, 0.0);
        Chunk::put(&mut c.mu, 2, 2, 0.0);
        let mut want = [-3.0; LANES];
        want[1] = -1.8;
        want[2] = -2.0;
        check(&TractionMu, &c, want);
    }
}
