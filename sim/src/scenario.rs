//! Scenarios as data: the TOML schema (datum, world extent, regions, buildings, hills,
//! procedural scatter, start pose, waypoints), its validation, and the built-in scenarios.

use crate::SimError;
use crate::surface::SurfaceClass;
use nav::geo::{Datum, LatLonAlt};
use nav::model::Pose2;
use serde::Deserialize;
use std::path::Path;

/// The built-in scenario names, in the order `wayfaster` lists them.
pub const BUILTIN_NAMES: [&str; 4] = ["belltower", "forest-loop", "open-field", "wet-meadow"];

/// A checked scenario: the world description plus the mission.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Where the scenario came from: a file path or `builtin:NAME`; errors name it.
    source: String,
    spec: ScenarioSpec,
    datum: Datum,
    waypoints: Vec<LatLonAlt>,
    start: Pose2,
}

impl Scenario {
    /// One of the scenarios compiled into the binary: belltower, forest-loop, open-field,
    /// wet-meadow.
    pub fn builtin(name: &str) -> Result<Self, SimError> {
        let text = match name {
            "belltower" => include_str!("../scenarios/belltower.toml"),
            "forest-loop" => include_str!("../scenarios/forest-loop.toml"),
            "open-field" => include_str!("../scenarios/open-field.toml"),
            "wet-meadow" => include_str!("../scenarios/wet-meadow.toml"),
            _ => {
                return Err(SimError::UnknownScenario {
                    name: name.to_owned(),
                    known: BUILTIN_NAMES.join(", "),
                });
            }
        };
        Self::from_toml_str(text, &format!("builtin:{name}"))
    }

    /// A built-in name, or else a path to a scenario file.
    pub fn by_name_or_path(name_or_path: &str) -> Result<Self, SimError> {
        if BUILTIN_NAMES.contains(&name_or_path) {
            Self::builtin(name_or_path)
        } else {
            Self::from_path(Path::new(name_or_path))
        }
    }

    /// Reads and checks a scenario file.
    pub fn from_path(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Io {
            file: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and checks scenario text; `source` names it in errors.
    pub fn from_toml_str(text: &str, source: &str) -> Result<Self, SimError> {
        let spec: ScenarioSpec = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
            SimError::Parse {
                file: source.to_owned(),
                line,
                column,
                message: e.message().to_owned(),
            }
        })?;
        let bad = |field: String, message: String| SimError::Field {
            file: source.to_owned(),
            field,
            message,
        };
        spec.validate().map_err(|(f, m)| bad(f, m))?;
        let datum = Datum::new(LatLonAlt {
            lat_deg: spec.datum.lat_deg,
            lon_deg: spec.datum.lon_deg,
            alt_m: spec.datum.alt_m,
        })
        .map_err(|e| bad("datum".into(), e.to_string()))?;
        let mut waypoints = Vec::with_capacity(spec.waypoints.len());
        for (i, w) in spec.waypoints.iter().enumerate() {
            let p = LatLonAlt::new(w.lat_deg, w.lon_deg, spec.datum.alt_m)
                .map_err(|e| bad(format!("waypoints[{i}]"), e.to_string()))?;
            let enu = datum
                .to_enu(p)
                .map_err(|e| bad(format!("waypoints[{i}]"), e.to_string()))?;
            if !spec.world.contains(enu.east_m, enu.north_m) {
                return Err(bad(
                    format!("waypoints[{i}]"),
                    format!(
                        "({:.6}, {:.6}) is at ENU ({:.1}, {:.1}) m, outside the world {}",
                        w.lat_deg,
                        w.lon_deg,
                        enu.east_m,
                        enu.north_m,
                        spec.world.describe()
                    ),
                ));
            }
            waypoints.push(p);
        }
        let start = Pose2::new(
            spec.start.x_m,
            spec.start.y_m,
            spec.start.yaw_deg.to_radians(),
        );
        Ok(Self {
            source: source.to_owned(),
            spec,
            datum,
            waypoints,
            start,
        })
    }

    /// The scenario's name (from the file).
    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Where it came from: a file path or `builtin:NAME`.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The GNSS datum: the origin of the world's ENU frame.
    pub fn datum(&self) -> Datum {
        self.datum
    }

    /// The mission: intermediate waypoints then the goal, geodetic.
    pub fn waypoints(&self) -> &[LatLonAlt] {
        &self.waypoints
    }

    /// The mission in the world's ENU frame, metres (east, north).
    pub fn waypoints_enu(&self) -> Vec<[f64; 2]> {
        self.waypoints
            .iter()
            .filter_map(|p| self.datum.to_enu(*p).ok())
            .map(|e| [e.east_m, e.north_m])
            .collect()
    }

    /// The robot's start pose in the world (ENU, yaw counter-clockwise from east).
    pub fn start_pose(&self) -> Pose2 {
        self.start
    }

    /// The seed of the procedural placement.
    pub fn seed(&self) -> u64 {
        self.spec.seed
    }

    /// The raw (checked) description.
    pub fn spec(&self) -> &ScenarioSpec {
        &self.spec
    }
}

fn line_col(text: &str, byte: usize) -> (usize, usize) {
    let before = &text[..byte.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// The scenario file's schema. Field names are the TOML keys.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    pub name: String,
    /// Seed of the procedural placement (scatter, grass clumps).
    pub seed: u64,
    pub datum: DatumSpec,
    pub world: WorldSpec,
    pub start: StartSpec,
    pub waypoints: Vec<WaypointSpec>,
    #[serde(default)]
    pub regions: Vec<RegionSpec>,
    #[serde(default)]
    pub hills: Vec<HillSpec>,
    #[serde(default)]
    pub buildings: Vec<BuildingSpec>,
    #[serde(default)]
    pub walls: Vec<WallSpec>,
    #[serde(default)]
    pub trees: Vec<TreeSpec>,
    #[serde(default)]
    pub scatter: Vec<ScatterSpec>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatumSpec {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default)]
    pub alt_m: f64,
}

/// The world's extent in ENU metres and the class of ground not covered by a region.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSpec {
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
    #[serde(default = "default_base")]
    pub base: SurfaceClass,
}

fn default_base() -> SurfaceClass {
    SurfaceClass::ShortGrass
}

impl WorldSpec {
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        x_m >= self.min_m[0] && x_m <= self.max_m[0] && y_m >= self.min_m[1] && y_m <= self.max_m[1]
    }

    fn describe(&self) -> String {
        format!(
            "[{}, {}] × [{}, {}] m",
            self.min_m[0], self.max_m[0], self.min_m[1], self.max_m[1]
        )
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartSpec {
    pub x_m: f64,
    pub y_m: f64,
    #[serde(default)]
    pub yaw_deg: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaypointSpec {
    pub lat_deg: f64,
    pub lon_deg: f64,
}

/// An area painted with one surface class; later regions paint over earlier ones.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionSpec {
    pub class: SurfaceClass,
    #[serde(flatten)]
    pub shape: ShapeSpec,
    /// Height of the blades, for tall grass (0.6–1.0 m).
    #[serde(default)]
    pub grass_height_m: Option<f64>,
}

/// A planar shape: exactly one of `rect`, `circle` or `polygon`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeSpec {
    #[serde(default)]
    pub rect: Option<RectSpec>,
    #[serde(default)]
    pub circle: Option<CircleSpec>,
    #[serde(default)]
    pub polygon: Option<Vec<[f64; 2]>>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RectSpec {
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircleSpec {
    pub centre_m: [f64; 2],
    pub radius_m: f64,
}

/// A gentle Gaussian hill: `h · exp(−r² / (2σ²))` with σ = `radius_m`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HillSpec {
    pub centre_m: [f64; 2],
    pub radius_m: f64,
    pub height_m: f64,
}

/// The steepest slope a hill may have (rise over run), so that slopes stay gentle.
pub const MAX_HILL_SLOPE: f64 = 0.25;

/// An axis-aligned building: four walls with doorways, optional inner walls, a concrete floor.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildingSpec {
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
    #[serde(default = "default_wall_height")]
    pub height_m: f64,
    #[serde(default = "default_wall_thickness")]
    pub wall_m: f64,
    #[serde(default)]
    pub doors: Vec<DoorSpec>,
    #[serde(default)]
    pub inner_walls: Vec<WallSpec>,
}

fn default_wall_height() -> f64 {
    4.0
}

fn default_wall_thickness() -> f64 {
    0.3
}

/// A doorway in a building's outer wall: the side, the door centre along that wall, its width.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoorSpec {
    pub side: Side,
    /// The door's centre: an x coordinate on the south/north wall, a y on the west/east wall.
    pub at_m: f64,
    pub width_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    South,
    North,
    West,
    East,
}

/// A straight wall segment of some thickness.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    pub from_m: [f64; 2],
    pub to_m: [f64; 2],
    #[serde(default = "default_wall_thickness")]
    pub thickness_m: f64,
    #[serde(default = "default_wall_height")]
    pub height_m: f64,
}

/// One hand-placed tree trunk.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TreeSpec {
    pub at_m: [f64; 2],
    pub radius_m: f64,
    #[serde(default = "default_tree_height")]
    pub height_m: f64,
}

fn default_tree_height() -> f64 {
    8.0
}

/// Seeded procedural placement: trees, or round patches of a surface class, in an area.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScatterSpec {
    pub kind: ScatterKind,
    pub count: u32,
    /// Where to place them; the whole world when absent.
    #[serde(default)]
    pub area: Option<RectSpec>,
    /// Trunk radius or patch radius range, metres.
    pub radius_m: [f64; 2],
    /// Trunk height range (trees) or blade height range (tall-grass patches), metres.
    #[serde(default)]
    pub height_m: Option<[f64; 2]>,
    /// The class of the patches (kind = "patch").
    #[serde(default)]
    pub class: Option<SurfaceClass>,
    /// Keep this far from the route (start → waypoints polyline) and the start.
    #[serde(default)]
    pub clear_of_route_m: f64,
    /// Minimum distance between the centres of two placed trees.
    #[serde(default)]
    pub min_spacing_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScatterKind {
    Tree,
    Patch,
}

type FieldError = (String, String);

fn finite_all(field: &str, values: &[f64]) -> Result<(), FieldError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err((field.to_owned(), format!("{v} is not finite"))),
        None => Ok(()),
    }
}

impl RectSpec {
    fn check(&self, field: &str, world: &WorldSpec) -> Result<(), FieldError> {
        finite_all(
            field,
            &[self.min_m[0], self.min_m[1], self.max_m[0], self.max_m[1]],
        )?;
        if self.min_m[0] >= self.max_m[0] || self.min_m[1] >= self.max_m[1] {
            return Err((
                field.to_owned(),
                format!(
                    "min_m {:?} must be below max_m {:?}",
                    self.min_m, self.max_m
                ),
            ));
        }
        for (name, p) in [("min_m", self.min_m), ("max_m", self.max_m)] {
            if !world.contains(p[0], p[1]) {
                return Err((
                    format!("{field}.{name}"),
                    format!(
                        "({}, {}) is outside the world {}",
                        p[0],
                        p[1],
                        world.describe()
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl ShapeSpec {
    fn check(&self, field: &str, world: &WorldSpec) -> Result<(), FieldError> {
        let n = usize::from(self.rect.is_some())
            + usize::from(self.circle.is_some())
            + usize::from(self.polygon.is_some());
        if n != 1 {
            return Err((
                field.to_owned(),
                format!("needs exactly one of rect, circle or polygon, has {n}"),
            ));
        }
        if let Some(r) = &self.rect {
            r.check(&format!("{field}.rect"), world)?;
        }
        if let Some(c) = &self.circle {
            let f = format!("{field}.circle");
            finite_all(&f, &[c.centre_m[0], c.centre_m[1], c.radius_m])?;
            if c.radius_m <= 0.0 {
                return Err((
                    format!("{f}.radius_m"),
                    format!("{} must be positive", c.radius_m),
                ));
            }
            let (x, y, r) = (c.centre_m[0], c.centre_m[1], c.radius_m);
            if !(world.contains(x - r, y - r) && world.contains(x + r, y + r)) {
                return Err((
                    f,
                    format!(
                        "circle at ({x}, {y}) radius {r} m reaches outside the world {}",
                        world.describe()
                    ),
                ));
            }
        }
        if let Some(poly) = &self.polygon {
            let f = format!("{field}.polygon");
            if poly.len() < 3 {
                return Err((f, format!("has {} points, needs at least 3", poly.len())));
            }
            for (i, p) in poly.iter().enumerate() {
                finite_all(&format!("{f}[{i}]"), p)?;
                if !world.contains(p[0], p[1]) {
                    return Err((
                        format!("{f}[{i}]"),
                        format!(
                            "({}, {}) is outside the world {}",
                            p[0],
                            p[1],
                            world.describe()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Whether a point is inside the shape.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        if let Some(r) = &self.rect {
            return x >= r.min_m[0] && x <= r.max_m[0] && y >= r.min_m[1] && y <= r.max_m[1];
        }
        if let Some(c) = &self.circle {
            let (dx, dy) = (x - c.centre_m[0], y - c.centre_m[1]);
            return dx * dx + dy * dy <= c.radius_m * c.radius_m;
        }
        if let Some(poly) = &self.polygon {
            // Even-odd rule.
            let mut inside = false;
            let mut j = poly.len() - 1;
            for i in 0..poly.len() {
                let (a, b) = (poly[i], poly[j]);
                if (a[1] > y) != (b[1] > y) && x < (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]) + a[0]
                {
                    inside = !inside;
                }
                j = i;
            }
            return inside;
        }
        false
    }

    /// The bounding box `(min, max)`.
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        if let Some(r) = &self.rect {
            return (r.min_m, r.max_m);
        }
        if let Some(c) = &self.circle {
            let r = c.radius_m;
            return (
                [c.centre_m[0] - r, c.centre_m[1] - r],
                [c.centre_m[0] + r, c.centre_m[1] + r],
            );
        }
        if let Some(poly) = &self.polygon {
            let mut lo = [f64::INFINITY; 2];
            let mut hi = [f64::NEG_INFINITY; 2];
            for p in poly {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            return (lo, hi);
        }
        ([0.0; 2], [0.0; 2])
    }
}

impl WallSpec {
    fn check(&self, field: &str, world: &WorldSpec) -> Result<(), FieldError> {
        finite_all(
            field,
            &[
                self.from_m[0],
                self.from_m[1],
                self.to_m[0],
                self.to_m[1],
                self.thickness_m,
                self.height_m,
            ],
        )?;
        for (name, p) in [("from_m", self.from_m), ("to_m", self.to_m)] {
            if !world.contains(p[0], p[1]) {
                return Err((
                    format!("{field}.{name}"),
                    format!(
                        "({}, {}) is outside the world {}",
                        p[0],
                        p[1],
                        world.describe()
                    ),
                ));
            }
        }
        if self.thickness_m <= 0.0 || self.height_m <= 0.0 {
            return Err((
                field.to_owned(),
                format!(
                    "thickness_m {} and height_m {} must be positive",
                    self.thickness_m, self.height_m
                ),
            ));
        }
        Ok(())
    }
}

fn check_range(field: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<(), FieldError> {
    finite_all(field, &r)?;
    if r[0] > r[1] || r[0] < lo || r[1] > hi {
        return Err((
            field.to_owned(),
            format!(
                "[{}, {}] must be an ordered range within [{lo}, {hi}]",
                r[0], r[1]
            ),
        ));
    }
    Ok(())
}

impl ScenarioSpec {
    /// Checks every field; the error names the field and says what is wrong, with the numbers.
    fn validate(&self) -> Result<(), FieldError> {
        let w = &self.world;
        finite_all("world", &[w.min_m[0], w.min_m[1], w.max_m[0], w.max_m[1]])?;
        if w.min_m[0] >= w.max_m[0] || w.min_m[1] >= w.max_m[1] {
            return Err((
                "world".into(),
                format!("min_m {:?} must be below max_m {:?}", w.min_m, w.max_m),
            ));
        }
        let area = (w.max_m[0] - w.min_m[0]) * (w.max_m[1] - w.min_m[1]);
        if area > 1.0e6 {
            return Err((
                "world".into(),
                format!("{area} m² is larger than the 1 km² the simulator supports"),
            ));
        }
        if !w.base.is_ground() {
            return Err((
                "world.base".into(),
                format!("{:?} is not a ground class", w.base),
            ));
        }
        finite_all(
            "start",
            &[self.start.x_m, self.start.y_m, self.start.yaw_deg],
        )?;
        if !w.contains(self.start.x_m, self.start.y_m) {
            return Err((
                "start".into(),
                format!(
                    "({}, {}) is outside the world {}",
                    self.start.x_m,
                    self.start.y_m,
                    w.describe()
                ),
            ));
        }
        if self.waypoints.is_empty() {
            return Err((
                "waypoints".into(),
                "the mission needs at least a goal".into(),
            ));
        }
        for (i, r) in self.regions.iter().enumerate() {
            let f = format!("regions[{i}]");
            r.shape.check(&f, w)?;
            if !r.class.is_ground() {
                return Err((
                    format!("{f}.class"),
                    format!(
                        "{:?} is not a ground class; use trees, walls or buildings",
                        r.class
                    ),
                ));
            }
            if let Some(h) = r.grass_height_m {
                check_range(&format!("{f}.grass_height_m"), [h, h], 0.1, 2.0)?;
            }
        }
        for (i, h) in self.hills.iter().enumerate() {
            let f = format!("hills[{i}]");
            finite_all(&f, &[h.centre_m[0], h.centre_m[1], h.radius_m, h.height_m])?;
            if h.radius_m <= 0.0 {
                return Err((
                    format!("{f}.radius_m"),
                    format!("{} must be positive", h.radius_m),
                ));
            }
            if !w.contains(h.centre_m[0], h.centre_m[1]) {
                return Err((
                    format!("{f}.centre_m"),
                    format!("{:?} is outside the world {}", h.centre_m, w.describe()),
                ));
            }
            // The steepest slope of a Gaussian is h/σ·e^(−1/2).
            let slope = h.height_m.abs() / h.radius_m * (-0.5f64).exp();
            if slope > MAX_HILL_SLOPE {
                return Err((
                    f,
                    format!(
                        "steepest slope {slope:.2} exceeds the gentle limit {MAX_HILL_SLOPE}; \
                         widen radius_m or lower height_m"
                    ),
                ));
            }
        }
        for (i, b) in self.buildings.iter().enumerate() {
            let f = format!("buildings[{i}]");
            RectSpec {
                min_m: b.min_m,
                max_m: b.max_m,
            }
            .check(&f, w)?;
            finite_all(&f, &[b.height_m, b.wall_m])?;
            if b.wall_m <= 0.0 || b.height_m <= 0.0 {
                return Err((f, "height_m and wall_m must be positive".into()));
            }
            for (j, d) in b.doors.iter().enumerate() {
                let fd = format!("{f}.doors[{j}]");
                finite_all(&fd, &[d.at_m, d.width_m])?;
                let (lo, hi) = match d.side {
                    Side::South | Side::North => (b.min_m[0], b.max_m[0]),
                    Side::West | Side::East => (b.min_m[1], b.max_m[1]),
                };
                if d.width_m <= 0.0
                    || d.at_m - d.width_m / 2.0 < lo
                    || d.at_m + d.width_m / 2.0 > hi
                {
                    return Err((
                        fd,
                        format!(
                            "door at {} m, {} m wide, does not fit the wall from {lo} to {hi} m",
                            d.at_m, d.width_m
                        ),
                    ));
                }
            }
            for (j, iw) in b.inner_walls.iter().enumerate() {
                iw.check(&format!("{f}.inner_walls[{j}]"), w)?;
            }
        }
        for (i, wall) in self.walls.iter().enumerate() {
            wall.check(&format!("walls[{i}]"), w)?;
        }
        for (i, t) in self.trees.iter().enumerate() {
            let f = format!("trees[{i}]");
            finite_all(&f, &[t.at_m[0], t.at_m[1], t.radius_m, t.height_m])?;
            if !w.contains(t.at_m[0], t.at_m[1]) {
                return Err((
                    format!("{f}.at_m"),
                    format!("{:?} is outside the world {}", t.at_m, w.describe()),
                ));
            }
            check_range(&format!("{f}.radius_m"), [t.radius_m; 2], 0.05, 3.0)?;
        }
        for (i, s) in self.scatter.iter().enumerate() {
            let f = format!("scatter[{i}]");
            if let Some(a) = &s.area {
                a.check(&format!("{f}.area"), w)?;
            }
            if s.count > 100_000 {
                return Err((format!("{f}.count"), format!("{} is above 100000", s.count)));
            }
            finite_all(&f, &[s.clear_of_route_m, s.min_spacing_m])?;
            match s.kind {
                ScatterKind::Tree => {
                    check_range(&format!("{f}.radius_m"), s.radius_m, 0.05, 3.0)?;
                    if let Some(h) = s.height_m {
                        check_range(&format!("{f}.height_m"), h, 0.5, 50.0)?;
                    }
                }
                ScatterKind::Patch => {
                    check_range(&format!("{f}.radius_m"), s.radius_m, 0.2, 100.0)?;
                    match s.class {
                        Some(c) if c.is_ground() => {}
                        Some(c) => {
                            return Err((
                                format!("{f}.class"),
                                format!("{c:?} is not a ground class"),
                            ));
                        }
                        None => {
                            return Err((
                                format!("{f}.class"),
                                "a patch scatter needs a class".into(),
                            ));
                        }
                    }
                    if let Some(h) = s.height_m {
                        check_range(&format!("{f}.height_m"), h, 0.1, 2.0)?;
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[path = "scenario_fuzz.rs"]
mod fuzz;
