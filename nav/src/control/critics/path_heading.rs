//! Path tracking, heading part of eq. (3): `Σ_{i=1}^{N−1} wrap(θ_i − θ^r_i)²` (weight `q_yaw`).

use super::{Critic, LANES, Lanes, RefView, rows, wrapped_sq};

/// Squared wrapped heading error of each intermediate state.
#[derive(Debug, Default)]
pub struct PathHeading;

impl Critic for PathHeading {
    fn name(&self) -> &'static str {
        "path_heading"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, reference: &RefView<'_>, out: &mut [f32; LANES]) {
        let running = lanes.steps.saturating_sub(1);
        for (yaw, &ryaw) in rows(lanes.yaw).zip(reference.yaw).take(running) {
            for (o, &a) in out.iter_mut().zip(yaw) {
                *o += wrapped_sq(a - ryaw);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{Chunk, check};
    use super::*;
    use std::f32::consts::PI;

    #[test]
    fn wraps_the_heading_error() {
        let mut c = Chunk::zeros(2);
        c.ryaw = vec![3.0, 3.0];
        // Lane 0 at −3.0: the error wraps to 2π − 6 ≈ 0.283, not 6.
        Chunk::put(&mut c.yaw, 0, 0, -3.0);
        Chunk::put(&mut c.yaw, 0, 1, 3.0);
        Chunk::put(&mut c.yaw, 0, 2, 3.0 + 2.0 * PI);
        // Lanes 3 and 4 are whole turns the other way, 5 is past a half turn each way.
        Chunk::put(&mut c.yaw, 0, 3, 3.0 - 4.0 * PI);
        Chunk::put(&mut c.yaw, 0, 4, 3.0 - 20.0 * PI);
        Chunk::put(&mut c.yaw, 0, 5, 3.0 - PI - 0.5);
        // Only the first step counts (the second is the terminal state).
        let e = 2.0 * PI - 6.0;
        let mut want = [9.0; LANES];
        want[0] = e * e;
        want[1] = 0.0;
        want[2] = 0.0;
        want[3] = 0.0;
        want[4] = 0.0;
        want[5] = (PI - 0.5) * (PI - 0.5);
        check(&PathHeading, &c, want);
    }
}
