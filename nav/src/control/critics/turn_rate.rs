//! Control effort, angular part of eq. (3): `Σ_{i=0}^{N−1} (ω_i − ω^r_i)²` (weight `r_omega`).

use super::{Critic, LANES, Lanes, RefView, rows};

/// Squared deviation of the commanded yaw rate from the reference yaw rate.
#[derive(Debug, Default)]
pub struct TurnRate;

impl Critic for TurnRate {
    fn name(&self) -> &'static str {
        "turn_rate"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, reference: &RefView<'_>, out: &mut [f32; LANES]) {
        for (w, &rw) in rows(lanes.omega).zip(reference.omega).take(lanes.steps) {
            for (o, &w) in out.iter_mut().zip(w) {
                let d = w - rw;
                *o += d * d;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{Chunk, check};
    use super::*;

    #[test]
    fn penalizes_turning_away_from_the_reference() {
        let mut c = Chunk::zeros(3);
        c.romega = vec![0.0, 0.5, 0.0];
        Chunk::put(&mut c.omega, 1, 0, 0.5);
        Chunk::put(&mut c.omega, 0, 1, -1.0);
        let mut want = [0.25; LANES];
        want[0] = 0.0;
        want[1] = 1.0 + 0.25;
        check(&TurnRate, &c, want);
    }
}
