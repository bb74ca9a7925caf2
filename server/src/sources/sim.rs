//! The simulator source: steps a world on the sim clock and produces GNSS, IMU, applied
//! commands, RGB-D frames and ground truth.
//!
//! Until the `sim` crate lands this is a stand-in world of our own, kept small and honest: flat
//! ground made of surface regions (short grass, tall grass, mud), tree trunks (cylinders) and
//! walls (boxes), eq. (1) dynamics with the true μ/ν under the robot, and a ray-cast RGB-D
//! camera. It sits behind [`Source`], so swapping in the `sim` crate changes nothing else.

use nav::geo::{Datum, Enu, LatLonAlt};
use nav::map::{BevGrid, BevMap};
use nav::model::{Command, Pose2, Traction};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use super::{Frame, Sensor, Source, Truth};

/// A surface class with its true traction and its colour.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Surface {
    mu: f64,
    nu: f64,
    rgb: [u8; 3],
}

const SHORT_GRASS: Surface = Surface {
    mu: 0.95,
    nu: 0.95,
    rgb: [86, 140, 60],
};
const TALL_GRASS: Surface = Surface {
    mu: 0.75,
    nu: 0.8,
    rgb: [150, 160, 70],
};
const MUD: Surface = Surface {
    mu: 0.3,
    nu: 0.4,
    rgb: [110, 85, 60],
};

#[derive(Debug, Clone)]
struct World {
    name: String,
    datum: Datum,
    start: Pose2,
    /// Axis-aligned regions `[x0, y0, x1, y1]` with their surface; later ones win.
    regions: Vec<([f64; 4], Surface)>,
    /// Tree trunks: centre and radius.
    trees: Vec<([f64; 2], f64)>,
    /// Walls: axis-aligned boxes `[x0, y0, x1, y1]`, 2.5 m tall.
    walls: Vec<[f64; 4]>,
    /// Waypoints in ENU.
    waypoints: Vec<[f64; 2]>,
    half_size_m: f64,
}

impl World {
    fn named(name: &str, seed: u64) -> anyhow::Result<Self> {
        let datum = Datum::new(LatLonAlt::new(40.1020, -88.2272, 220.0)?)?;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut w = Self {
            name: name.to_owned(),
            datum,
            start: Pose2::new(0.0, 0.0, 0.0),
            regions: Vec::new(),
            trees: Vec::new(),
            walls: Vec::new(),
            waypoints: Vec::new(),
            half_size_m: 100.0,
        };
        match name {
            "open-field" => {
                w.regions.push(([8.0, -12.0, 14.0, -6.0], MUD));
                w.regions.push(([-10.0, 8.0, 0.0, 14.0], TALL_GRASS));
                w.trees.push(([6.0, 3.5], 0.25));
                w.waypoints = vec![[6.0, 0.0], [8.0, 5.0], [3.0, 7.0]];
            }
            "belltower" => {
                // The direct route crosses tall grass; a building sits between the second and
                // the third waypoint with a doorway in its south wall.
                w.regions.push(([10.0, -4.0, 22.0, 4.0], TALL_GRASS));
                w.regions.push(([30.0, 10.0, 38.0, 16.0], MUD));
                w.walls.push([40.0, -10.0, 41.0, 10.0]);
                w.walls.push([40.0, 10.0, 55.0, 11.0]);
                w.walls.push([54.0, -10.0, 55.0, 10.0]);
                w.walls.push([40.0, -11.0, 45.5, -10.0]);
                w.walls.push([48.5, -11.0, 55.0, -10.0]);
                for _ in 0..25 {
                    let x: f64 = rng.random_range(-40.0..80.0);
                    let y: f64 = rng.random_range(-40.0..40.0);
                    if y.abs() > 6.0 && !(38.0..57.0).contains(&x) {
                        w.trees.push(([x, y], rng.random_range(0.15..0.4)));
                    }
                }
                w.waypoints = vec![[25.0, 0.0], [35.0, -16.0], [47.0, -16.0], [47.0, 0.0]];
            }
            "forest-loop" => {
                for _ in 0..300 {
                    let x: f64 = rng.random_range(-95.0..95.0);
                    let y: f64 = rng.random_range(-95.0..95.0);
                    let on_track = (x.abs() < 3.0 || (x - 90.0).abs() < 3.0)
                        && (-3.0..93.0).contains(&y)
                        || (y.abs() < 3.0 || (y - 90.0).abs() < 3.0) && (-3.0..93.0).contains(&x);
                    if !on_track && (x * x + y * y) > 9.0 {
                        w.trees.push(([x, y], rng.random_range(0.15..0.45)));
                    }
                }
                w.waypoints = vec![[45.0, 0.0], [45.0, 45.0], [0.0, 45.0], [0.0, 0.0]];
            }
            other => anyhow::bail!(
                "unknown scenario {other:?} (the stand-in world knows open-field, belltower, \
                 forest-loop)"
            ),
        }
        Ok(w)
    }

    fn surface(&self, x: f64, y: f64) -> Surface {
        self.regions
            .iter()
            .rev()
            .find(|(r, _)| x >= r[0] && x <= r[2] && y >= r[1] && y <= r[3])
            .map_or(SHORT_GRASS, |(_, s)| *s)
    }

    fn blocked(&self, x: f64, y: f64, margin_m: f64) -> bool {
        self.trees.iter().any(|(c, r)| {
            let (dx, dy) = (x - c[0], y - c[1]);
            dx * dx + dy * dy < (r + margin_m) * (r + margin_m)
        }) || self.walls.iter().any(|b| {
            x > b[0] - margin_m && x < b[2] + margin_m && y > b[1] - margin_m && y < b[3] + margin_m
        }) || x.abs() > self.half_size_m
            || y.abs() > self.half_size_m
    }

    /// True traction at a point: 0 inside obstacles.
    fn traction(&self, x: f64, y: f64) -> Traction {
        if self.blocked(x, y, 0.0) {
            Traction::NONE
        } else {
            let s = self.surface(x, y);
            Traction { mu: s.mu, nu: s.nu }
        }
    }

    /// Casts a ray from `o` along `d` (world frame, 3-D) and returns the hit distance along
    /// the ray and the colour, or `None` for sky.
    fn cast(&self, o: [f64; 3], d: [f64; 3], max_m: f64) -> Option<(f64, [u8; 3])> {
        let mut best: Option<(f64, [u8; 3])> = None;
        let mut take = |t: f64, rgb: [u8; 3]| {
            if t > 1e-6 && t < max_m && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, rgb));
            }
        };
        if d[2] < -1e-9 {
            let t = -o[2] / d[2];
            let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
            let s = self.surface(x, y);
            // A little checker shading so that motion is visible in the image.
            let shade = if ((x.floor() + y.floor()) as i64).rem_euclid(2) == 0 {
                1.0
            } else {
                0.9
            };
            take(t, s.rgb.map(|c| (f64::from(c) * shade) as u8));
        }
        let dxy2 = d[0] * d[0] + d[1] * d[1];
        if dxy2 > 1e-12 {
            for (c, r) in &self.trees {
                let (fx, fy) = (o[0] - c[0], o[1] - c[1]);
                let b = fx * d[0] + fy * d[1];
                let cc = fx * fx + fy * fy - r * r;
                let disc = b * b - dxy2 * cc;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / dxy2;
                    let z = o[2] + t * d[2];
                    if (0.0..6.0).contains(&z) {
                        take(t, [90, 60, 40]);
                    }
                }
            }
            for b in &self.walls {
                // Slab test in x and y; walls are 2.5 m tall.
                let (mut t0, mut t1) = (0.0_f64, max_m);
                for (k, (lo, hi)) in [(0, (b[0], b[2])), (1, (b[1], b[3]))] {
                    if d[k].abs() < 1e-12 {
                        if o[k] < lo || o[k] > hi {
                            t0 = f64::INFINITY;
                        }
                    } else {
                        let (a, bb) = ((lo - o[k]) / d[k], (hi - o[k]) / d[k]);
                        t0 = t0.max(a.min(bb));
                        t1 = t1.min(a.max(bb));
                    }
                }
                if t0 <= t1 && (0.0..2.5).contains(&(o[2] + t0 * d[2])) {
                    take(t0, [170, 165, 160]);
                }
            }
        }
        best
    }
}

/// Camera set-up: 320×180, about 90° horizontal field of view, 0.17 m forward and 0.3 m up,
/// pitched 10° down.
const CAM_W: u32 = 320;
const CAM_H: u32 = 180;
const CAM_FX: f64 = 160.0;
const CAM_FWD_M: f64 = 0.17;
const CAM_UP_M: f64 = 0.3;
const CAM_PITCH_RAD: f64 = 0.1745;
const DEPTH_MAX_M: f64 = 20.0;

/// Rates on the sim clock.
const GNSS_PERIOD_NS: u64 = 100_000_000;
const IMU_PERIOD_NS: u64 = 20_000_000;
const CAMERA_PERIOD_NS: u64 = 200_000_000;
const TRUTH_PERIOD_NS: u64 = 100_000_000;

/// The stand-in simulator.
#[derive(Debug)]
pub struct SimSource {
    world: World,
    robot: String,
    pose: Pose2,
    t_ns: u64,
    rng: rand_pcg::Pcg64,
    collisions: u32,
    in_contact: bool,
    dtheta_rad: f64,
    speed_mps: f64,
    nu_gain: f64,
    next_gnss: u64,
    next_imu: u64,
    next_camera: u64,
    next_truth: u64,
    camera_enabled: bool,
}

impl SimSource {
    /// A world by scenario name, robot profile (`terrasentia` or `go1`) and seed.
    pub fn new(scenario: &str, robot: &str, seed: u64) -> anyhow::Result<Self> {
        let world = World::named(scenario, seed)?;
        let nu_gain = match robot {
            "terrasentia" => 1.0,
            "go1" => 2.5,
            other => anyhow::bail!("unknown robot {other:?} (terrasentia or go1)"),
        };
        Ok(Self {
            pose: world.start,
            world,
            robot: robot.to_owned(),
            t_ns: 0,
            rng: rand_pcg::Pcg64::seed_from_u64(seed ^ 0x5eed),
            collisions: 0,
            in_contact: false,
            dtheta_rad: 0.05,
            speed_mps: 0.0,
            nu_gain,
            next_gnss: 0,
            next_imu: 0,
            next_camera: 0,
            next_truth: 0,
            camera_enabled: true,
        })
    }

    /// Turns camera rendering off (for headless runs that do not need images).
    pub fn set_camera(&mut self, enabled: bool) {
        self.camera_enabled = enabled;
    }

    fn gauss(&mut self, sigma: f64) -> f64 {
        Normal::new(0.0, sigma).map_or(0.0, |n| n.sample(&mut self.rng))
    }

    fn render(&self) -> Frame {
        let (w, h) = (CAM_W as usize, CAM_H as usize);
        let (cx, cy) = (f64::from(CAM_W) / 2.0, f64::from(CAM_H) / 2.0);
        let (sy, cyaw) = self.pose.yaw_rad.sin_cos();
        let (sp, cp) = CAM_PITCH_RAD.sin_cos();
        let o = [
            self.pose.x_m + CAM_FWD_M * cyaw,
            self.pose.y_m + CAM_FWD_M * sy,
            CAM_UP_M,
        ];
        let mut rgb = vec![0_u8; w * h * 3];
        let mut depth_m = vec![0_f32; w * h];
        for v in 0..h {
            for u in 0..w {
                // Optical ray (x right, y down, z forward) → body (x fwd, y left, z up),
                // pitched down, then yawed into the world.
                let (ox, oy) = (
                    (u as f64 + 0.5 - cx) / CAM_FX,
                    (v as f64 + 0.5 - cy) / CAM_FX,
                );
                let (bx, by, bz) = (1.0, -ox, -oy);
                let (px, pz) = (bx * cp + bz * sp, -bx * sp + bz * cp);
                let d = [px * cyaw - by * sy, px * sy + by * cyaw, pz];
                let i = v * w + u;
                match self.world.cast(o, d, DEPTH_MAX_M * 3.0) {
                    Some((t, c)) => {
                        // The ray has unit z in the optical frame, so `t` is the z-depth.
                        if t <= DEPTH_MAX_M {
                            depth_m[i] = t as f32;
                        }
                        rgb[3 * i..3 * i + 3].copy_from_slice(&c);
                    }
                    None => {
                        let g = (200.0 - 60.0 * v as f64 / h as f64) as u8;
                        rgb[3 * i..3 * i + 3].copy_from_slice(&[g / 2 + 60, g / 2 + 90, 230]);
                    }
                }
            }
        }
        // Optical frame in the body: rotate body→optical (z fwd, x right, y down) and pitch.
        let half = CAM_PITCH_RAD / 2.0;
        let pitch_q = [0.0, half.sin(), 0.0, half.cos()];
        let optical_q = [-0.5, 0.5, -0.5, 0.5];
        Frame {
            t_ns: self.t_ns,
            width: CAM_W,
            height: CAM_H,
            rgb,
            depth_m,
            intrinsics: [CAM_FX, CAM_FX, cx, cy],
            base_from_camera: ([CAM_FWD_M, 0.0, CAM_UP_M], quat_mul(pitch_q, optical_q)),
        }
    }
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

impl Source for SimSource {
    fn scenario(&self) -> &str {
        &self.world.name
    }

    fn robot(&self) -> &str {
        &self.robot
    }

    fn datum(&self) -> Datum {
        self.world.datum
    }

    fn default_waypoints(&self) -> Vec<LatLonAlt> {
        self.world
            .waypoints
            .iter()
            .filter_map(|p| {
                self.world
                    .datum
                    .to_geodetic(Enu {
                        east_m: p[0],
                        north_m: p[1],
                        up_m: 0.0,
                    })
                    .ok()
            })
            .collect()
    }

    fn now_ns(&self) -> u64 {
        self.t_ns
    }

    fn step(&mut self, command: Command, dt_ns: u64) -> Vec<Sensor> {
        let dt_s = dt_ns as f64 * 1e-9;
        let mut tr = self.world.traction(self.pose.x_m, self.pose.y_m);
        tr.nu = (tr.nu * self.nu_gain).min(2.5);
        let slip = 1.0 + self.gauss(0.02);
        let cmd = if command.v_mps.is_finite() && command.omega_radps.is_finite() {
            command
        } else {
            Command::STOP
        };
        let next = nav::model::step(
            self.pose,
            cmd,
            Traction {
                mu: tr.mu * slip,
                nu: tr.nu,
            },
            dt_s,
        );
        if self.world.blocked(next.x_m, next.y_m, 0.3) {
            if !self.in_contact {
                self.collisions += 1;
            }
            self.in_contact = true;
            self.speed_mps = 0.0;
            self.pose.yaw_rad = next.yaw_rad;
        } else {
            self.in_contact = false;
            self.speed_mps = ((next.x_m - self.pose.x_m).hypot(next.y_m - self.pose.y_m)) / dt_s;
            self.pose = next;
        }
        self.pose.yaw_rad = nav::model::wrap_angle(self.pose.yaw_rad);
        self.t_ns += dt_ns;
        let t_ns = self.t_ns;
        let mut out = vec![Sensor::Applied { t_ns, command: cmd }];
        if t_ns >= self.next_imu {
            self.next_imu = t_ns + IMU_PERIOD_NS;
            let yaw =
                nav::model::wrap_angle(self.pose.yaw_rad + self.dtheta_rad + self.gauss(0.01));
            out.push(Sensor::Imu {
                t_ns,
                roll_rad: self.gauss(0.005),
                pitch_rad: self.gauss(0.005),
                yaw_rad: yaw,
            });
        }
        if t_ns >= self.next_gnss {
            self.next_gnss = t_ns + GNSS_PERIOD_NS;
            let sigma = 0.02;
            let enu = Enu {
                east_m: self.pose.x_m + self.gauss(sigma),
                north_m: self.pose.y_m + self.gauss(sigma),
                up_m: self.gauss(sigma * 2.0),
            };
            if let Ok(fix) = self.world.datum.to_geodetic(enu) {
                let v = sigma * sigma;
                out.push(Sensor::Gnss {
                    t_ns,
                    fix,
                    covariance_m2: [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, 4.0 * v],
                });
            }
        }
        if self.camera_enabled && t_ns >= self.next_camera {
            self.next_camera = t_ns + CAMERA_PERIOD_NS;
            out.push(Sensor::Camera(Box::new(self.render())));
        }
        if t_ns >= self.next_truth {
            self.next_truth = t_ns + TRUTH_PERIOD_NS;
            out.push(Sensor::Truth(Truth {
                t_ns,
                pose: self.pose,
                mu: tr.mu,
                nu: tr.nu,
                collisions: self.collisions,
                dtheta_rad: self.dtheta_rad,
                speed_mps: self.speed_mps,
            }));
        }
        out
    }

    fn truth_map(&self, pose: Pose2, ego: &BevGrid) -> Option<BevMap> {
        let mut m = BevMap::filled(*ego, 0.0, 0.0);
        for iy in 0..ego.ny() {
            for ix in 0..ego.nx() {
                let c = ego.centre_m(ix, iy);
                let p = pose.transform_point(c);
                let t = self.world.traction(p[0], p[1]);
                m.set(ix, iy, t.mu as f32, t.nu as f32);
            }
        }
        Some(m)
    }

    fn describe(&self) -> String {
        format!(
            "stand-in simulator (server/src/sources/sim.rs) until the sim crate lands: \
             scenario {}, robot {}",
            self.world.name, self.robot
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(scenario: &str, cmd: Command, secs: u64) -> (SimSource, Vec<Sensor>) {
        let mut s = SimSource::new(scenario, "terrasentia", 7).ok();
        assert!(s.is_some(), "{scenario} builds");
        let mut s = s.take().unwrap_or_else(|| unreachable!());
        let mut all = Vec::new();
        for _ in 0..secs * 100 {
            all.extend(s.step(cmd, 10_000_000));
        }
        (s, all)
    }

    #[test]
    fn drives_and_senses() {
        let cmd = Command {
            v_mps: 0.5,
            omega_radps: 0.0,
        };
        let (s, out) = check("open-field", cmd, 2);
        let x = s.pose.x_m;
        assert!((0.8..1.2).contains(&x), "drove {x} m");
        let cams = out
            .iter()
            .filter(|o| matches!(o, Sensor::Camera(_)))
            .count();
        let gnss = out
            .iter()
            .filter(|o| matches!(o, Sensor::Gnss { .. }))
            .count();
        assert_eq!((cams, gnss), (10, 20));
        let frame = out.iter().find_map(|o| match o {
            Sensor::Camera(f) => Some(f.clone()),
            _ => None,
        });
        // The bottom centre pixel sees the ground a little ahead of the robot.
        let d = frame.map(|f| f.depth_m[((f.height - 1) * f.width + f.width / 2) as usize]);
        assert!(d.is_some_and(|d| d > 0.3 && d < 3.0), "depth {d:?}");
    }

    #[test]
    fn a_tree_stops_the_robot() {
        let mut s =
            SimSource::new("open-field", "terrasentia", 1).unwrap_or_else(|e| unreachable!("{e}"));
        s.pose = Pose2::new(4.0, 3.5, 0.0);
        for _ in 0..500 {
            s.step(
                Command {
                    v_mps: 0.7,
                    omega_radps: 0.0,
                },
                10_000_000,
            );
        }
        assert!(s.pose.x_m < 6.0 - 0.25, "stopped at {}", s.pose.x_m);
        assert_eq!(s.collisions, 1);
    }

    #[test]
    fn unknown_scenario_is_an_error() {
        let e = SimSource::new("moon", "terrasentia", 1)
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|m| m.contains("moon")));
    }
}
