//! MPPI's plan out: `/mppi/plan` (the console's light JSON), `/mppi/critics` (each critic's
//! cost) and `/mppi/rollouts` (a `foxglove.SceneUpdate` of the top rollouts and the chosen
//! path).

use nav::control::{ControlOutput, FootprintOutcome};
use protocol::messages;

use super::command_msg;
use crate::pipeline::Pipeline;
use crate::schemas::{self, fg};

/// Rollouts streamed per plan (the best by weight).
const TOP_ROLLOUTS: usize = 20;

/// `v` rounded to a multiple of `1 / per_m`: the light plan's coordinates carry no more digits
/// than the console draws (a shortest-form float of 17 digits is most of a plan's bytes
/// otherwise). Dividing by the count (not multiplying by the step) gives the double nearest to
/// the decimal, which prints short.
fn rounded(v: f64, per_m: f64) -> f64 {
    (v * per_m).round() / per_m
}

/// The chosen path's resolution in the light plan: 1000 steps per metre (1 mm).
const BEST_PER_M: f64 = 1000.0;
/// The rollouts' resolution in the light plan: 100 steps per metre (1 cm, a tenth of a BEV cell).
const ROLLOUT_PER_M: f64 = 100.0;

/// A path with each coordinate rounded to `1 / per_m` metres.
fn rounded_path(path: &[[f64; 2]], per_m: f64) -> Vec<[f64; 2]> {
    path.iter()
        .map(|[x, y]| [rounded(*x, per_m), rounded(*y, per_m)])
        .collect()
}

impl Pipeline {
    /// Publishes one controller output; `stop` is why the command is zero, if it is.
    pub(in crate::pipeline) fn publish_plan(
        &mut self,
        now: u64,
        p: &ControlOutput,
        stop: Option<String>,
    ) {
        let best: Vec<[f64; 2]> = p.best_path_world.iter().map(|q| [q.x_m, q.y_m]).collect();
        let plan = messages::Plan {
            t_ns: now,
            command: command_msg(self.applied_command()),
            best: rounded_path(&best, BEST_PER_M),
            timing_ms: self.control_ms,
            stop_reason: stop,
            effective_samples: p.effective_samples,
            temperature: p.temperature,
            clearance_k_used: p.clearance_k_used,
            footprint_radius_m: self.mppi.config().footprint_radius_m,
            footprint: match p.footprint {
                FootprintOutcome::Clear => "clear",
                FootprintOutcome::CheapestClear => "cheapest_clear",
                FootprintOutcome::TurnOnly => "turn_only",
            }
            .to_owned(),
            rollouts: p
                .rollouts_world
                .iter()
                .take(TOP_ROLLOUTS)
                .map(|r| messages::Rollout {
                    w: r.weight,
                    xy: rounded_path(&r.path_world, ROLLOUT_PER_M),
                })
                .collect(),
        };
        self.emit(self.ch.mppi_plan, now, schemas::encode_json(&plan));
        let critics = messages::CriticCosts {
            t_ns: now,
            total: p.total_cost,
            critics: p
                .critics
                .iter()
                .map(|c| messages::CriticCost {
                    name: c.name.clone(),
                    enabled: c.enabled,
                    weight: c.weight,
                    cost: c.cost,
                })
                .collect(),
        };
        self.emit(self.ch.mppi_critics, now, schemas::encode_json(&critics));
        let scene = rollouts_scene(now, p, &best);
        self.emit(self.ch.mppi_rollouts, now, schemas::encode_proto(&scene));
    }
}

fn rollouts_scene(t_ns: u64, p: &ControlOutput, best: &[[f64; 2]]) -> fg::SceneUpdate {
    let line = |xy: &[[f64; 2]], rgba: [f64; 4], thickness: f64| fg::LinePrimitive {
        r#type: fg::line_primitive::Type::LineStrip as i32,
        pose: Some(schemas::pose(0.0, 0.0, 0.0)),
        thickness,
        scale_invariant: false,
        points: xy
            .iter()
            .map(|q| fg::Point3 {
                x: q[0],
                y: q[1],
                z: 0.05,
            })
            .collect(),
        color: Some(fg::Color {
            r: rgba[0],
            g: rgba[1],
            b: rgba[2],
            a: rgba[3],
        }),
        colors: Vec::new(),
        indices: Vec::new(),
    };
    let top = &p.rollouts_world[..p.rollouts_world.len().min(TOP_ROLLOUTS)];
    let wmax = top.iter().map(|r| r.weight).fold(1e-12_f64, f64::max);
    let mut lines: Vec<fg::LinePrimitive> = top
        .iter()
        .map(|r| {
            let s = r.weight / wmax;
            line(&r.path_world, [1.0 - s, s, 0.2, 0.3 + 0.5 * s], 0.02)
        })
        .collect();
    lines.push(line(best, [0.1, 0.4, 1.0, 1.0], 0.06));
    fg::SceneUpdate {
        deletions: Vec::new(),
        entities: vec![fg::SceneEntity {
            timestamp: Some(schemas::stamp(t_ns)),
            frame_id: "world".into(),
            id: "mppi".into(),
            lifetime: None,
            frame_locked: false,
            lines,
            ..Default::default()
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_light_plan_rounds_coordinates_and_prints_them_short() {
        let path = [
            [12.345_678_901_234_567, -3.456_789_012_345_678],
            [0.004_9, -0.005_1],
        ];
        let best = rounded_path(&path, BEST_PER_M);
        let rollout = rounded_path(&path, ROLLOUT_PER_M);
        for (got, want) in [
            (&best, &[[12.346, -3.457], [0.005, -0.005]]),
            (&rollout, &[[12.35, -3.46], [0.0, -0.01]]),
        ] {
            for (g, w) in got.iter().zip(want.iter()) {
                assert!(
                    (g[0] - w[0]).abs() < 1e-12 && (g[1] - w[1]).abs() < 1e-12,
                    "{g:?} against {w:?}"
                );
            }
        }
        // The JSON carries the short form, which is where the bytes go.
        assert_eq!(serde_json::to_string(&best[0]).unwrap(), "[12.346,-3.457]");
        assert_eq!(serde_json::to_string(&rollout[0]).unwrap(), "[12.35,-3.46]");
    }
}
