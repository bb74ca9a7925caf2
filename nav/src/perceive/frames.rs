//! The frame history of the learned mode: the last T frames with their poses, checked for
//! order and finite poses, and each frame's pose relative to the newest ego frame.

use std::collections::VecDeque;

use super::PerceiveError;
use super::camera::{Rigid3, level_from_body, planar};
use crate::model::Pose2;

/// Where the robot was when a frame was taken: its planar pose and its attitude.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct BodyPose {
    pub world_from_body: Pose2,
    pub roll_rad: f64,
    pub pitch_rad: f64,
}

impl BodyPose {
    /// The frame's own ego frame (gravity-aligned, with the body's heading) from the camera.
    pub fn ego_from_camera(&self, base_from_camera: &Rigid3) -> Rigid3 {
        level_from_body(self.roll_rad, self.pitch_rad) * base_from_camera
    }

    fn check(&self, stamp_ns: u64) -> Result<(), PerceiveError> {
        if self.world_from_body.is_finite()
            && self.roll_rad.is_finite()
            && self.pitch_rad.is_finite()
        {
            Ok(())
        } else {
            Err(PerceiveError::NonFinitePose {
                stamp_ns: Some(stamp_ns),
                what: format!("{self:?}"),
            })
        }
    }
}

/// The poses of frames `0..n` (oldest first) in the newest frame's ego frame: for each frame,
/// `ego_from_frame = (world_from_newest)⁻¹ ∘ world_from_frame`. The last one is the identity.
pub fn ego_from_frames(world_from_body: &[Pose2]) -> Vec<Pose2> {
    let Some(newest) = world_from_body.last() else {
        return vec![];
    };
    let newest_from_world = newest.inverse();
    world_from_body
        .iter()
        .map(|p| newest_from_world.compose(p))
        .collect()
}

/// A camera's full extrinsics relative to the newest ego frame:
/// `planar(ego_from_frame) ∘ level(roll, pitch) ∘ base_from_camera`.
pub fn newest_ego_from_camera(
    ego_from_frame: &Pose2,
    pose: &BodyPose,
    base_from_camera: &Rigid3,
) -> Rigid3 {
    planar(
        ego_from_frame.x_m,
        ego_from_frame.y_m,
        ego_from_frame.yaw_rad,
    ) * pose.ego_from_camera(base_from_camera)
}

/// A bounded, ordered history of per-frame items (features, for the learned mode).
#[derive(Debug, Clone)]
pub struct FrameHistory<T> {
    capacity: usize,
    items: VecDeque<(u64, BodyPose, T)>,
}

impl<T> FrameHistory<T> {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            items: VecDeque::with_capacity(capacity.max(1)),
        }
    }

    /// Checks that a frame may be pushed: a finite pose and a stamp newer than the last one.
    pub fn admit(&self, stamp_ns: u64, pose: &BodyPose) -> Result<(), PerceiveError> {
        pose.check(stamp_ns)?;
        if let Some((last_ns, _, _)) = self.items.back()
            && stamp_ns <= *last_ns
        {
            return Err(PerceiveError::OutOfOrder {
                stamp_ns,
                last_ns: *last_ns,
            });
        }
        Ok(())
    }

    /// Pushes a frame after [`Self::admit`], dropping the oldest beyond capacity.
    pub fn push(&mut self, stamp_ns: u64, pose: BodyPose, item: T) -> Result<(), PerceiveError> {
        self.admit(stamp_ns, &pose)?;
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        self.items.push_back((stamp_ns, pose, item));
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    pub fn clear(&mut self) {
        self.items.clear();
    }

    pub fn newest_ns(&self) -> Option<u64> {
        self.items.back().map(|(t, _, _)| *t)
    }

    /// The frames, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = (u64, &BodyPose, &T)> {
        self.items.iter().map(|(t, p, x)| (*t, p, x))
    }

    /// Drops the frames stamped before `stamp_ns`.
    pub fn drop_before(&mut self, stamp_ns: u64) {
        while self.items.front().is_some_and(|(t, _, _)| *t < stamp_ns) {
            self.items.pop_front();
        }
    }
}

/// Which of the cached frames (stamps oldest first) feed a network that takes `t` frames
/// `spacing_ns` apart, newest last: for step k back from the newest, the newest frame at or
/// before `newest − k·spacing + spacing/4` (the quarter absorbs camera jitter), else the
/// oldest. With `spacing_ns` 0 these are the last `t` frames, the oldest repeated in front
/// when there are fewer.
pub fn select_spaced(stamps_ns: &[u64], t: usize, spacing_ns: u64) -> Vec<usize> {
    let Some(&newest) = stamps_ns.last() else {
        return vec![];
    };
    let n = stamps_ns.len();
    (0..t)
        .map(|k| {
            let back = (t - 1 - k) as u64;
            if spacing_ns == 0 {
                return (n + k).saturating_sub(t);
            }
            let target = newest.saturating_sub(back * spacing_ns) + spacing_ns / 4;
            stamps_ns.iter().rposition(|&s| s <= target).unwrap_or(0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perceive::camera::forward_camera;
    use nalgebra::Point3;
    use std::f64::consts::FRAC_PI_2;

    fn check(a: Point3<f64>, b: [f64; 3]) {
        for i in 0..3 {
            assert!((a[i] - b[i]).abs() < 1e-9, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn extrinsics_after_a_90_degree_left_turn() {
        // The robot drove 2 m east, then turned 90° left (to face north) and drove 1 m.
        let old = Pose2::new(2.0, 0.0, 0.0);
        let new = Pose2::new(2.0, 1.0, FRAC_PI_2);
        let rel = ego_from_frames(&[old, new]);
        // In the new ego frame (x north, y west) the old pose lies 1 m behind, facing −y (east).
        let (r, n) = (rel[0], rel[1]);
        assert!((r.x_m + 1.0).abs() < 1e-12 && r.y_m.abs() < 1e-12);
        assert!((r.yaw_rad + FRAC_PI_2).abs() < 1e-12);
        assert!(n.x_m.abs() < 1e-12 && n.y_m.abs() < 1e-12 && n.yaw_rad.abs() < 1e-12);

        // The old forward camera (0.5 m up) sees a point 3 m ahead of it (east): in the new ego
        // frame that point is 1 m behind and 3 m to the right.
        let cam = forward_camera([0.0, 0.0, 0.5]);
        let e = newest_ego_from_camera(&r, &BodyPose::default(), &cam);
        check(e * Point3::new(0.0, 0.5, 3.0), [-1.0, -3.0, 0.0]);
        // The old camera's optical axis points along the new −y.
        check(e * Point3::new(0.0, 0.0, 1.0), [-1.0, -1.0, 0.5]);
    }

    #[test]
    fn spaced_frames_are_picked_from_a_faster_camera() {
        // A 5 Hz camera (0.2 s) feeding a network trained on frames 0.5 s apart.
        let stamps: Vec<u64> = (0..14).map(|i| i * 200).collect();
        assert_eq!(select_spaced(&stamps, 4, 500), vec![6, 8, 11, 13]);
        // Too short a history repeats the oldest frame in front.
        assert_eq!(select_spaced(&stamps[..3], 4, 500), vec![0, 0, 0, 2]);
        // No spacing: the last T frames.
        assert_eq!(select_spaced(&stamps[..2], 3, 0), vec![0, 0, 1]);
        assert_eq!(select_spaced(&stamps, 3, 0), vec![11, 12, 13]);
        assert!(select_spaced(&[], 3, 500).is_empty());
        let mut h = FrameHistory::new(4);
        for s in [10, 20, 30] {
            h.push(s, BodyPose::default(), ()).unwrap();
        }
        h.drop_before(20);
        assert_eq!(
            h.iter().map(|(t, _, _)| t).collect::<Vec<_>>(),
            vec![20, 30]
        );
    }

    #[test]
    fn out_of_order_and_nan_frames_are_refused_with_a_reason() {
        let mut h = FrameHistory::new(2);
        h.push(10, BodyPose::default(), 'a').unwrap();
        let late = h.push(10, BodyPose::default(), 'b').unwrap_err();
        assert_eq!(
            late,
            PerceiveError::OutOfOrder {
                stamp_ns: 10,
                last_ns: 10
            }
        );
        assert!(late.to_string().contains("not newer"), "{late}");
        let mut nan = BodyPose::default();
        nan.world_from_body.yaw_rad = f64::NAN;
        let e = h.push(20, nan, 'c').unwrap_err();
        assert!(
            matches!(
                e,
                PerceiveError::NonFinitePose {
                    stamp_ns: Some(20),
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("non-finite pose"), "{e}");
        h.push(20, BodyPose::default(), 'd').unwrap();
        h.push(30, BodyPose::default(), 'e').unwrap();
        let kept: Vec<char> = h.iter().map(|(_, _, c)| *c).collect();
        assert_eq!(kept, vec!['d', 'e']);
    }
}
