//! Stand-ins for the navigation stages that have not landed in `nav` yet (the RHE, MPPI and
//! the mission), behind the shapes the pipeline needs. Each says what it is in its output, so
//! nobody mistakes it for the real thing; each is replaced by its `nav` module when it lands.

use nav::map::PlacedMap;
use nav::model::{Command, Pose2, Traction, TractionField};

/// The pose estimate: the latest GNSS position and IMU yaw, with μ = ν = 1 assumed (the RHE
/// replaces it).
#[derive(Debug, Clone, Default)]
pub struct Estimator {
    position: Option<(u64, [f64; 2])>,
    yaw: Option<(u64, f64)>,
}

/// One estimate.
#[derive(Debug, Clone, Copy)]
pub struct Estimate {
    /// Time of the newest input.
    pub t_ns: u64,
    /// Pose in the world frame.
    pub pose: Pose2,
    /// Estimated traction.
    pub traction: Traction,
    /// Compass offset.
    pub dtheta_rad: f64,
}

impl Estimator {
    /// Takes a GNSS fix already in ENU.
    pub fn gnss(&mut self, t_ns: u64, east_m: f64, north_m: f64) {
        if east_m.is_finite() && north_m.is_finite() {
            self.position = Some((t_ns, [east_m, north_m]));
        }
    }

    /// Takes an IMU yaw.
    pub fn imu(&mut self, t_ns: u64, yaw_rad: f64) {
        if yaw_rad.is_finite() {
            self.yaw = Some((t_ns, yaw_rad));
        }
    }

    /// The estimate at `now_ns`, or why there is none (no data, or data older than 1 s).
    pub fn estimate(&self, now_ns: u64) -> Result<Estimate, String> {
        let (tp, p) = self.position.ok_or("no GNSS fix yet")?;
        let (ty, yaw) = self.yaw.ok_or("no IMU yaw yet")?;
        let newest = tp.max(ty);
        let oldest = tp.min(ty);
        if now_ns.saturating_sub(oldest) > 1_000_000_000 {
            return Err(format!(
                "stale input: newest GNSS/IMU is {:.1} s old",
                now_ns.saturating_sub(oldest) as f64 * 1e-9
            ));
        }
        Ok(Estimate {
            t_ns: newest,
            pose: Pose2::new(p[0], p[1], yaw),
            traction: Traction::FULL,
            dtheta_rad: 0.0,
        })
    }
}

/// Controller weights (the MPPI parameters of docs/protocol.md).
#[derive(Debug, Clone, Copy)]
#[allow(missing_docs)] // The names are the parameter names of docs/protocol.md.
pub struct Weights {
    pub w_mu: f64,
    pub w_nu: f64,
    pub q_pos: f64,
    pub q_yaw: f64,
    pub r_v: f64,
    pub r_omega: f64,
    pub qn_pos: f64,
    pub lambda: f64,
    pub max_speed_mps: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            w_mu: 2.0,
            w_nu: 1.0,
            q_pos: 1.0,
            q_yaw: 0.2,
            r_v: 0.1,
            r_omega: 0.1,
            qn_pos: 5.0,
            lambda: 1.0,
            max_speed_mps: 0.7,
        }
    }
}

/// One evaluated rollout.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// Normalized weight.
    pub weight: f64,
    /// Positions in the world frame.
    pub xy: Vec<[f64; 2]>,
    /// Total cost.
    pub cost: f64,
}

/// One control solution.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The command to apply.
    pub command: Command,
    /// The chosen path (the command rolled out).
    pub best: Vec<[f64; 2]>,
    /// Rollouts, best first.
    pub rollouts: Vec<Rollout>,
    /// Per-critic totals of the chosen path: (name, weight, cost).
    pub critics: Vec<(&'static str, f64, f64)>,
    /// Why the command is zero, if it is.
    pub stop_reason: Option<String>,
}

struct Field<'a>(&'a PlacedMap);

impl TractionField for Field<'_> {
    fn traction_at(&self, x_m: f64, y_m: f64) -> Traction {
        self.0.traction_at(x_m, y_m)
    }
}

const HORIZON_STEPS: usize = 30;
const DT_S: f64 = 0.1;

/// A sampling controller over constant-command arcs, weighted MPPI-style (the MPPI replaces
/// it): each candidate (v, ω) is rolled out through the map's traction field and scored by
/// distance to the target, traversability and effort.
pub fn control(
    pose: Pose2,
    target: [f64; 2],
    map: &PlacedMap,
    w: &Weights,
) -> Result<Plan, String> {
    if !pose.is_finite() || !target[0].is_finite() || !target[1].is_finite() {
        return Err("non-finite pose or target".into());
    }
    let field = Field(map);
    let mut cands = Vec::new();
    for vi in 1..=3 {
        for oi in 0..=16 {
            let v = w.max_speed_mps * f64::from(vi) / 3.0;
            let om = -1.0 + 2.0 * f64::from(oi) / 16.0;
            cands.push(Command {
                v_mps: v,
                omega_radps: om,
            });
        }
    }
    let mut scored: Vec<(Command, Rollout, [f64; 4])> = Vec::with_capacity(cands.len());
    for c in cands {
        let mut p = pose;
        let mut xy = Vec::with_capacity(HORIZON_STEPS + 1);
        xy.push([p.x_m, p.y_m]);
        let (mut trav, mut track) = (0.0, 0.0);
        let mut blocked = false;
        for _ in 0..HORIZON_STEPS {
            let t = field.traction_at(p.x_m, p.y_m);
            if t.mu < 0.05 {
                blocked = true;
            }
            trav += w.w_mu * (1.0 - t.mu) + w.w_nu * (1.0 - t.nu);
            p = nav::model::step(p, c, t, DT_S);
            xy.push([p.x_m, p.y_m]);
            track += w.q_pos * (p.x_m - target[0]).hypot(p.y_m - target[1]) / HORIZON_STEPS as f64;
        }
        let heading = (target[1] - pose.y_m).atan2(target[0] - pose.x_m);
        let terminal = w.qn_pos * (p.x_m - target[0]).hypot(p.y_m - target[1])
            + w.q_yaw * nav::model::wrap_angle(heading - pose.yaw_rad).abs();
        let effort = w.r_v * c.v_mps * c.v_mps + w.r_omega * c.omega_radps * c.omega_radps;
        let collision = if blocked { 1000.0 } else { 0.0 };
        let cost = trav / HORIZON_STEPS as f64 + track + terminal + effort + collision;
        if !cost.is_finite() {
            return Err("non-finite cost (NaN in the map or the weights)".into());
        }
        scored.push((
            c,
            Rollout {
                weight: 0.0,
                xy,
                cost,
            },
            [
                track + terminal,
                trav / HORIZON_STEPS as f64,
                effort,
                collision,
            ],
        ));
    }
    scored.sort_by(|a, b| a.1.cost.total_cmp(&b.1.cost));
    let min = scored.first().map_or(0.0, |s| s.1.cost);
    if min >= 1000.0 {
        return Ok(Plan {
            command: Command::STOP,
            best: vec![[pose.x_m, pose.y_m]],
            rollouts: scored.into_iter().map(|s| s.1).take(10).collect(),
            critics: Vec::new(),
            stop_reason: Some("every rollout hits an obstacle".into()),
        });
    }
    let lambda = w.lambda.max(1e-6);
    let mut total = 0.0;
    for s in &mut scored {
        s.1.weight = (-(s.1.cost - min) / lambda).exp();
        total += s.1.weight;
    }
    let (mut v, mut om) = (0.0, 0.0);
    for s in &mut scored {
        s.1.weight /= total;
        v += s.1.weight * s.0.v_mps;
        om += s.1.weight * s.0.omega_radps;
    }
    let command = Command {
        v_mps: v.clamp(0.0, w.max_speed_mps),
        omega_radps: om.clamp(-1.0, 1.0),
    };
    let mut p = pose;
    let mut best = vec![[p.x_m, p.y_m]];
    for _ in 0..HORIZON_STEPS {
        p = nav::model::step(p, command, field.traction_at(p.x_m, p.y_m), DT_S);
        best.push([p.x_m, p.y_m]);
    }
    let c = scored.first().map_or([0.0; 4], |s| s.2);
    Ok(Plan {
        command,
        best,
        critics: vec![
            ("goal", w.q_pos, c[0]),
            ("traversability", w.w_mu.max(w.w_nu), c[1]),
            ("effort", w.r_v.max(w.r_omega), c[2]),
            ("collision", 1.0, c[3]),
        ],
        rollouts: scored.into_iter().map(|s| s.1).take(10).collect(),
        stop_reason: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nav::map::{BevGrid, BevMap};

    fn check(target: [f64; 2], blocked_ahead: bool) -> Plan {
        let mut map = BevMap::filled(BevGrid::PAPER, 1.0, 1.0);
        if blocked_ahead {
            for iy in 0..100 {
                for ix in 22..40 {
                    map.set(ix, iy, 0.0, 0.0);
                }
            }
        }
        let placed = PlacedMap {
            map,
            world_from_ego: Pose2::new(0.0, 0.0, 0.0),
        };
        let plan = control(
            Pose2::new(0.0, 0.0, 0.0),
            target,
            &placed,
            &Weights::default(),
        );
        assert!(plan.is_ok());
        plan.unwrap()
    }

    #[test]
    fn turns_towards_the_target() {
        let p = check([5.0, 5.0], false);
        assert!(
            p.command.v_mps > 0.1 && p.command.omega_radps > 0.1,
            "{:?}",
            p.command
        );
        let p = check([5.0, -5.0], false);
        assert!(p.command.omega_radps < -0.1, "{:?}", p.command);
    }

    #[test]
    fn a_wall_ahead_stops_it() {
        let p = check([8.0, 0.0], true);
        assert!(
            p.stop_reason.is_some() || p.command.v_mps < 0.3,
            "{:?}",
            p.command
        );
    }
}
