//! The simulator source: the `sim` crate's world, robot and sensors behind [`Source`], its
//! events mapped onto the pipeline's [`Sensor`]s (GNSS, IMU, applied commands, RGB-D frames
//! rendered with the sim's wgpu renderer on its camera schedule, and ground truth).

use ::sim::{RobotProfile, Scenario, SensorEvent, Sim, SimOptions};
use nav::geo::{Datum, LatLonAlt};
use nav::map::{BevGrid, BevMap};
use nav::model::{Command, Pose2};
use nav::perceive::camera::rigid_to_xyzw;

use super::{Frame, Sensor, Source, Truth};

/// The simulator, stepped by the pipeline.
#[derive(Debug)]
pub struct SimSource {
    sim: Sim,
    scenario: Scenario,
    robot: String,
    adapter: Option<String>,
    last_truth: Option<(u64, Pose2)>,
    speed_mps: f64,
    /// The first step error, reported once (the sim keeps stepping without the failed sample).
    step_error_reported: bool,
    /// The simulated robot's profile.
    profile: RobotProfile,
    /// Whether the oracle map hides trunks and walls (data collection).
    obstacles_hidden: bool,
    /// Where the robot has hit something (world x, y): hidden obstacles near these are shown.
    contacts_m: Vec<[f64; 2]>,
    /// The sim's collision count when last looked at.
    collisions_seen: u32,
}

/// Whether and how the simulator's camera renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Camera {
    /// No camera frames.
    Off,
    /// Rendered in the step: the step waits for the frame, and a run is repeatable (runs as
    /// fast as possible: datasets, `bench nav`).
    InStep,
    /// Rendered on a thread of its own at a lower priority: the pipeline keeps stepping while
    /// a frame renders, and the frame arrives when done, stamped with its exposure time, as a
    /// real camera's does (paced runs).
    OnThread,
}

impl Camera {
    /// The camera a run at `speed` uses (0: as fast as possible).
    pub fn for_speed(speed: f64) -> Self {
        if speed > 0.0 {
            Self::OnThread
        } else {
            Self::InStep
        }
    }
}

/// Hidden obstacles within this distance of a place the robot hit something are shown again:
/// the exploring driver learns of a trunk by bumping into it, and then steers around it.
const REVEAL_RADIUS_M: f64 = 2.5;
/// At most this many contact places are remembered (the oldest are forgotten first).
const MAX_CONTACTS: usize = 256;

impl SimSource {
    /// A built-in scenario (`belltower`, `forest-loop`, `open-field`) or a scenario file, a
    /// robot profile (`terrasentia`, `go1`) and a noise seed. Unless `camera` is off the sim
    /// renders RGB-D frames (it needs a wgpu adapter).
    pub fn new(scenario: &str, robot: &str, seed: u64, camera: Camera) -> anyhow::Result<Self> {
        let scn = Scenario::by_name_or_path(scenario)?;
        let profile = RobotProfile::from_name(robot)?;
        let options = SimOptions {
            render: camera != Camera::Off,
            render_on_thread: camera == Camera::OnThread,
            ..SimOptions::default()
        };
        let sim = Sim::new(&scn, profile, seed, options)?;
        let adapter = sim.adapter().map(|(name, backend)| {
            let on = if camera == Camera::OnThread {
                ", on its own thread"
            } else {
                ""
            };
            format!("{name} ({backend}{on})")
        });
        Ok(Self {
            sim,
            scenario: scn,
            robot: profile.name.to_owned(),
            profile,
            adapter,
            last_truth: None,
            speed_mps: 0.0,
            step_error_reported: false,
            obstacles_hidden: false,
            contacts_m: Vec::new(),
            collisions_seen: 0,
        })
    }

    /// Hides trunks and walls from the `oracle` map (not from the recorded truth), so a data
    /// collection drive meets obstacles the way a robot without a map does. Those within
    /// [`REVEAL_RADIUS_M`] of a place the robot has hit something are shown again, so it backs
    /// off a trunk it is pinned against instead of pushing into it for the rest of the drive.
    pub fn hide_obstacles_from_oracle(&mut self, hidden: bool) {
        self.obstacles_hidden = hidden;
    }

    /// Sets the sun of the camera frames (datasets randomize it).
    pub fn set_lighting(&mut self, lighting: sim::Lighting) {
        self.sim.set_lighting(lighting);
    }

    /// Notes where the robot is when the sim counts a new collision.
    fn remember_contact(&mut self) {
        let n = self.sim.collisions();
        if n == self.collisions_seen {
            return;
        }
        self.collisions_seen = n;
        let p = self.sim.pose();
        let near = |c: &[f64; 2]| (c[0] - p.x_m).hypot(c[1] - p.y_m) < 0.5;
        if !self.contacts_m.iter().any(near) {
            if self.contacts_m.len() == MAX_CONTACTS {
                self.contacts_m.remove(0);
            }
            self.contacts_m.push([p.x_m, p.y_m]);
        }
    }

    /// Whether a hidden obstacle at world (x, y) has been found by touch.
    fn revealed(&self, x_m: f64, y_m: f64) -> bool {
        self.contacts_m
            .iter()
            .any(|c| (c[0] - x_m).hypot(c[1] - y_m) <= REVEAL_RADIUS_M)
    }

    fn convert(&mut self, ev: SensorEvent) -> Option<Sensor> {
        Some(match ev {
            SensorEvent::Gnss(g) => Sensor::Gnss {
                t_ns: g.t_ns,
                fix: LatLonAlt::new(g.lat_deg, g.lon_deg, g.alt_m).ok()?,
                covariance_m2: g.covariance_enu_m2,
            },
            SensorEvent::Imu(i) => Sensor::Imu {
                t_ns: i.t_ns,
                roll_rad: i.roll_rad,
                pitch_rad: i.pitch_rad,
                yaw_rad: i.yaw_rad,
            },
            SensorEvent::Command(c) => Sensor::Applied {
                t_ns: c.t_ns,
                command: c.cmd,
            },
            SensorEvent::Camera(f) => {
                let k = f.intrinsics;
                Sensor::Camera(Box::new(Frame {
                    t_ns: f.t_ns,
                    width: f.width,
                    height: f.height,
                    rgb: f.rgb.into(),
                    depth_m: f.depth_m,
                    intrinsics: [k.fx, k.fy, k.cx, k.cy],
                    base_from_camera: rigid_to_xyzw(&f.base_from_camera),
                }))
            }
            SensorEvent::Truth(t) => {
                // Speed over ground from consecutive true poses (0 while in contact).
                if let Some((t0, p0)) = self.last_truth
                    && t.t_ns > t0
                {
                    let dt_s = (t.t_ns - t0) as f64 * 1e-9;
                    self.speed_mps = (t.pose.x_m - p0.x_m).hypot(t.pose.y_m - p0.y_m) / dt_s;
                }
                self.last_truth = Some((t.t_ns, t.pose));
                Sensor::Truth(Truth {
                    t_ns: t.t_ns,
                    pose: t.pose,
                    mu: t.traction.mu,
                    nu: t.traction.nu,
                    collisions: t.collisions,
                    // The sim's IMU reads `yaw + offset`; the estimator's Δθ is what it adds to
                    // the IMU yaw to get the true heading (the paper's h), so the truth is −offset.
                    dtheta_rad: -self.sim.options().imu.compass_offset_rad,
                    speed_mps: self.speed_mps,
                })
            }
        })
    }
}

impl Source for SimSource {
    fn scenario(&self) -> &str {
        self.scenario.name()
    }

    fn robot(&self) -> &str {
        &self.robot
    }

    fn profile(&self) -> RobotProfile {
        self.profile
    }

    fn datum(&self) -> Datum {
        self.scenario.datum()
    }

    fn default_waypoints(&self) -> Vec<LatLonAlt> {
        self.scenario.waypoints().to_vec()
    }

    fn now_ns(&self) -> u64 {
        self.sim.time_ns()
    }

    fn step(&mut self, command: Command, dt_ns: u64) -> Vec<Sensor> {
        self.sim.set_command(command);
        match self.sim.step(dt_ns) {
            Ok(events) => {
                self.remember_contact();
                events.into_iter().filter_map(|e| self.convert(e)).collect()
            }
            Err(e) => {
                // The pipeline sees the missing samples as stale data and stops safely.
                if !self.step_error_reported {
                    self.step_error_reported = true;
                    eprintln!(
                        "simulator step failed at t = {} ns: {e}",
                        self.sim.time_ns()
                    );
                }
                Vec::new()
            }
        }
    }

    fn truth_map(&self, pose: Pose2, ego: &BevGrid) -> Option<BevMap> {
        Some(::sim::truth_map_at(
            self.sim.world(),
            self.sim.profile(),
            pose,
            ego,
        ))
    }

    fn oracle_map(&self, pose: Pose2, ego: &BevGrid) -> Option<BevMap> {
        let mut map = self.truth_map(pose, ego)?;
        if self.obstacles_hidden {
            // The driver sees the ground but not the trunks and walls (until it hits one): it
            // will push against them now and then, as an operator collecting data does.
            let ground = self
                .sim
                .profile()
                .traction_on(::sim::SurfaceClass::ShortGrass.traction());
            for iy in 0..ego.ny() {
                for ix in 0..ego.nx() {
                    let (mu, nu) = map.cell(ix, iy);
                    let obstacle = mu <= 0.0 && nu <= 0.0;
                    if obstacle {
                        let [x, y] = pose.transform_point(ego.centre_m(ix, iy));
                        if !self.revealed(x, y) {
                            map.set(ix, iy, ground.mu as f32, ground.nu as f32);
                        }
                    }
                }
            }
        }
        Some(map)
    }

    fn describe(&self) -> String {
        // A paced run's camera skips an exposure that falls due while the last frame renders.
        let skipped = match self.sim.camera_frames_skipped() {
            0 => String::new(),
            n => format!(" ({n} exposures skipped while a frame rendered)"),
        };
        format!(
            "sim crate: scenario {} ({}), robot {}, camera {}{skipped}",
            self.scenario.name(),
            self.scenario.source(),
            self.robot,
            self.adapter.as_deref().unwrap_or("off")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds the source without the camera, drives it for `secs` and returns what came out.
    fn check(scenario: &str, robot: &str, cmd: Command, secs: u64) -> (SimSource, Vec<Sensor>) {
        let s = SimSource::new(scenario, robot, 7, Camera::Off);
        let mut s = s.unwrap_or_else(|e| panic!("{scenario}/{robot}: {e}"));
        let mut all = Vec::new();
        for _ in 0..secs * 100 {
            all.extend(s.step(cmd, 10_000_000));
        }
        (s, all)
    }

    #[test]
    fn every_scenario_and_robot_drives_and_senses() {
        let cmd = Command {
            v_mps: 0.5,
            omega_radps: 0.0,
        };
        for scenario in ["belltower", "forest-loop", "open-field"] {
            for robot in ["terrasentia", "go1"] {
                let (s, out) = check(scenario, robot, cmd, 2);
                assert_eq!(s.scenario(), scenario);
                assert_eq!(s.now_ns(), 2_000_000_000);
                let gnss = out
                    .iter()
                    .filter(|o| matches!(o, Sensor::Gnss { .. }))
                    .count();
                let imu = out
                    .iter()
                    .filter(|o| matches!(o, Sensor::Imu { .. }))
                    .count();
                assert!(gnss >= 15 && imu >= 150, "{scenario}/{robot}: {gnss} {imu}");
                assert!(!s.default_waypoints().is_empty(), "{scenario}");
            }
        }
        let (s, out) = check("open-field", "terrasentia", cmd, 2);
        let last = out.iter().rev().find_map(|o| match o {
            Sensor::Truth(t) => Some(t.clone()),
            _ => None,
        });
        let last = last.unwrap_or_else(|| panic!("no truth"));
        assert!(last.pose.x_m > 0.5, "drove {} m", last.pose.x_m);
        assert!(last.speed_mps > 0.3, "speed {}", last.speed_mps);
        let m = s.truth_map(last.pose, &BevGrid::PAPER);
        assert!(m.is_some_and(|m| m.grid().nx() == 100));
    }

    #[test]
    fn the_camera_extrinsic_round_trips() {
        // The rig's extrinsic, sent as a translation and an [x, y, z, w] quaternion, is what the
        // pipeline reads back.
        let b = ::sim::CameraRig::zed2_like().base_from_camera;
        let back = crate::sources::rigid_from(rigid_to_xyzw(&b));
        let err = (back.to_homogeneous() - b.to_homogeneous()).amax();
        assert!(err < 1e-12, "{err}");
    }

    #[test]
    fn a_hidden_trunk_shows_on_the_oracle_map_once_the_robot_has_hit_it() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let path = dir.path().join("trunk.toml");
        let scenario = "name = \"trunk\"\nseed = 5\n[datum]\nlat_deg = 40.0\nlon_deg = -88.0\n\
                        alt_m = 200.0\n[world]\nmin_m = [-20.0, -20.0]\nmax_m = [60.0, 20.0]\n\
                        base = \"short_grass\"\n[start]\nx_m = 0.0\ny_m = 0.0\nyaw_deg = 0.0\n\
                        [[waypoints]]\nlat_deg = 40.0\nlon_deg = -87.9997\n\
                        [[trees]]\nat_m = [5.0, 0.0]\nradius_m = 0.3\n";
        std::fs::write(&path, scenario).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let s = SimSource::new(&path.to_string_lossy(), "terrasentia", 1, Camera::Off);
        let mut s = s.unwrap_or_else(|e| panic!("{e}"));
        s.hide_obstacles_from_oracle(true);
        let at = Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        // The cells of trunk (μ = ν = 0) on a map.
        let blocked = |m: Option<BevMap>| {
            let m = m.unwrap_or_else(|| panic!("no map"));
            let g = *m.grid();
            (0..g.ny())
                .flat_map(|iy| (0..g.nx()).map(move |ix| (ix, iy)))
                .filter(|&(ix, iy)| m.cell(ix, iy) == (0.0, 0.0))
                .count()
        };
        let trunk = blocked(s.truth_map(at, &BevGrid::PAPER));
        assert!(trunk > 0, "the trunk is on the true map");
        let oracle = |s: &SimSource| blocked(s.oracle_map(at, &BevGrid::PAPER));
        assert_eq!(oracle(&s), 0, "the trunk is hidden before any contact");
        let ahead = Command {
            v_mps: 0.7,
            omega_radps: 0.0,
        };
        for _ in 0..1500 {
            s.step(ahead, 10_000_000);
        }
        assert_eq!(s.sim.collisions(), 1);
        assert_eq!(oracle(&s), trunk, "the trunk is shown once hit");
    }

    #[test]
    fn unknown_names_are_errors() {
        let e = SimSource::new("moon", "terrasentia", 1, Camera::Off)
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|m| m.contains("moon")));
        let e = SimSource::new("open-field", "tractor", 1, Camera::Off)
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|m| m.contains("tractor")));
    }
}
