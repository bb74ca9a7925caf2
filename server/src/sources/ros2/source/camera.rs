//! The camera side of [`Ros2Source`]: colour, depth and `CameraInfo` taken as they arrive
//! (decoded off the step where a decoder thread is busy), paired by stamp, and joined with the
//! camera's extrinsics into frames.

use std::time::Instant;

use super::*;

impl Ros2Source {
    pub(super) fn take_camera(&mut self) {
        let received = Instant::now();
        let i = self
            .stats
            .iter()
            .position(|s| s.role == Role::CameraInfo)
            .unwrap_or(0);
        for (m, _) in Self::take_all(&self.info, &mut self.stats[i]) {
            // Some drivers latch one CameraInfo, so its stamp only has to be a time.
            if m.header.stamp.to_ns().is_none() {
                self.stat(Role::CameraInfo)
                    .refused("the header stamp is not a valid time".into());
                continue;
            }
            match intrinsics_from(&m) {
                Ok(k) => {
                    self.intrinsics = Some((m.width, m.height, k));
                    self.stat(Role::CameraInfo).used(received, None);
                }
                Err(why) => self.stat(Role::CameraInfo).refused(why),
            }
        }
        let i = self
            .stats
            .iter()
            .position(|s| s.role == Role::Color)
            .unwrap_or(0);
        let colour: Vec<(Header, Decoded)> = match &self.color {
            ColorSub::Raw(sub) => Self::take_all(sub, &mut self.stats[i])
                .into_iter()
                .map(|(mut m, _)| {
                    let rgb = rgb_from_image(&mut m);
                    (m.header, rgb)
                })
                .collect(),
            ColorSub::Jpeg(sub) => Self::take_all(sub, &mut self.stats[i])
                .into_iter()
                .map(|(m, _)| {
                    let rgb = rgb_from_compressed(&m);
                    (m.header, rgb)
                })
                .collect(),
        };
        for (header, rgb) in colour {
            let Some(t_ns) = self.stamp(Role::Color, &header, true) else {
                continue;
            };
            match rgb {
                Ok((width, height, pixels)) => {
                    self.stat(Role::Color).used(received, Some(t_ns));
                    self.color_pending = Some(Pending {
                        t_ns,
                        width,
                        height,
                        frame_id: header.frame_id,
                        pixels,
                        received,
                    });
                }
                Err(why) => self.stat(Role::Color).refused(why),
            }
        }
        let i = self
            .stats
            .iter()
            .position(|s| s.role == Role::Depth)
            .unwrap_or(0);
        for (m, _) in Self::take_all(&self.depth, &mut self.stats[i]) {
            let Some(t_ns) = self.stamp(Role::Depth, &m.header, true) else {
                continue;
            };
            match depth_from_image(&m) {
                Ok(depth) => {
                    self.stat(Role::Depth).used(received, Some(t_ns));
                    self.depth_pending = Some(Pending {
                        t_ns,
                        width: m.width,
                        height: m.height,
                        frame_id: m.header.frame_id,
                        pixels: depth,
                        received,
                    });
                }
                Err(why) => self.stat(Role::Depth).refused(why),
            }
        }
        let i = self
            .stats
            .iter()
            .position(|s| s.role == Role::TfStatic)
            .unwrap_or(0);
        for (m, _) in Self::take_all(&self.tf_static, &mut self.stats[i]) {
            add_transforms(&mut self.tf, &m);
            self.stat(Role::TfStatic).used(received, None);
        }
        if let Some(o) = &self.odometry {
            let i = self
                .stats
                .iter()
                .position(|s| s.role == Role::Odometry)
                .unwrap_or(0);
            for (m, _) in Self::take_all(o, &mut self.stats[i]) {
                if self.stamp(Role::Odometry, &m.header, true).is_some() {
                    let t = m.header.stamp.to_ns();
                    self.stat(Role::Odometry).used(received, t);
                }
            }
        }
    }

    /// The optical frame's pose on the body: from `/tf_static` when it links the two frames,
    /// else the file's `[camera]`.
    fn base_from_camera(&self, image_frame: &str) -> Result<([f64; 3], [f64; 4]), String> {
        let camera = self
            .cfg
            .frames
            .camera
            .clone()
            .unwrap_or_else(|| image_frame.trim_start_matches('/').to_owned());
        let base = self.cfg.frames.base.trim_start_matches('/');
        if let Some(t) = chain(&self.tf, base, &camera) {
            return Ok(rigid_to_xyzw(&t));
        }
        self.cfg.base_from_camera().ok_or_else(|| {
            format!(
                "no extrinsics: {} has no chain {base} → {camera} and the robot file has no \
                 [camera]",
                self.cfg.topics.tf_static
            )
        })
    }

    /// A frame when colour and depth of the same moment are both here, with the calibration.
    pub(super) fn pair(&mut self) -> Option<Frame> {
        let (c, d) = (self.color_pending.as_ref()?, self.depth_pending.as_ref()?);
        let tol_ns = (self.cfg.time.pair_tolerance_ms * 1e6) as u64;
        if c.t_ns.abs_diff(d.t_ns) > tol_ns {
            // The older one waits no longer: its partner is gone.
            if c.t_ns < d.t_ns {
                self.color_pending = None;
            } else {
                self.depth_pending = None;
            }
            return None;
        }
        let (c, d) = (self.color_pending.take()?, self.depth_pending.take()?);
        let Some((w, h, k)) = self.intrinsics else {
            let why = format!(
                "camera without CameraInfo: nothing usable on {}, frames dropped",
                self.cfg.topics.camera_info
            );
            self.stat(Role::Color).refused(why);
            return None;
        };
        if (c.width, c.height) != (d.width, d.height) || (c.width, c.height) != (w, h) {
            let why = format!(
                "sizes differ: colour {}×{}, depth {}×{} ({}), CameraInfo {w}×{h}: depth must be \
                 registered to the colour image",
                c.width, c.height, d.width, d.height, d.frame_id
            );
            self.stat(Role::Depth).refused(why);
            return None;
        }
        let base_from_camera = match self.base_from_camera(&c.frame_id) {
            Ok(b) => b,
            Err(why) => {
                self.stat(Role::Color).refused(why);
                return None;
            }
        };
        self.frame_receipts
            .push((c.t_ns, c.received.min(d.received)));
        if self.frame_receipts.len() > 64 {
            self.frame_receipts.remove(0);
        }
        Some(Frame {
            t_ns: c.t_ns,
            width: c.width,
            height: c.height,
            rgb: c.pixels.into(),
            depth_m: d.pixels,
            intrinsics: k,
            base_from_camera,
        })
    }
}
