//! The map at the map rate: from the chosen perception mode (the learned network's newest
//! map, occupancy from depth, or the sim's truth), through the clearance kernel for display,
//! kept unfiltered for MPPI (which applies the kernel itself).

use nav::map::{BevGrid, BevMap, PlacedMap};
use nav::model::Pose2;
use nav::perceive::learned::RgbdFrame;
use nav::perceive::{BodyPose, DepthImage, Intrinsics};
use protocol::PerceptionMode;

use super::Pipeline;
use super::faults::FaultKind;
use crate::sources::Frame;

/// What μ counts as an obstacle for the footprint and the route planner, by perception mode.
/// The geometric map and the sim's truth mark obstacles with 0 and everything else far above;
/// the learned map's values are continuous, and inside tall grass 4 % of its cells dip below
/// 0.08 and 2 % below 0.05 (measured on belltower after the clearance kernel), so it takes the
/// lower line: a learned obstacle must be near 0 to be a wall rather than slow ground.
fn obstacle_below_mu(mode: PerceptionMode) -> f32 {
    match mode {
        PerceptionMode::Learned => 0.05,
        PerceptionMode::Geometric | PerceptionMode::Oracle => 0.15,
    }
}

impl Pipeline {
    /// Hands a camera frame to the learned mode with the pose and attitude it was taken at.
    pub(super) fn submit_learned(&mut self, f: &Frame) {
        let Some(pose) = self.pose() else {
            return;
        };
        let Ok(learned) = self.learned.as_mut() else {
            return;
        };
        let depth = match DepthImage::new(f.width as usize, f.height as usize, f.depth_m.clone()) {
            Ok(d) => d,
            Err(e) => {
                self.perception_error = Some(format!("camera frame refused: {e}"));
                return;
            }
        };
        let [fx, fy, cx, cy] = f.intrinsics;
        let frame = RgbdFrame {
            stamp_ns: f.t_ns,
            rgb: f.rgb.to_vec(),
            depth,
            intrinsics: Intrinsics { fx, fy, cx, cy },
            base_from_camera: f.rigid_base_from_camera(),
        };
        let (roll_rad, pitch_rad) = self.attitude;
        let pose = BodyPose {
            world_from_body: pose,
            roll_rad,
            pitch_rad,
        };
        learned.submit(frame, pose);
    }

    /// The learned mode's newest map with its pose and stamp; `None` when no new one came since
    /// the last call and the last one is still fresh.
    fn perceive_learned(&mut self, now: u64) -> Result<Option<(BevMap, Pose2, u64)>, String> {
        let limit_ns = self.mppi.config().map_stale_after_ns;
        let learned = self
            .learned
            .as_mut()
            .map_err(|why| format!("learned perception is unavailable: {why}"))?;
        let Some((m, fresh)) = learned.latest() else {
            return Err("learned: waiting for the network's first map".into());
        };
        if fresh {
            self.stages.network_update(m.compute_ms);
            let map = m.map.as_ref().map_err(|e| format!("learned: {e}"))?;
            return Ok(Some((map.clone(), m.world_from_ego, m.stamp_ns)));
        }
        let age_ns = now.saturating_sub(m.stamp_ns);
        if age_ns > limit_ns {
            return Err(format!(
                "learned: the newest map is {:.0} ms old (limit {:.0} ms): the network is slower \
                 than the camera, or frames stopped",
                age_ns as f64 * 1e-6,
                limit_ns as f64 * 1e-6
            ));
        }
        Ok(None)
    }

    fn perceive(&mut self, now: u64, pose: Pose2, grid: &BevGrid) -> Result<BevMap, String> {
        match self.params.perception {
            PerceptionMode::Oracle => self
                .source
                .oracle_map(pose, grid)
                .ok_or_else(|| "this source has no ground-truth map".to_owned()),
            PerceptionMode::Learned => Err("learned maps come from perceive_learned".into()),
            PerceptionMode::Geometric => {
                let f = self
                    .last_frame
                    .as_ref()
                    .ok_or_else(|| "no camera frame yet".to_owned())?;
                let limit_ns = self.mppi.config().map_stale_after_ns;
                let age_ns = now.saturating_sub(f.t_ns);
                if age_ns > limit_ns {
                    return Err(format!(
                        "geometric: the newest usable camera frame is {:.0} ms old (limit {:.0} \
                         ms): the camera stopped or froze ({} repeated frames so far)",
                        age_ns as f64 * 1e-6,
                        limit_ns as f64 * 1e-6,
                        self.frozen_frames
                    ));
                }
                let depth = DepthImage::new(f.width as usize, f.height as usize, f.depth_m.clone())
                    .map_err(|e| e.to_string())?;
                let [fx, fy, cx, cy] = f.intrinsics;
                let k = Intrinsics { fx, fy, cx, cy };
                let base_from_camera = f.rigid_base_from_camera();
                let (roll, pitch) = self.attitude;
                self.geometric
                    .map(&depth, &k, &base_from_camera, roll, pitch)
                    .map_err(|e| e.to_string())
            }
        }
    }

    pub(super) fn tick_map(&mut self, now: u64) {
        let Some(pose) = self.pose() else {
            return;
        };
        let grid = BevGrid::PAPER;
        // An injected hung map stage makes no map and says nothing; the controller sees the
        // map age.
        if self.faults.active(FaultKind::MapStale, now) {
            return;
        }
        let got = if self.faults.active(FaultKind::ModelFail, now) {
            Err("the perception model failed (injected fault)".to_owned())
        } else if self.params.perception == PerceptionMode::Learned {
            self.perceive_learned(now)
        } else {
            self.perceive(now, pose, &grid)
                .map(|m| Some((m, pose, now)))
        };
        let (raw, pose, map_t) = match got {
            Ok(Some(m)) => m,
            Ok(None) => return,
            Err(e) => {
                self.stop_reason = Some(format!("perception: {e}"));
                self.perception_error = Some(e);
                return;
            }
        };
        self.perception_error = None;
        let raw = match self.remember(&raw, pose, &grid) {
            Ok(m) => m,
            Err(e) => {
                self.stop_reason = Some(format!("world memory: {e}"));
                return;
            }
        };
        let mut cleared = BevMap::filled(grid, 0.0, 0.0);
        if let Err(e) = self
            .clearance
            .apply(&raw, self.params.mppi.clearance_k, &mut cleared)
        {
            self.stop_reason = Some(format!("clearance failed: {e}"));
            return;
        }
        self.publish_map(now, pose, &cleared);
        // MPPI applies the clearance kernel itself, so it takes the map before clearance.
        self.map = Some((
            map_t,
            PlacedMap {
                map: raw,
                world_from_ego: pose,
            },
        ));
    }

    /// Fuses a fresh map into the world memory and returns the controller's map: the fresh
    /// map where the camera sees, the memory elsewhere (the sim's truth is seen everywhere).
    fn remember(&mut self, raw: &BevMap, pose: Pose2, grid: &BevGrid) -> Result<BevMap, String> {
        if self.world.is_none() {
            let cruise = self.params.mppi.max_speed_mps;
            // A paced sim run plans on the planner's own thread. `--speed 0` plans inline and
            // stays deterministic; a live robot plans inline too, as it did before the thread
            // came (at real time a replan fits in a control period), until the thread has been
            // driven on a live link.
            let threaded = !self.source.live() && self.cfg.speed > 0.0;
            let w = super::world::World::new([pose.x_m, pose.y_m], self.nu_scale, cruise, threaded)
                .map_err(|e| e.to_string())?;
            self.world = Some(w);
        }
        let oracle = self.params.perception == PerceptionMode::Oracle;
        let frame = if oracle { None } else { self.last_frame.take() };
        let threshold = obstacle_below_mu(self.params.perception);
        // The threshold is in [0, 1], which is all the controller checks.
        let _ = self.mppi.set_obstacle_below_mu(f64::from(threshold));
        let Some(world) = self.world.as_mut() else {
            return Ok(raw.clone());
        };
        world.set_obstacle_below_mu(threshold);
        world.set_unseen(self.params.unseen);
        // The learned and geometric maps are in the wheeled robot's terms; the truth is in this
        // robot's own.
        world.set_nu_scale(if oracle { 1.0 } else { self.nu_scale });
        let out = match frame.as_deref() {
            Some(f) => {
                let vis = world.visibility(f, grid).to_vec();
                world.fuse(raw, pose, Some(&vis))
            }
            None => world.fuse(raw, pose, None),
        };
        if frame.is_some() {
            self.last_frame = frame;
        }
        out
    }

    pub(super) fn tick_estimate(&mut self, now: u64) {
        self.est.update(now);
        // The ground the robot crossed corrects the memory (while it moves, with a good fit).
        if let (Ok(e), Some(w)) = (&self.est.estimate, self.world.as_mut())
            && e.ok
            && e.quality.mu_observable
            && e.quality.nu_observable
            && self.command.v_mps > 0.2
        {
            w.correct(e.pose, e.traction.mu, e.traction.nu);
        }
        self.publish_estimate(now);
    }
}
