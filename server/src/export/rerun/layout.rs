//! Where each channel goes in Rerun: the entity paths, the two timelines and the default
//! blueprint (the viewer's opening layout).

use rerun::blueprint::{
    Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView,
    TextLogView, TimePanel, TimeSeriesView, Vertical, components::PanelState,
};

/// The recording's time: the log time of each message (a duration from the sim clock's zero,
/// or a timestamp when the log times are since the Unix epoch, as an imported drive's are).
pub const TIMELINE_TIME: &str = "time";
/// The camera frame number: the count of colour frames seen so far (0 before the first).
pub const TIMELINE_FRAME: &str = "frame";

/// The world frame (ENU about the datum, z up).
pub const WORLD: &str = "world";
/// The robot's estimated pose, `world_from_body` (from `/tf`).
pub const BODY: &str = "world/body";
/// A box of the robot's size, static, in the body frame.
pub const BODY_SHAPE: &str = "world/body/shape";
/// The camera's mounting, `body_from_camera` (from `/raw/camera/extrinsic`), optical frame.
pub const CAMERA: &str = "world/body/camera";
/// The pinhole and the colour image (`/raw/camera/color`, else `/camera/color`).
pub const CAMERA_IMAGE: &str = "world/body/camera/image";
/// The depth image (`/raw/camera/depth`, 16-bit millimetres).
pub const CAMERA_DEPTH: &str = "world/body/camera/image/depth";
/// The depth lifted into 3-D in the camera frame, coloured by the image.
pub const CAMERA_POINTS: &str = "world/body/camera/points";
/// The BEV maps (`/bev/grid`) placed at the map's pose.
pub const BEV_MU: &str = "world/bev/mu";
pub const BEV_NU: &str = "world/bev/nu";
/// The world-frame memory (`/world/grid`), its least μ per 1 m block.
pub const MEMORY_MU: &str = "world/memory/mu";
/// MPPI's top rollouts, coloured by weight, and its chosen path (`/mppi/plan`).
pub const ROLLOUTS: &str = "world/mppi/rollouts";
pub const CHOSEN: &str = "world/mppi/chosen";
/// The route planner's route to the active waypoint (`/plan/route`): the reference.
pub const ROUTE: &str = "world/route";
/// The mission's waypoints (`/mission/state`).
pub const WAYPOINTS: &str = "world/waypoints";
/// The labeller's labels (`/labels/traction`) where they were taken.
pub const LABEL_POINTS: &str = "world/labels";
/// The sim's truth: the true position and the true μ/ν map (`/truth/state`, `/truth/bev`).
pub const TRUTH_POSITION: &str = "world/truth/position";
pub const TRUTH_BEV_MU: &str = "world/truth/bev/mu";
pub const TRUTH_BEV_NU: &str = "world/truth/bev/nu";
/// Stops, e-stops, mission changes, faults and parameter changes.
pub const EVENTS: &str = "events";

/// The scalar series: entity path, channel, and how the value is read from the JSON message.
pub struct ScalarSpec {
    pub path: &'static str,
    pub topic: &'static str,
    pub pick: fn(&serde_json::Value) -> Option<f64>,
}

impl std::fmt::Debug for ScalarSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ← {}", self.path, self.topic)
    }
}

fn num(v: &serde_json::Value) -> Option<f64> {
    v.as_f64().filter(|x| x.is_finite())
}

/// Every fixed scalar series (the critics' series are named after the critics they meet).
pub const SCALARS: &[ScalarSpec] = &[
    ScalarSpec {
        path: "rhe/mu",
        topic: "/rhe/estimate",
        pick: |v| num(&v["mu"]),
    },
    ScalarSpec {
        path: "rhe/nu",
        topic: "/rhe/estimate",
        pick: |v| num(&v["nu"]),
    },
    ScalarSpec {
        path: "rhe/dtheta_deg",
        topic: "/rhe/estimate",
        pick: |v| num(&v["dtheta_rad"]).map(f64::to_degrees),
    },
    ScalarSpec {
        path: "rhe/solve_ms",
        topic: "/rhe/estimate",
        pick: |v| num(&v["solve_ms"]),
    },
    ScalarSpec {
        path: "rhe/quality",
        topic: "/rhe/estimate",
        pick: |v| num(&v["quality"]),
    },
    ScalarSpec {
        path: "command/v_mps",
        topic: "/raw/command",
        pick: |v| num(&v["v_mps"]),
    },
    ScalarSpec {
        path: "command/omega_radps",
        topic: "/raw/command",
        pick: |v| num(&v["omega_radps"]),
    },
    ScalarSpec {
        path: "robot/speed_mps",
        topic: "/robot/state",
        pick: |v| num(&v["speed_mps"]),
    },
    ScalarSpec {
        path: "mppi/total_cost",
        topic: "/mppi/critics",
        pick: |v| num(&v["total"]),
    },
    ScalarSpec {
        path: "mppi/effective_samples",
        topic: "/mppi/plan",
        pick: |v| num(&v["effective_samples"]),
    },
    ScalarSpec {
        path: "mppi/solve_ms",
        topic: "/mppi/plan",
        pick: |v| num(&v["timing_ms"]),
    },
    ScalarSpec {
        path: "labels/mu",
        topic: "/labels/traction",
        pick: |v| {
            (v["ok"].as_bool() == Some(true))
                .then(|| num(&v["mu"]))
                .flatten()
        },
    },
    ScalarSpec {
        path: "labels/nu",
        topic: "/labels/traction",
        pick: |v| {
            (v["ok"].as_bool() == Some(true))
                .then(|| num(&v["nu"]))
                .flatten()
        },
    },
    ScalarSpec {
        path: "truth/mu",
        topic: "/truth/state",
        pick: |v| num(&v["mu"]),
    },
    ScalarSpec {
        path: "truth/nu",
        topic: "/truth/state",
        pick: |v| num(&v["nu"]),
    },
    ScalarSpec {
        path: "truth/dtheta_deg",
        topic: "/truth/state",
        pick: |v| num(&v["dtheta_rad"]).map(f64::to_degrees),
    },
    ScalarSpec {
        path: "truth/speed_mps",
        topic: "/truth/state",
        pick: |v| num(&v["speed_mps"]),
    },
];

/// The prefix of the critics' series: `mppi/critics/<name>`.
pub const CRITICS: &str = "mppi/critics";

/// The opening layout: the 3-D world around the robot (BEV μ, rollouts, point cloud) beside the camera,
/// its depth and the event log, and the time series stacked on the right; the time panel on
/// the recording's time, the blueprint and selection panels folded away.
pub fn blueprint() -> Blueprint {
    let world = Spatial3DView::new("world")
        .with_origin(WORLD)
        .with_contents([
            "+ /world/**",
            "- /world/bev/nu",
            "- /world/truth/bev/**",
            // The 200 m memory would hide the BEV and pull the view out, and the route and the
            // waypoints (up to a course's length away) would frame the robot as a speck; each
            // is one click away.
            "- /world/memory/**",
            "- /world/route",
            "- /world/waypoints",
            "- /world/body/camera/image/depth",
        ]);
    let camera = Spatial2DView::new("camera").with_origin(CAMERA_IMAGE);
    let depth = Spatial2DView::new("depth").with_origin(CAMERA_DEPTH);
    let events = TextLogView::new("events").with_origin(EVENTS);
    let rhe = TimeSeriesView::new("RHE: μ, ν, Δθ, quality").with_origin("rhe");
    let motion =
        TimeSeriesView::new("speed and command").with_contents(["+ /robot/**", "+ /command/**"]);
    let critics = TimeSeriesView::new("MPPI costs").with_origin("mppi");
    let truth =
        TimeSeriesView::new("labels and truth").with_contents(["+ /labels/**", "+ /truth/**"]);
    let middle = Vertical::new([camera.into(), depth.into(), events.into()]);
    let right = Vertical::new([rhe.into(), motion.into(), critics.into(), truth.into()]);
    Blueprint::new(
        Horizontal::new([world.into(), middle.into(), right.into()])
            .with_column_shares([0.5, 0.22, 0.28]),
    )
    .with_time_panel(TimePanel::new().with_timeline(TIMELINE_TIME))
    .with_blueprint_panel(BlueprintPanel::from_state(PanelState::Collapsed))
    .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
}
