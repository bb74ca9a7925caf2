//! The footprint check: where the robot's centre may go without its disc touching what the map
//! shows as an obstacle. Rollouts whose move the check refuses end there (see `rollout`), and
//! the command is never one whose own rollout is refused.
//!
//! An obstacle is a cell whose μ is below `obstacle_below_mu` in the map before the clearance
//! kernel (the kernel widens the margin in the reward; the footprint is a hard rule of its own).
//! The distance from a cell centre to the nearest obstacle cell centre comes from
//! [`DistanceField`], and a point reads its nearest cell, so the true clearance of a point is
//! at least that distance less one cell diagonal (half for the lookup, half for the obstacle
//! cell's extent). The rule, per move of a rollout to a point at distance `d` from a point at
//! distance `d_prev`:
//! - below the **floor** (`radius + one diagonal + contact margin`) a move is refused;
//! - within the **band** above it (`collision_margin_m` wide) a move is refused if it comes
//!   closer (`d < d_prev`): the robot may drive along an obstacle or away, not toward it;
//! - when the robot already stands below the floor (it slid, or the map is re-rasterized about
//!   a new pose and reads a little closer), a move below the floor is refused if it goes
//!   toward the nearest obstacle as seen from the start (against the distance's gradient
//!   there), so the robot can leave or drive along, but not approach.
//!
//! The last rule measures the approach in metres along one direction for the whole call,
//! rather than comparing the cells' distances, because those are quantized to the cells and
//! move by a few centimetres whenever the map is made about a new pose: a rule that allowed
//! "no closer cell" would let the robot ratchet toward the wall a little at every call. The
//! footprint is a disc, so turning in place never touches anything.

use crate::distance::DistanceField;
use crate::map::BevMap;

/// The footprint's sizes and what counts as an obstacle (from the controller's config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sizes {
    pub(crate) radius_m: f64,
    /// The least clearance kept beyond the radius, whatever the cells' quantization.
    pub(crate) contact_margin_m: f64,
    /// The band above the floor in which approaching is refused.
    pub(crate) band_m: f64,
    pub(crate) obstacle_below_mu: f32,
}

/// The footprint rule of one controller call.
#[derive(Debug, Clone, Default)]
pub(crate) struct Footprint {
    field: DistanceField,
    /// Per cell of the map: the distance from its centre to the nearest obstacle cell centre.
    pub(crate) dist_m: Vec<f32>,
    pub(crate) rule: Rule,
}

/// The thresholds of one call; see the module comment.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Rule {
    pub(crate) floor_m: f32,
    /// The top of the band in which approaching is refused.
    pub(crate) band_m: f32,
    /// The robot stands below the floor.
    pub(crate) escape: bool,
    /// The start (ego) and the unit direction away from the nearest obstacle there.
    pub(crate) start: [f32; 2],
    pub(crate) away: [f32; 2],
}

impl Rule {
    /// Whether a move from a point at distance `d_prev` to the point `(x, y)` at distance `d`
    /// is refused.
    ///
    /// It has no branch (the conditions are combined as masks), so a loop over lanes vectorizes.
    #[inline(always)]
    pub(crate) fn refuses(&self, d_prev: f32, d: f32, x: f32, y: f32) -> bool {
        let in_band = (d < d_prev) & (d < self.band_m);
        // A NaN distance counts as below the floor.
        let below = d < self.floor_m || d.is_nan();
        let along = (x - self.start[0]) * self.away[0] + (y - self.start[1]) * self.away[1];
        let approaches = along < -ESCAPE_TOLERANCE_M;
        (below & (!self.escape | approaches)) | (!below & in_band)
    }
}

/// How far toward the obstacle a rollout below the floor may go (rounding, not a margin).
const ESCAPE_TOLERANCE_M: f32 = 1e-4;

impl Footprint {
    /// The floor and the top of the band for `map`'s cells (see the module comment).
    pub(crate) fn thresholds_m(map: &BevMap, sizes: &Sizes) -> (f64, f64) {
        let g = map.grid();
        let diagonal_m = g.x.cell_m.hypot(g.y.cell_m);
        let floor = sizes.radius_m + diagonal_m + sizes.contact_margin_m;
        (floor, floor + sizes.band_m)
    }

    /// Computes the distances for `raw` and the rule with the robot at ego `start`.
    #[cfg(test)]
    pub(crate) fn update(&mut self, raw: &BevMap, sizes: &Sizes, start: (f64, f64)) {
        self.update_distances(raw, sizes.obstacle_below_mu);
        self.update_rule(raw, sizes, start);
    }

    /// Computes each cell's distance to the nearest obstacle (μ below `obstacle_below_mu`).
    pub(crate) fn update_distances(&mut self, raw: &BevMap, obstacle_below_mu: f32) {
        let g = *raw.grid();
        let mu = raw.mu();
        self.field.compute(
            g.nx(),
            g.ny(),
            g.x.cell_m,
            g.y.cell_m,
            |i| mu[i] < obstacle_below_mu,
            &mut self.dist_m,
        );
    }

    /// The rule with the robot at ego `start`, over the distances [`Footprint::update_distances`]
    /// made for the same map.
    pub(crate) fn update_rule(&mut self, raw: &BevMap, sizes: &Sizes, start: (f64, f64)) {
        let (floor_m, band_m) = Self::thresholds_m(raw, sizes);
        let d_start = self.distance_at(raw, start.0, start.1);
        let escape = d_start.is_some_and(|d| f64::from(d) < floor_m);
        self.rule = Rule {
            floor_m: floor_m as f32,
            band_m: band_m as f32,
            escape,
            start: [start.0 as f32, start.1 as f32],
            away: if escape {
                self.away_at(raw, start)
            } else {
                [0.0, 0.0]
            },
        };
    }

    /// The unit gradient of the distance at a point's cell (central differences, one-sided at
    /// the map's edge): the direction away from the nearest obstacle. Zero where it is flat.
    fn away_at(&self, map: &BevMap, at: (f64, f64)) -> [f32; 2] {
        let g = map.grid();
        let (Some(ix), Some(iy)) = (g.x.index_of(at.0), g.y.index_of(at.1)) else {
            return [0.0, 0.0];
        };
        let (nx, ny) = (g.nx(), g.ny());
        let d = |ix: usize, iy: usize| f64::from(self.dist_m[iy * nx + ix]);
        let (x0, x1) = (ix.saturating_sub(1), (ix + 1).min(nx - 1));
        let (y0, y1) = (iy.saturating_sub(1), (iy + 1).min(ny - 1));
        let gx = (d(x1, iy) - d(x0, iy)) / ((x1 - x0).max(1) as f64 * g.x.cell_m);
        let gy = (d(ix, y1) - d(ix, y0)) / ((y1 - y0).max(1) as f64 * g.y.cell_m);
        let n = gx.hypot(gy);
        if n.is_finite() && n > 1e-9 {
            [(gx / n) as f32, (gy / n) as f32]
        } else {
            [0.0, 0.0]
        }
    }

    /// The distance at a point's nearest cell; `None` off the map.
    pub(crate) fn distance_at(&self, map: &BevMap, x_m: f64, y_m: f64) -> Option<f32> {
        nearest_cell(map, x_m, y_m).and_then(|i| self.dist_m.get(i).copied())
    }
}

/// The index of the cell nearest to an ego point, `None` off the map (or for NaN).
fn nearest_cell(map: &BevMap, x_m: f64, y_m: f64) -> Option<usize> {
    let g = map.grid();
    let ix = g.x.index_of(x_m)?;
    let iy = g.y.index_of(y_m)?;
    Some(iy * g.nx() + ix)
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // The thresholds are the same computation, so exactly equal.
mod tests {
    use super::*;
    use crate::map::BevGrid;

    const SIZES: Sizes = Sizes {
        radius_m: 0.3,
        contact_margin_m: 0.05,
        band_m: 0.1,
        obstacle_below_mu: 0.15,
    };

    #[test]
    fn the_floor_is_fixed_the_band_allows_no_approach_and_a_robot_below_the_floor_may_leave() {
        let g = BevGrid::PAPER;
        let mut map = BevMap::filled(g, 1.0, 1.0);
        // A wall across x = 3 m.
        let ix = g.x.index_of(3.0).unwrap();
        for iy in 0..g.ny() {
            map.set(ix, iy, 0.0, 0.0);
        }
        let mut f = Footprint::default();
        f.update(&map, &SIZES, (0.02, 0.02));
        let (floor, band) = Footprint::thresholds_m(&map, &SIZES);
        assert_eq!(f.rule.floor_m, floor as f32);
        assert_eq!(f.rule.band_m, band as f32);
        assert!(!f.rule.escape);
        let dist = f.dist_m.clone();
        let d = |x: f64| dist[nearest_cell(&map, x, 0.02).unwrap()];
        assert!((d(2.52) - 0.5).abs() < 1e-5);
        let refuses = |f: &Footprint, from: f64, to: f64, y: f32| {
            f.rule.refuses(d(from), d(to), to as f32, y)
        };
        // Toward the wall: free far away, refused in the band, refused below the floor.
        assert!(!refuses(&f, 1.02, 1.12, 0.02));
        assert!(refuses(&f, 2.42, 2.52, 0.02));
        assert!(refuses(&f, 2.62, 2.72, 0.02));
        // Along the wall in the band, and away from it: allowed.
        assert!(!refuses(&f, 2.52, 2.52, 0.5));
        assert!(!refuses(&f, 2.52, 2.42, 0.02));
        // Below the floor nothing is allowed, not even along the wall …
        assert!(refuses(&f, 2.72, 2.72, 0.5));
        // … unless the robot stands there already: then it may leave or drive along, but not
        // approach, even within its own cell.
        f.update(&map, &SIZES, (2.72, 0.02));
        assert!(f.rule.escape);
        assert!((f.rule.away[0] + 1.0).abs() < 1e-6 && f.rule.away[1].abs() < 1e-6);
        assert!(!refuses(&f, 2.72, 2.62, 0.02));
        assert!(!refuses(&f, 2.72, 2.72, 0.6));
        assert!(refuses(&f, 2.72, 2.74, 0.02));
    }
}
