//! The map's part of a call: the clearance kernel, the footprint's distance field and the
//! rollouts' cell coefficients. They depend only on the map and a few settings, so they are made
//! again only when those changed: the controller runs faster than maps arrive (20 Hz against
//! 5 Hz in the pipeline), and most calls see the map of the call before. When they must be made,
//! the distance field and the kernel run side by side.

use super::{ControlOutput, Mppi, StopReason, footprint, rollout};
use crate::map::{BevGrid, BevMap};

/// A copy of the last map the controller prepared, to tell whether a call's map is the same.
#[derive(Debug, Clone, Default)]
pub(super) struct SeenMap {
    /// `None` until a map has been prepared, and after a preparation failed.
    grid: Option<BevGrid>,
    mu: Vec<f32>,
    nu: Vec<f32>,
}

impl SeenMap {
    /// Room for a map of `cells` cells, so remembering one allocates nothing.
    pub(super) fn with_capacity(cells: usize) -> Self {
        Self {
            grid: None,
            mu: Vec::with_capacity(cells),
            nu: Vec::with_capacity(cells),
        }
    }

    /// Whether `map` is bit for bit the one remembered (a NaN equals only the same NaN).
    pub(super) fn is(&self, map: &BevMap) -> bool {
        self.grid.as_ref() == Some(map.grid())
            && same_bits(&self.mu, map.mu())
            && same_bits(&self.nu, map.nu())
    }

    /// Remembers `map` (the buffers keep their capacity: a map no larger than the last, or than
    /// the paper's grid, allocates nothing).
    fn remember(&mut self, map: &BevMap) {
        self.mu.clear();
        self.mu.extend_from_slice(map.mu());
        self.nu.clear();
        self.nu.extend_from_slice(map.nu());
        self.grid = Some(*map.grid());
    }
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// What the prepared map was made with, besides the map itself.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Prepared {
    /// The kernel size of `filtered` and `cells`.
    pub(super) kernel: Option<usize>,
    /// The obstacle threshold of the footprint's distances.
    pub(super) obstacle_below_mu: Option<f32>,
}

impl Mppi {
    /// Makes (or keeps) the filtered map, its cells and the footprint for `map`, with the robot
    /// at `start_ego`.
    pub(super) fn prepare_map(
        &mut self,
        map: &BevMap,
        out: &mut ControlOutput,
    ) -> Result<(), StopReason> {
        let same = self.seen.is(map);
        if !same {
            self.prepared = Prepared::default();
        }
        let result = self.prepare_unchecked(map, out);
        if result.is_ok() {
            if !same {
                self.seen.remember(map);
            }
        } else {
            // Whatever was half made is made again next time.
            self.seen.grid = None;
            self.prepared = Prepared::default();
        }
        result
    }

    fn prepare_unchecked(
        &mut self,
        map: &BevMap,
        out: &mut ControlOutput,
    ) -> Result<(), StopReason> {
        let sizes = footprint::Sizes {
            radius_m: self.cfg.footprint_radius_m,
            contact_margin_m: self.cfg.contact_margin_m,
            band_m: self.cfg.collision_margin_m,
            obstacle_below_mu: self.cfg.obstacle_below_mu as f32,
        };
        let k = self.params.clearance_k;
        let need_distances = self.prepared.obstacle_below_mu != Some(sizes.obstacle_below_mu);
        let need_kernel = self.prepared.kernel != Some(k);
        let (footprint, prepared) = (&mut self.footprint, &mut self.prepared);
        let (clearance, filtered, cells) =
            (&mut self.clearance, &mut self.filtered, &mut self.cells);
        let ((), kernel) = self.threads.join(
            || {
                if need_distances {
                    footprint.update_distances(map, sizes.obstacle_below_mu);
                }
            },
            || {
                if need_kernel {
                    clearance.apply(map, k, filtered)?;
                    rollout::build_cells(filtered, cells);
                }
                Ok::<_, crate::map::MapError>(())
            },
        );
        prepared.obstacle_below_mu = Some(sizes.obstacle_below_mu);
        prepared.kernel = None;
        kernel.map_err(|e| invalid(&e))?;
        prepared.kernel = Some(k);
        out.clearance_k_used = k;
        self.unless_stuck(map, out)?;
        let start = (self.start_ego.x_m, self.start_ego.y_m);
        self.footprint.update_rule(map, &sizes, start);
        Ok(())
    }

    /// Checks that the robot can move on the filtered map.
    ///
    /// On ground that is untraversable in the map itself the robot stops. If only the kernel
    /// made the robot's spot untraversable (it stands within the margin of an obstacle), this
    /// call plans on the map without the kernel (`clearance_k_used = 1`), so the rollouts can
    /// move and the robot can leave the margin, instead of every rollout standing still.
    fn unless_stuck(&mut self, map: &BevMap, out: &mut ControlOutput) -> Result<(), StopReason> {
        let (x, y) = (self.start_ego.x_m, self.start_ego.y_m);
        let (mu, _) = self.filtered.sample(x, y);
        let limit = self.cfg.stuck_below_mu;
        if f64::from(mu) >= limit {
            return Ok(());
        }
        let (raw_mu, _) = map.sample(x, y);
        if f64::from(raw_mu) < limit {
            return Err(StopReason::Untraversable {
                mu: f64::from(raw_mu),
                limit,
            });
        }
        self.prepared.kernel = None;
        self.clearance
            .apply(map, 1, &mut self.filtered)
            .map_err(|e| invalid(&e))?;
        rollout::build_cells(&self.filtered, &mut self.cells);
        self.prepared.kernel = Some(1);
        out.clearance_k_used = 1;
        Ok(())
    }
}

fn invalid(e: &crate::map::MapError) -> StopReason {
    StopReason::MapInvalid {
        message: e.to_string(),
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // Kept and fresh preparations are the same computation: bit-equal.
mod tests {
    use super::super::{ControlInput, ControlOutput, Mppi, MppiConfig};
    use crate::map::{BevGrid, BevMap, PlacedMap};
    use crate::model::{Command, Pose2};

    fn call(mppi: &mut Mppi, map: &BevMap, now_ns: u64) -> ControlOutput {
        let placed = PlacedMap {
            map: map.clone(),
            world_from_ego: Pose2::new(0.0, 0.0, 0.0),
        };
        let reference: Vec<Pose2> = (1..=10)
            .map(|i| Pose2::new(0.07 * i as f64, 0.0, 0.0))
            .collect();
        let mut out = ControlOutput::default();
        mppi.optimize_into(
            &ControlInput {
                now_ns,
                pose_in_world: Pose2::default(),
                estimate_ok: true,
                map: &placed,
                map_t_ns: now_ns,
                reference: &reference,
                current_command: Command::STOP,
            },
            &mut out,
        );
        assert_eq!(out.stop_reason, None);
        out
    }

    /// The preparation `kept` holds equals the one a fresh controller makes for `map`.
    fn assert_prepared_like_fresh(kept: &Mppi, map: &BevMap) {
        let mut fresh = Mppi::new(kept.cfg.clone()).unwrap();
        fresh.set_params(kept.params).unwrap();
        call(&mut fresh, map, 0);
        assert_eq!(kept.filtered, fresh.filtered);
        assert_eq!(kept.cells, fresh.cells);
        assert_eq!(kept.footprint.dist_m, fresh.footprint.dist_m);
        assert_eq!(kept.footprint.rule, fresh.footprint.rule);
        assert_eq!(kept.prepared, fresh.prepared);
    }

    #[test]
    fn an_unchanged_map_keeps_its_preparation_and_a_changed_map_or_setting_is_prepared_again() {
        let cfg = MppiConfig {
            samples: 64,
            steps: 10,
            ..MppiConfig::default()
        };
        let g = BevGrid::PAPER;
        let a = BevMap::filled(g, 1.0, 1.0);
        let mut b = a.clone();
        // An obstacle ahead changes the kernel's output, the cells and the distances.
        b.set(
            g.x.index_of(1.0).unwrap(),
            g.y.index_of(0.0).unwrap(),
            0.0,
            0.0,
        );
        let mut mppi = Mppi::new(cfg).unwrap();
        call(&mut mppi, &a, 0);
        assert!(mppi.seen.is(&a) && !mppi.seen.is(&b));
        call(&mut mppi, &a, 50_000_000);
        assert_prepared_like_fresh(&mppi, &a);
        call(&mut mppi, &b, 100_000_000);
        assert!(mppi.seen.is(&b));
        assert_prepared_like_fresh(&mppi, &b);
        // A new kernel size, then a new obstacle threshold, on the same map.
        let mut params = *mppi.params();
        params.clearance_k = 5;
        mppi.set_params(params).unwrap();
        call(&mut mppi, &b, 150_000_000);
        assert_eq!(mppi.prepared.kernel, Some(5));
        assert_prepared_like_fresh(&mppi, &b);
        mppi.set_obstacle_below_mu(0.5).unwrap();
        let mut c = b.clone();
        c.set(0, 0, 0.4, 0.4);
        call(&mut mppi, &b, 200_000_000);
        assert_eq!(mppi.prepared.obstacle_below_mu, Some(0.5));
        assert_prepared_like_fresh(&mppi, &b);
        // Back to a map seen two calls ago: prepared again, not taken from an older call.
        call(&mut mppi, &c, 250_000_000);
        call(&mut mppi, &b, 300_000_000);
        assert_prepared_like_fresh(&mppi, &b);
    }
}
