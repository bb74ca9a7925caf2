//! Path tracking, position part of eq. (3): `Σ_{i=1}^{N−1} ‖p_i − p^r_i‖²` (weight `q_pos`).

use super::{Critic, LANES, Lanes, RefView, rows};

/// Squared distance of each intermediate state to the reference position at the same time.
#[derive(Debug, Default)]
pub struct PathPosition;

impl Critic for PathPosition {
    fn name(&self) -> &'static str {
        "path_position"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, reference: &RefView<'_>, out: &mut [f32; LANES]) {
        // The last state belongs to the terminal critic.
        let running = lanes.steps.saturating_sub(1);
        let it = rows(lanes.x).zip(rows(lanes.y));
        for ((x, y), (&rx, &ry)) in it.zip(reference.x.iter().zip(reference.y)).take(running) {
            for ((o, &x), &y) in out.iter_mut().zip(x).zip(y) {
                let (dx, dy) = (x - rx, y - ry);
                *o += dx * dx + dy * dy;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{Chunk, check};
    use super::*;

    #[test]
    fn sums_squared_distance_over_all_but_the_last_state() {
        let mut c = Chunk::zeros(3);
        c.rx = vec![1.0, 2.0, 3.0];
        // Lane 1 sits on the reference; lane 2 is 1 m to the left of it; the rest stay at 0.
        for t in 0..3 {
            Chunk::put(&mut c.x, t, 1, c.rx[t]);
            Chunk::put(&mut c.x, t, 2, c.rx[t]);
            Chunk::put(&mut c.y, t, 2, 1.0);
        }
        // Lane 0 (and 3..8): 1² + 2² (the third state is the terminal critic's).
        check(&PathPosition, &c, [5.0, 0.0, 2.0, 5.0, 5.0, 5.0, 5.0, 5.0]);
    }
}
