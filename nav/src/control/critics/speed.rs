//! Control effort, linear part of eq. (3): `Σ_{i=0}^{N−1} (v_i − v^r_i)²` (weight `r_v`).

use super::{Critic, LANES, Lanes, RefView, rows};

/// Squared deviation of the commanded speed from the reference speed.
#[derive(Debug, Default)]
pub struct Speed;

impl Critic for Speed {
    fn name(&self) -> &'static str {
        "speed"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, reference: &RefView<'_>, out: &mut [f32; LANES]) {
        for (v, &rv) in rows(lanes.v).zip(reference.v).take(lanes.steps) {
            for (o, &v) in out.iter_mut().zip(v) {
                let d = v - rv;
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
    fn penalizes_speed_away_from_the_reference() {
        let mut c = Chunk::zeros(4);
        c.rv = vec![0.7; 4];
        for t in 0..4 {
            Chunk::put(&mut c.v, t, 1, 0.7);
            Chunk::put(&mut c.v, t, 2, 1.2);
        }
        let mut want = [4.0 * 0.49; LANES];
        want[1] = 0.0;
        want[2] = 4.0 * 0.25;
        check(&Speed, &c, want);
    }
}
