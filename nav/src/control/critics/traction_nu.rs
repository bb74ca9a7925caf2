//! The angular traversability reward of eq. (3): `−Σ_{i=1}^{N} ν(p_i)` (weight `W_ν`).

use super::{Critic, LANES, Lanes, RefView, rows};

/// Rewards rollouts through ground where the robot can turn (high ν).
#[derive(Debug, Default)]
pub struct TractionNu;

impl Critic for TractionNu {
    fn name(&self) -> &'static str {
        "traction_nu"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, _reference: &RefView<'_>, out: &mut [f32; LANES]) {
        for nu in rows(lanes.nu).take(lanes.steps) {
            for (o, &n) in out.iter_mut().zip(nu) {
                *o -= n;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{Chunk, check};
    use super::*;

    #[test]
    fn rewards_nu_and_ignores_mu() {
        let mut c = Chunk::zeros(2);
        Chunk::put(&mut c.nu, 0, 3, 0.25);
        Chunk::put(&mut c.mu, 0, 4, 0.0);
        let mut want = [-2.0; LANES];
        want[3] = -1.25;
        check(&TractionNu, &c, want);
    }
}
