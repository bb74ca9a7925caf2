//! The collision term: the share of the horizon a rollout spends ended against an obstacle
//! (its footprint check refused a move), plus one for having touched at all.
//!
//! Its weight is the controller's fixed `collision_weight`, not an operator's parameter, and
//! far above the other terms. It orders the rollouts only when none keeps clear (a rollout
//! that touches later is better than one that touches now); whenever some rollout keeps clear,
//! the optimizer gives every touching rollout a weight of zero (the hard constraint).

use super::{Critic, LANES, Lanes, RefView, rows};

/// See the module comment.
#[derive(Debug, Default)]
pub struct Collision;

impl Critic for Collision {
    fn name(&self) -> &'static str {
        "collision"
    }

    fn add_cost(&self, lanes: &Lanes<'_>, _reference: &RefView<'_>, out: &mut [f32; LANES]) {
        if lanes.steps == 0 {
            return;
        }
        let per_step = 1.0 / lanes.steps as f32;
        let mut acc = [0.0f32; LANES];
        for row in rows(lanes.hit).take(lanes.steps) {
            for (a, &h) in acc.iter_mut().zip(row) {
                *a += h;
            }
        }
        for (o, &a) in out.iter_mut().zip(&acc) {
            let touched = if a > 0.0 { 1.0 } else { 0.0 };
            *o += touched + a * per_step;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{Chunk, check};
    use super::*;

    #[test]
    fn an_early_touch_costs_more_than_a_late_one_and_none_costs_nothing() {
        let mut c = Chunk::zeros(4);
        // Lane 1 ends at step 0, lane 2 at step 3.
        for t in 0..4 {
            Chunk::put(&mut c.hit, t, 1, 1.0);
        }
        Chunk::put(&mut c.hit, 3, 2, 1.0);
        let mut want = [0.0; LANES];
        want[1] = 2.0;
        want[2] = 1.25;
        check(&Collision, &c, want);
    }
}
