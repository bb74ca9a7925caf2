//! The terminal term of eq. (3): `‖p_N − p^r_N‖²` (weight `qn_pos`).

use super::{Critic, LANES, Lanes, RefView};

/// Squared distance of the last state to the last reference position.
#[derive(Debug, Default)]
pub struct Terminal;

impl Critic for Terminal {
    fn name(&self) -> &'static str {
        "terminal"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, reference: &RefView<'_>, out: &mut [f32; LANES]) {
        let Some(last) = lanes.steps.checked_sub(1) else {
            return;
        };
        let (Some(&rx), Some(&ry)) = (reference.x.get(last), reference.y.get(last)) else {
            return;
        };
        let row = last * LANES..(last + 1) * LANES;
        for ((o, &x), &y) in out.iter_mut().zip(&lanes.x[row.clone()]).zip(&lanes.y[row]) {
            let (dx, dy) = (x - rx, y - ry);
            *o += dx * dx + dy * dy;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{Chunk, check};
    use super::*;

    #[test]
    fn only_the_last_state_counts() {
        let mut c = Chunk::zeros(3);
        c.rx = vec![1.0, 2.0, 3.0];
        c.ry = vec![0.0, 0.0, 1.0];
        Chunk::put(&mut c.x, 2, 1, 3.0);
        Chunk::put(&mut c.y, 2, 1, 1.0);
        Chunk::put(&mut c.x, 0, 2, 100.0);
        let mut want = [10.0; LANES];
        want[1] = 0.0;
        check(&Terminal, &c, want);
    }
}
