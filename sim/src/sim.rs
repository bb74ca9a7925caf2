//! The simulation loop: a fixed-rate physics clock, the true dynamics (eq. 1 with the ground's
//! μ, ν and slip noise), collisions, and every sensor sampled at its own rate.

use crate::SimError;
use crate::camera::world_from_base;
use crate::capture::{Camera, Capture, Exposure, RenderThread};
use crate::render::Renderer;
use crate::robot::RobotProfile;
use crate::scenario::Scenario;
use crate::sensors::{
    AppliedCommand, CameraFrame, GnssFix, GnssNoise, ImuSample, SensorEvent, SimOptions,
    TruthSample,
};
use crate::world::World;
use nav::geo::{Datum, Enu};
use nav::map::{BevGrid, BevMap};
use nav::model::{Command, Pose2, Traction, TractionField, wrap_angle};
use nav::perceive::Rigid3;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;

/// Time constant of the slip noise, seconds.
const SLIP_TAU_S: f64 = 0.5;
/// Contact margin: a robot this close to an obstacle is touching it.
const CONTACT_MARGIN_M: f64 = 0.02;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Physics = 1,
    Gnss = 2,
    Imu = 3,
    Camera = 4,
}

fn rng_for(seed: u64, s: Stream) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(seed.wrapping_add(0x5851_F42D_4C95_7F2D_u64.wrapping_mul(s as u64)))
}

pub(crate) fn normal(rng: &mut Pcg64Mcg) -> f64 {
    rng.sample::<f64, _>(StandardNormal)
}

fn period_ns(rate_hz: f64, what: &'static str) -> Result<u64, SimError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 10_000.0) {
        return Err(SimError::BadOption {
            what,
            value: rate_hz,
        });
    }
    Ok((1e9 / rate_hz).round() as u64)
}

/// Which sensor; the order is the order of same-tick events.
const TRUTH: usize = 0;
const COMMAND: usize = 1;
const IMU: usize = 2;
const GNSS: usize = 3;
const CAMERA: usize = 4;

/// A running simulation. Deterministic: the same scenario, profile, seed, options and
/// command sequence (at the same sim times) give the same events, bit for bit.
#[derive(Debug)]
pub struct Sim {
    world: World,
    datum: Datum,
    profile: RobotProfile,
    options: SimOptions,
    clock_ns: u64,
    phys_t_ns: u64,
    phys_period_ns: u64,
    periods_ns: [u64; 5],
    next_due_ns: [u64; 5],
    pose: Pose2,
    z_m: f64,
    roll_rad: f64,
    pitch_rad: f64,
    cmd: Command,
    applied: Command,
    /// The drive's setpoint after the speed and acceleration limits. It is what the command
    /// log reports; unlike `applied` it is not zeroed while an obstacle holds the robot (the
    /// motors keep pushing), so a labeller sees a commanded robot that does not move.
    drive: Command,
    slip: [f64; 2],
    ground: Traction,
    effective: Traction,
    collisions: u32,
    blocked: bool,
    contact_counted: bool,
    in_collision: bool,
    gnss_bias_m: [f64; 3],
    rng_physics: Pcg64Mcg,
    rng_gnss: Pcg64Mcg,
    rng_imu: Pcg64Mcg,
    /// The camera, when rendering.
    capture: Option<Capture>,
}

impl Sim {
    /// A simulation of a scenario. With `options.render` it builds a [`Renderer`] (expensive;
    /// use [`Sim::with_renderer`] to reuse one).
    pub fn new(
        scenario: &Scenario,
        profile: RobotProfile,
        seed: u64,
        options: SimOptions,
    ) -> Result<Self, SimError> {
        let renderer = if options.render && !options.render_on_thread {
            Some(Renderer::new(&options.camera.rig)?)
        } else {
            None
        };
        Self::build(scenario, profile, seed, options, renderer)
    }

    /// A simulation that renders with an existing renderer (its camera rig is used as is), in
    /// its step.
    pub fn with_renderer(
        scenario: &Scenario,
        profile: RobotProfile,
        seed: u64,
        mut options: SimOptions,
        renderer: Renderer,
    ) -> Result<Self, SimError> {
        options.render = true;
        options.render_on_thread = false;
        options.camera.rig = *renderer.rig();
        Self::build(scenario, profile, seed, options, Some(renderer))
    }

    fn build(
        scenario: &Scenario,
        profile: RobotProfile,
        seed: u64,
        options: SimOptions,
        renderer: Option<Renderer>,
    ) -> Result<Self, SimError> {
        let world = World::generate(scenario)?;
        let periods_ns = [
            period_ns(options.truth_rate_hz, "truth_rate_hz")?,
            period_ns(options.command_rate_hz, "command_rate_hz")?,
            period_ns(options.imu.rate_hz, "imu.rate_hz")?,
            period_ns(options.gnss.rate_hz, "gnss.rate_hz")?,
            period_ns(options.camera.rate_hz, "camera.rate_hz")?,
        ];
        let phys_period_ns = period_ns(options.physics_rate_hz, "physics_rate_hz")?;
        let rng_camera = rng_for(seed, Stream::Camera);
        let capture = match renderer {
            Some(mut r) => {
                r.load_world(&world)?;
                Some(Capture::Inline(Box::new(Camera::new(
                    r,
                    options.camera,
                    rng_camera,
                ))))
            }
            None if options.render => Some(Capture::Thread(RenderThread::start(
                options.camera,
                world.clone(),
                rng_camera,
            )?)),
            None => None,
        };
        let start = scenario.start_pose();
        let mut rng_gnss = rng_for(seed, Stream::Gnss);
        let gnss_bias_m = match options.gnss.noise {
            GnssNoise::Metre {
                sigma_h_m,
                sigma_v_m,
                ..
            } => {
                // The bias carries most of the stand-alone error: 80% of the variance.
                let k = 0.8f64.sqrt();
                [
                    k * sigma_h_m * normal(&mut rng_gnss),
                    k * sigma_h_m * normal(&mut rng_gnss),
                    k * sigma_v_m * normal(&mut rng_gnss),
                ]
            }
            _ => [0.0; 3],
        };
        let mut sim = Self {
            datum: scenario.datum(),
            profile,
            options,
            clock_ns: 0,
            phys_t_ns: 0,
            phys_period_ns,
            periods_ns,
            next_due_ns: [0; 5],
            pose: start,
            z_m: 0.0,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            cmd: Command::STOP,
            applied: Command::STOP,
            drive: Command::STOP,
            slip: [0.0; 2],
            ground: Traction::NONE,
            effective: Traction::NONE,
            collisions: 0,
            blocked: false,
            contact_counted: false,
            in_collision: false,
            gnss_bias_m,
            rng_physics: rng_for(seed, Stream::Physics),
            rng_gnss,
            rng_imu: rng_for(seed, Stream::Imu),
            capture,
            world,
        };
        sim.update_ground();
        Ok(sim)
    }

    /// The command to apply from the next physics tick on. A non-finite command stops.
    pub fn set_command(&mut self, cmd: Command) {
        self.cmd = if cmd.v_mps.is_finite() && cmd.omega_radps.is_finite() {
            cmd
        } else {
            Command::STOP
        };
    }

    /// The sim clock, nanoseconds since the start.
    pub fn time_ns(&self) -> u64 {
        self.clock_ns
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn profile(&self) -> &RobotProfile {
        &self.profile
    }

    pub fn options(&self) -> &SimOptions {
        &self.options
    }

    /// The true pose (`world_from_body`, ENU).
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// Teleports the robot (tests and resets); the pose must be finite.
    pub fn set_pose(&mut self, pose: Pose2) {
        if pose.is_finite() {
            self.pose = pose;
            self.update_ground();
        }
    }

    pub fn collisions(&self) -> u32 {
        self.collisions
    }

    /// The renderer, when rendering in the step (a render thread keeps its own).
    pub fn renderer(&self) -> Option<&Renderer> {
        match self.capture.as_ref()? {
            Capture::Inline(c) => Some(c.renderer()),
            Capture::Thread(_) => None,
        }
    }

    /// The camera's adapter and its backend (e.g. `llvmpipe (LLVM 19.1.7, 256 bits)` and
    /// `Vulkan`), when rendering.
    pub fn adapter(&self) -> Option<(&str, &str)> {
        Some(match self.capture.as_ref()? {
            Capture::Inline(c) => (c.renderer().adapter_name(), c.renderer().adapter_backend()),
            Capture::Thread(t) => (t.adapter_name(), t.adapter_backend()),
        })
    }

    /// Exposures a render thread skipped because the frame before was still rendering (0
    /// when rendering in the step, which never skips).
    pub fn camera_frames_skipped(&self) -> u64 {
        match self.capture.as_ref() {
            Some(Capture::Thread(t)) => t.skipped(),
            _ => 0,
        }
    }

    /// Whether a render thread is rendering a frame that a later step will give.
    pub fn camera_frame_pending(&self) -> bool {
        matches!(self.capture.as_ref(), Some(Capture::Thread(t)) if t.in_flight())
    }

    /// Sets the sun of the rendered camera frames (no effect without a renderer).
    pub fn set_lighting(&mut self, lighting: crate::render::Lighting) {
        match self.capture.as_mut() {
            Some(Capture::Inline(c)) => c.set_lighting(lighting),
            Some(Capture::Thread(t)) => t.set_lighting(lighting),
            None => {}
        }
    }

    /// Gives the renderer back, to reuse it in another simulation (a render thread is stopped
    /// after the frame it is rendering).
    pub fn into_renderer(mut self) -> Option<Renderer> {
        match self.capture.take()? {
            Capture::Inline(c) => Some(c.into_renderer()),
            Capture::Thread(t) => t.stop().map(Camera::into_renderer),
        }
    }

    /// Advances the clock by `dt_ns` and returns every sample that fell due, in time order
    /// (samples of one tick in the order truth, command, IMU, GNSS, camera). A render thread's
    /// frame is the exception: it comes last, in the step in which it is done, stamped with
    /// the earlier time it was exposed at.
    pub fn step(&mut self, dt_ns: u64) -> Result<Vec<SensorEvent>, SimError> {
        let target = self.clock_ns.saturating_add(dt_ns);
        let mut out = Vec::new();
        loop {
            self.emit_due(&mut out)?;
            let next = self.phys_t_ns + self.phys_period_ns;
            if next > target {
                break;
            }
            self.tick();
            self.phys_t_ns = next;
        }
        self.clock_ns = target;
        if let Some(Capture::Thread(t)) = self.capture.as_mut()
            && let Some(frame) = t.take()?
        {
            out.push(SensorEvent::Camera(frame));
        }
        Ok(out)
    }

    fn emit_due(&mut self, out: &mut Vec<SensorEvent>) -> Result<(), SimError> {
        let t = self.phys_t_ns;
        for s in [TRUTH, COMMAND, IMU, GNSS, CAMERA] {
            if self.next_due_ns[s] > t {
                continue;
            }
            // Catch up without bursts if a period was skipped.
            while self.next_due_ns[s] <= t {
                self.next_due_ns[s] += self.periods_ns[s];
            }
            match s {
                TRUTH => out.push(SensorEvent::Truth(self.truth())),
                COMMAND => out.push(SensorEvent::Command(AppliedCommand {
                    t_ns: t,
                    cmd: self.drive,
                })),
                IMU => {
                    if let Some(e) = self.imu() {
                        out.push(SensorEvent::Imu(e));
                    }
                }
                GNSS => {
                    if let Some(e) = self.gnss()? {
                        out.push(SensorEvent::Gnss(e));
                    }
                }
                _ => {
                    if let Some(e) = self.camera()? {
                        out.push(SensorEvent::Camera(e));
                    }
                }
            }
        }
        Ok(())
    }

    fn update_ground(&mut self) {
        let (x, y) = (self.pose.x_m, self.pose.y_m);
        self.ground = self.profile.traction_on(self.world.traction_at(x, y));
        self.effective = Traction {
            mu: self.ground.mu * (1.0 + self.slip[0]).max(0.0),
            nu: self.ground.nu * (1.0 + self.slip[1]).max(0.0),
        };
        self.z_m = self.world.height_at(x, y);
        let [gx, gy] = self.world.slope_at(x, y);
        let (s, c) = self.pose.yaw_rad.sin_cos();
        let forward = gx * c + gy * s;
        let left = -gx * s + gy * c;
        // REP-103: nose up (climbing) is negative pitch; left side up is positive roll.
        self.pitch_rad = -forward.atan();
        self.roll_rad = left.atan();
        self.in_collision = self.blocked
            || self.world.disc_hits_obstacle(
                x,
                y,
                self.profile.footprint_radius_m + CONTACT_MARGIN_M,
            );
    }

    /// One physics tick: limits, acceleration bounds, slip, eq. (1), collisions.
    fn tick(&mut self) {
        let p = self.profile;
        let dt_s = self.phys_period_ns as f64 * 1e-9;
        let v_want = self.cmd.v_mps.clamp(-p.max_speed_mps, p.max_speed_mps);
        let w_want = self
            .cmd
            .omega_radps
            .clamp(-p.max_yaw_rate_radps, p.max_yaw_rate_radps);
        let dv = p.max_accel_mps2 * dt_s;
        let dw = p.max_yaw_accel_radps2 * dt_s;
        self.drive = Command {
            v_mps: self.drive.v_mps + (v_want - self.drive.v_mps).clamp(-dv, dv),
            omega_radps: self.drive.omega_radps + (w_want - self.drive.omega_radps).clamp(-dw, dw),
        };
        self.applied = self.drive;
        if self.options.slip_noise {
            let a = (-dt_s / SLIP_TAU_S).exp();
            let k = p.slip_sigma * (1.0 - a * a).sqrt();
            for s in &mut self.slip {
                *s = a * *s + k * normal(&mut self.rng_physics);
            }
        }
        self.update_ground();
        let next = nav::model::step(self.pose, self.applied, self.effective, dt_s);
        let hit = self
            .world
            .disc_hits_obstacle(next.x_m, next.y_m, p.footprint_radius_m);
        if hit {
            // One collision per contact: pushing on while touching does not count again.
            if !self.contact_counted {
                self.collisions += 1;
                self.contact_counted = true;
            }
            // The robot slides along the obstacle with the part of its motion that does not
            // push into it; pushed head-on, it stops (it may still turn in place).
            let slid = self.slide(next);
            self.blocked = slid.is_none();
            match slid {
                Some((pose, share)) => {
                    self.applied.v_mps *= share;
                    self.pose = pose;
                }
                None => {
                    self.applied.v_mps = 0.0;
                    self.pose.yaw_rad = wrap_angle(next.yaw_rad);
                }
            }
        } else {
            self.blocked = false;
            self.pose = Pose2 {
                yaw_rad: wrap_angle(next.yaw_rad),
                ..next
            };
        }
        self.update_ground();
        if !self.in_collision {
            self.contact_counted = false;
        }
    }

    /// The move to `next` without its component into the obstacle it would hit (the contact
    /// normal is the clearance's gradient at the current position), with the share of the
    /// step's length that is left; `None` when nothing is left or the slide hits too.
    fn slide(&self, next: Pose2) -> Option<(Pose2, f64)> {
        const H_M: f64 = 1e-4;
        let (x, y) = (self.pose.x_m, self.pose.y_m);
        let c = |x, y| self.world.clearance_m(x, y);
        let n = [c(x + H_M, y) - c(x - H_M, y), c(x, y + H_M) - c(x, y - H_M)];
        let n_len = n[0].hypot(n[1]);
        let d = [next.x_m - x, next.y_m - y];
        let d_len = d[0].hypot(d[1]);
        if !(n_len > 0.0 && d_len > 0.0) {
            return None;
        }
        let n = [n[0] / n_len, n[1] / n_len];
        let into = (d[0] * n[0] + d[1] * n[1]).min(0.0);
        let t = [d[0] - into * n[0], d[1] - into * n[1]];
        let share = t[0].hypot(t[1]) / d_len;
        if share < 1e-3 {
            return None;
        }
        let p = Pose2 {
            x_m: x + t[0],
            y_m: y + t[1],
            yaw_rad: wrap_angle(next.yaw_rad),
        };
        let r = self.profile.footprint_radius_m;
        (!self.world.disc_hits_obstacle(p.x_m, p.y_m, r)).then_some((p, share))
    }

    fn truth(&self) -> TruthSample {
        TruthSample {
            t_ns: self.phys_t_ns,
            pose: self.pose,
            z_m: self.z_m,
            traction: self.ground,
            effective_traction: self.effective,
            applied: self.applied,
            collisions: self.collisions,
            in_collision: self.in_collision,
        }
    }

    fn imu(&mut self) -> Option<ImuSample> {
        let o = self.options.imu;
        let drop = self.rng_imu.random::<f64>() < o.dropout_prob;
        let n = [
            normal(&mut self.rng_imu),
            normal(&mut self.rng_imu),
            normal(&mut self.rng_imu),
        ];
        if drop {
            return None;
        }
        Some(ImuSample {
            t_ns: self.phys_t_ns,
            roll_rad: self.roll_rad + o.roll_pitch_sigma_rad * n[0],
            pitch_rad: self.pitch_rad + o.roll_pitch_sigma_rad * n[1],
            yaw_rad: wrap_angle(self.pose.yaw_rad + o.compass_offset_rad + o.yaw_sigma_rad * n[2]),
        })
    }

    fn gnss(&mut self) -> Result<Option<GnssFix>, SimError> {
        let o = self.options.gnss;
        let drop = self.rng_gnss.random::<f64>() < o.dropout_prob;
        let n = [
            normal(&mut self.rng_gnss),
            normal(&mut self.rng_gnss),
            normal(&mut self.rng_gnss),
        ];
        let noise = match o.noise {
            GnssNoise::None => [0.0; 3],
            GnssNoise::Rtk {
                sigma_h_m,
                sigma_v_m,
            } => [sigma_h_m * n[0], sigma_h_m * n[1], sigma_v_m * n[2]],
            GnssNoise::Metre {
                sigma_h_m,
                sigma_v_m,
                bias_tau_s,
            } => {
                let dt_s = self.periods_ns[GNSS] as f64 * 1e-9;
                let a = (-dt_s / bias_tau_s.max(1e-3)).exp();
                let k = 0.8f64.sqrt() * (1.0 - a * a).sqrt();
                let b = [
                    normal(&mut self.rng_gnss),
                    normal(&mut self.rng_gnss),
                    normal(&mut self.rng_gnss),
                ];
                let sig = [sigma_h_m, sigma_h_m, sigma_v_m];
                let white = 0.2f64.sqrt();
                let mut e = [0.0; 3];
                for i in 0..3 {
                    self.gnss_bias_m[i] = a * self.gnss_bias_m[i] + k * sig[i] * b[i];
                    e[i] = self.gnss_bias_m[i] + white * sig[i] * n[i];
                }
                e
            }
        };
        if drop {
            return Ok(None);
        }
        let enu = Enu {
            east_m: self.pose.x_m + noise[0],
            north_m: self.pose.y_m + noise[1],
            up_m: self.z_m + noise[2],
        };
        let g = self.datum.to_geodetic(enu)?;
        let (sh, sv) = o.noise.sigmas_m();
        let mut cov = [0.0; 9];
        cov[0] = sh * sh;
        cov[4] = sh * sh;
        cov[8] = sv * sv;
        Ok(Some(GnssFix {
            t_ns: self.phys_t_ns,
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            alt_m: g.alt_m,
            horizontal_accuracy_m: sh,
            covariance_enu_m2: cov,
        }))
    }

    /// `world_from_camera` (optical frame) at the current true pose.
    pub fn world_from_camera(&self) -> Rigid3 {
        let wb = world_from_base(
            self.pose.x_m,
            self.pose.y_m,
            self.z_m,
            self.pose.yaw_rad,
            self.pitch_rad,
            self.roll_rad,
        );
        wb * self.options.camera.rig.base_from_camera
    }

    /// The frame exposed now: taken in the step, or asked of the render thread (whose frame
    /// comes out of a later step).
    fn camera(&mut self) -> Result<Option<CameraFrame>, SimError> {
        if self.capture.is_none() {
            return Ok(None);
        }
        let at = Exposure {
            t_ns: self.phys_t_ns,
            world_from_camera: self.world_from_camera(),
            roll_rad: self.roll_rad,
            pitch_rad: self.pitch_rad,
        };
        match self.capture.as_mut() {
            Some(Capture::Inline(c)) => Ok(c.capture(&at)?),
            Some(Capture::Thread(t)) => {
                t.expose(at);
                Ok(None)
            }
            None => Ok(None),
        }
    }

    /// The true μ/ν map on `grid` in the robot's ego frame (x forward, y left, the robot's
    /// heading), for this platform; trunks, walls and outside the world are 0. ν is clipped to 1
    /// (a quadruped's scaled ν may exceed it).
    pub fn truth_map(&self, grid: &BevGrid) -> BevMap {
        truth_map_at(&self.world, &self.profile, self.pose, grid)
    }
}

/// The true μ/ν map on `grid` about any ego pose.
pub fn truth_map_at(
    world: &World,
    profile: &RobotProfile,
    world_from_ego: Pose2,
    grid: &BevGrid,
) -> BevMap {
    let mut map = BevMap::filled(*grid, 0.0, 0.0);
    for iy in 0..grid.ny() {
        for ix in 0..grid.nx() {
            let [x, y] = world_from_ego.transform_point(grid.centre_m(ix, iy));
            let t = profile.traction_on(world.traction_at(x, y));
            map.set(ix, iy, t.mu as f32, t.nu as f32);
        }
    }
    map
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::SensorEvent as E;

    /// A small flat scenario: `base` ground, optional extra TOML, start at the origin facing east.
    pub(crate) fn scene(base: &str, extra: &str) -> Scenario {
        let text = format!(
            "name = \"test\"\nseed = 5\n[datum]\nlat_deg = 40.0\nlon_deg = -88.0\nalt_m = 200.0\n\
             [world]\nmin_m = [-20.0, -20.0]\nmax_m = [60.0, 20.0]\nbase = \"{base}\"\n\
             [start]\nx_m = 0.0\ny_m = 0.0\nyaw_deg = 0.0\n\
             [[waypoints]]\nlat_deg = 40.0\nlon_deg = -87.9997\n{extra}"
        );
        Scenario::from_toml_str(&text, "test.toml").unwrap()
    }

    fn drive(sim: &mut Sim, cmd: Command, seconds: u64) -> Vec<SensorEvent> {
        sim.set_command(cmd);
        let mut out = Vec::new();
        for _ in 0..seconds * 10 {
            out.extend(sim.step(100_000_000).unwrap());
        }
        out
    }

    fn truths(events: &[SensorEvent]) -> Vec<&TruthSample> {
        events
            .iter()
            .filter_map(|e| match e {
                E::Truth(t) => Some(t),
                _ => None,
            })
            .collect()
    }

    /// Serializes every event's numbers, bit for bit.
    fn bytes(events: &[SensorEvent]) -> Vec<u8> {
        let mut b = Vec::new();
        let mut f = |v: f64| b.extend_from_slice(&v.to_bits().to_le_bytes());
        for e in events {
            f(e.t_ns() as f64);
            match e {
                E::Gnss(g) => {
                    [g.lat_deg, g.lon_deg, g.alt_m, g.horizontal_accuracy_m]
                        .into_iter()
                        .chain(g.covariance_enu_m2)
                        .for_each(&mut f);
                }
                E::Imu(i) => [i.roll_rad, i.pitch_rad, i.yaw_rad]
                    .into_iter()
                    .for_each(&mut f),
                E::Command(c) => [c.cmd.v_mps, c.cmd.omega_radps]
                    .into_iter()
                    .for_each(&mut f),
                E::Camera(c) => {
                    c.rgb.iter().for_each(|&v| f(f64::from(v)));
                    c.depth_m.iter().for_each(|&v| f(f64::from(v)));
                }
                E::Truth(t) => [
                    t.pose.x_m,
                    t.pose.y_m,
                    t.pose.yaw_rad,
                    t.effective_traction.mu,
                    t.effective_traction.nu,
                    f64::from(t.collisions),
                ]
                .into_iter()
                .for_each(&mut f),
            }
        }
        b
    }

    fn run_belltower(seed: u64) -> Vec<u8> {
        let s = Scenario::builtin("belltower").unwrap();
        let mut sim = Sim::new(
            &s,
            RobotProfile::TERRASENTIA,
            seed,
            SimOptions {
                render: false,
                ..SimOptions::default()
            },
        )
        .unwrap();
        let mut ev = drive(
            &mut sim,
            Command {
                v_mps: 0.7,
                omega_radps: 0.1,
            },
            5,
        );
        ev.extend(drive(
            &mut sim,
            Command {
                v_mps: 0.5,
                omega_radps: -0.3,
            },
            3,
        ));
        bytes(&ev)
    }

    #[test]
    fn same_seed_and_commands_give_the_same_bytes() {
        let a = run_belltower(42);
        assert!(a.len() > 10_000);
        assert_eq!(a, run_belltower(42));
        assert_ne!(a, run_belltower(43));
    }

    #[test]
    fn straight_drive_over_mud_covers_mu_v_t() {
        let s = scene("mud", "");
        let mut sim = Sim::new(
            &s,
            RobotProfile::TERRASENTIA,
            7,
            SimOptions {
                render: false,
                ..SimOptions::default()
            },
        )
        .unwrap();
        let cmd = Command {
            v_mps: 0.7,
            omega_radps: 0.0,
        };
        drive(&mut sim, cmd, 2);
        let x0 = sim.pose().x_m;
        let ev = drive(&mut sim, cmd, 20);
        let covered = sim.pose().x_m - x0;
        let want = 0.3 * 0.7 * 20.0;
        assert!(
            (covered - want).abs() < 0.05 * want,
            "covered {covered} m, want {want} m"
        );
        let t = truths(&ev);
        assert!(t.iter().all(|t| (t.traction.mu - 0.3).abs() < 1e-12 && (t.traction.nu - 0.4).abs() < 1e-12));
        // The slip noise is there: the effective μ varies.
        assert!(
            t.iter()
                .any(|t| (t.effective_traction.mu - 0.3).abs() > 1e-3)
        );
    }

    /// Drives east at 0.7 m/s for 15 s, noiselessly, towards a 0.3 m trunk at (5, `y_m`).
    fn drive_at_trunk(y_m: f64) -> (Sim, Vec<SensorEvent>) {
        let tree = format!("[[trees]]\nat_m = [5.0, {y_m}]\nradius_m = 0.3\n");
        let s = scene("short_grass", &tree);
        let options = SimOptions::noiseless(false);
        let mut sim = Sim::new(&s, RobotProfile::TERRASENTIA, 1, options).unwrap();
        let ahead = Command {
            v_mps: 0.7,
            omega_radps: 0.0,
        };
        let ev = drive(&mut sim, ahead, 15);
        (sim, ev)
    }

    #[test]
    fn driving_into_a_trunk_stops_the_robot() {
        let (mut sim, ev) = drive_at_trunk(0.0);
        let x = sim.pose().x_m;
        // Footprint 0.3 m plus trunk radius 0.3 m: it stops just short of 4.4 m.
        assert!(x < 4.4 && x > 4.3, "stopped at {x}");
        let t = truths(&ev);
        let last = t.last().unwrap();
        assert!(last.in_collision);
        assert_eq!(last.collisions, 1);
        assert!(last.applied.v_mps.abs() < 1e-12);
        // The command log still shows the drive pushing forward: experience for the labeller.
        let cmds: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                E::Command(c) => Some(c.cmd.v_mps),
                _ => None,
            })
            .collect();
        assert!(
            cmds.last().is_some_and(|v| (*v - 0.7).abs() < 1e-9),
            "{cmds:?}"
        );
        // It stayed put for the last seconds while still being commanded forward.
        assert!(
            t[t.len() - 100..]
                .iter()
                .all(|s| (s.pose.x_m - x).abs() < 1e-12)
        );
        // Backing off frees it, once the drive has wound down from pushing forward.
        drive(
            &mut sim,
            Command {
                v_mps: -0.5,
                omega_radps: 0.0,
            },
            4,
        );
        assert!(sim.pose().x_m < x - 0.5);
        let ev = drive(&mut sim, Command::STOP, 1);
        assert!(!truths(&ev).last().unwrap().in_collision);
    }

    #[test]
    fn a_glancing_contact_slides_round_the_trunk() {
        // The trunk's centre is 0.3 m to the side of the robot's line: it touches the trunk off
        // centre, slides round it with the part of its motion along the bark, and goes on.
        let (sim, ev) = drive_at_trunk(-0.3);
        let p = sim.pose();
        assert!(p.x_m > 7.0, "held at x = {}", p.x_m);
        assert!(
            p.y_m > 0.0,
            "it was pushed off its line to the left: y = {}",
            p.y_m
        );
        let t = truths(&ev);
        assert_eq!(t.last().unwrap().collisions, 1);
        // It never entered the trunk.
        assert!(
            t.iter()
                .all(|s| (s.pose.x_m - 5.0).hypot(s.pose.y_m + 0.3) > 0.6 - 1e-9)
        );
        // While sliding it moved slower than driving: the applied speed is the slide's share.
        assert!(
            t.iter()
                .any(|s| s.applied.v_mps > 0.0 && s.applied.v_mps < 0.69)
        );
    }

    #[test]
    fn gnss_round_trips_through_the_datum() {
        let s = scene("short_grass", "");
        let mut sim = Sim::new(
            &s,
            RobotProfile::TERRASENTIA,
            3,
            SimOptions::noiseless(false),
        )
        .unwrap();
        let ev = drive(
            &mut sim,
            Command {
                v_mps: 0.7,
                omega_radps: 0.2,
            },
            5,
        );
        let d = s.datum();
        let mut last_truth = None;
        let mut n = 0;
        for e in &ev {
            match e {
                E::Truth(t) => last_truth = Some(t.pose),
                E::Gnss(g) => {
                    let p = last_truth.unwrap();
                    let enu = d
                        .to_enu(nav::geo::LatLonAlt::new(g.lat_deg, g.lon_deg, g.alt_m).unwrap())
                        .unwrap();
                    assert!(
                        (enu.east_m - p.x_m).abs() < 1e-4 && (enu.north_m - p.y_m).abs() < 1e-4
                    );
                    assert!((g.alt_m - 200.0).abs() < 1e-3);
                    n += 1;
                }
                _ => {}
            }
        }
        assert!(n >= 49, "{n} fixes in 5 s at 10 Hz");
        // The scenario's waypoint is 0.0003° of longitude east of the datum: about 25.6 m.
        let w = s.waypoints_enu()[0];
        let want = 6_378_137.0 / (1.0 - 0.006_694_38 * 40f64.to_radians().sin().powi(2)).sqrt()
            * 40f64.to_radians().cos()
            * 0.0003f64.to_radians();
        assert!(
            (w[0] - want).abs() < 0.01 && w[1].abs() < 0.01,
            "{w:?} vs {want}"
        );
    }

    #[test]
    fn sensors_run_at_their_rates_in_time_order() {
        let s = scene("short_grass", "");
        let mut o = SimOptions {
            render: false,
            ..SimOptions::default()
        };
        o.gnss.dropout_prob = 0.0;
        let mut sim = Sim::new(&s, RobotProfile::GO1, 3, o).unwrap();
        let ev = drive(
            &mut sim,
            Command {
                v_mps: 0.5,
                omega_radps: 0.0,
            },
            10,
        );
        let count = |f: fn(&SensorEvent) -> bool| ev.iter().filter(|e| f(e)).count();
        // Both ends of [0, 10] s are sample times.
        assert_eq!(count(|e| matches!(e, E::Imu(_))), 1001);
        assert_eq!(count(|e| matches!(e, E::Gnss(_))), 101);
        assert_eq!(count(|e| matches!(e, E::Command(_))), 501);
        assert_eq!(count(|e| matches!(e, E::Truth(_))), 501);
        assert!(ev.windows(2).all(|w| w[0].t_ns() <= w[1].t_ns()));
        // The compass carries its constant offset.
        let off: Vec<f64> = ev
            .iter()
            .filter_map(|e| match e {
                E::Imu(i) => Some(i.yaw_rad),
                _ => None,
            })
            .collect();
        let mean = off.iter().sum::<f64>() / off.len() as f64;
        assert!((mean - o.imu.compass_offset_rad).abs() < 0.005, "{mean}");
        assert_eq!(sim.time_ns(), 10_000_000_000);
    }

    #[test]
    fn truth_map_is_in_the_ego_frame() {
        let s = scene(
            "short_grass",
            "[[regions]]\nclass = \"mud\"\nrect = { min_m = [0.0, 3.0], max_m = [4.0, 5.0] }\n\
             [[trees]]\nat_m = [1.0, -4.0]\nradius_m = 0.3\n",
        );
        let mut sim = Sim::new(&s, RobotProfile::GO1, 3, SimOptions::noiseless(false)).unwrap();
        // Facing north, the mud (world x ∈ [0, 4], y ∈ [3, 5]) is ahead and to the right.
        sim.set_pose(Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let map = sim.truth_map(&BevGrid::PAPER);
        let cell = |x: f64, y: f64| {
            let g = map.grid();
            map.cell(g.x.index_of(x).unwrap(), g.y.index_of(y).unwrap())
        };
        let (mu, nu) = cell(4.0, -2.0);
        assert!(
            (mu - 0.3).abs() < 1e-6 && (nu - 1.0).abs() < 1e-6,
            "{mu} {nu}"
        );
        // The map is in the robot's terms: the quadruped's ν on short grass is 2.5 × 0.9.
        assert_eq!(cell(1.0, 1.0), (0.95, 2.25));
        // The trunk at world (1, −4) is behind-right... in ego: x = −4, y = −1: outside x ∈ [−2, 8].
        sim.set_pose(Pose2::new(1.0, -6.0, std::f64::consts::FRAC_PI_2));
        let map = sim.truth_map(&BevGrid::PAPER);
        let g = map.grid();
        assert_eq!(
            map.cell(g.x.index_of(2.05).unwrap(), g.y.index_of(0.05).unwrap()),
            (0.0, 0.0)
        );
    }
}
