//! The world-frame traversability memory: every BEV map (learned, geometric or oracle) fused
//! into a rolling world grid that keeps μ, ν and a confidence per cell, so that what has left
//! the camera's view stays in the map the controller and the route planner use.
//!
//! The rules:
//! - **Fusing.** A map comes with a per-cell weight in [0, 1]: how far the camera saw that cell
//!   ([`ground_visibility`]; 1 everywhere for the sim's truth). Each seen BEV cell updates the
//!   world cell holding its centre: a never-seen cell takes the observation as it is; a seen one
//!   moves toward it by `w · blend` (new observations replace old ones at that rate, so a tree
//!   that was cut down fades out in a few maps and a moved obstacle does not linger). The
//!   confidence grows by `w · confidence_gain`, up to 1.
//! - **Unseen cells** read as `unseen_mu`, `unseen_nu`: optimistic (traversable) or cautious
//!   (slow), a parameter ([`Unseen`]).
//! - **The driven path.** The RHE's estimates along the path (the ground the robot actually
//!   crossed) correct the cells under the robot, at the rate `label_blend`.
//! - **Scrolling.** The grid is centred on the robot; when the robot is more than
//!   `recentre_after_m` from the centre, the grid moves by whole cells (what stays inside is
//!   kept, the rest forgotten) and [`WorldMemory::take_changes`] reports the whole grid.
//!
//! The controller's map is [`WorldMemory::compose_local`]: the fresh map where the camera sees,
//! the memory elsewhere. The grid convention is the crate's one: cell centres at
//! `min + (i + ½)·cell`, row-major with x fastest.

use crate::distance::DistanceField;
use crate::map::{BevGrid, BevMap, GridSpec, MapError, NU_MAX};
use crate::model::Pose2;
use crate::perceive::camera::{Intrinsics, Rigid3, project};

mod patch;

pub use patch::{MemoryCells, MemoryPatch};

/// How cells the robot has never seen are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Unseen {
    /// Traversable (μ = ν = 1): the planner goes through the unknown and finds out.
    Optimistic,
    /// Slow ground (μ = ν = 0.4): the planner prefers ground it has seen.
    Cautious,
}

impl Unseen {
    /// The (μ, ν) an unseen cell reads as.
    pub fn traction(self) -> (f32, f32) {
        match self {
            Self::Optimistic => (1.0, 1.0),
            Self::Cautious => (0.4, 0.4),
        }
    }
}

/// The memory's settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MemoryConfig {
    /// Side of the square grid.
    pub size_m: f64,
    pub cell_m: f64,
    /// The grid recentres on the robot when it is farther than this from the centre.
    pub recentre_after_m: f64,
    /// How far one fully seen observation moves a seen cell toward it, in (0, 1].
    pub blend: f32,
    /// How much confidence one fully seen observation adds, in (0, 1].
    pub confidence_gain: f32,
    /// How far the RHE's estimate moves the cell under the robot, in [0, 1].
    pub label_blend: f32,
    pub unseen: Unseen,
}

impl MemoryConfig {
    /// 200 m × 200 m at 0.2 m (1000 × 1000 cells), recentred after 50 m, optimistic.
    pub const DEFAULT: Self = Self {
        size_m: 200.0,
        cell_m: 0.2,
        recentre_after_m: 50.0,
        blend: 0.5,
        confidence_gain: 0.25,
        label_blend: 0.3,
        unseen: Unseen::Optimistic,
    };
}

impl Default for MemoryConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Why a memory or an input to it was refused (nothing changes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MemoryError {
    #[error(
        "a memory patch for grid position {patch_generation} does not fit this memory (grid \
         position {generation}, or another size)"
    )]
    PatchMismatch {
        patch_generation: u64,
        generation: u64,
    },
    #[error("memory config {name} = {value} is invalid: must be {rule}")]
    BadConfig {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
    #[error("memory grid: {0}")]
    Grid(#[from] MapError),
    #[error("the map's placement (world_from_ego) or the robot's pose is not finite")]
    NonFinitePose,
    #[error("visibility has {got} cells, the map has {want}")]
    WrongVisibility { got: usize, want: usize },
}

/// A rectangle of cells `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellRect {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl CellRect {
    fn union(self, o: Self) -> Self {
        Self {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
}

/// The rolling world grid; see the module comment.
#[derive(Debug, Clone)]
pub struct WorldMemory {
    cfg: MemoryConfig,
    x: GridSpec,
    y: GridSpec,
    mu: Vec<f32>,
    nu: Vec<f32>,
    confidence: Vec<f32>,
    /// The cells changed since the last [`WorldMemory::take_changes`].
    changed: Option<CellRect>,
    /// Bumped whenever the grid moves.
    generation: u64,
    /// One fusion's observations: (world cell, μ, ν, weight).
    scratch: Vec<(u32, f32, f32, f32)>,
}

impl WorldMemory {
    /// An empty memory centred on `centre_world`.
    pub fn new(cfg: MemoryConfig, centre_world: [f64; 2]) -> Result<Self, MemoryError> {
        let bad = |name, value: f64, rule| Err(MemoryError::BadConfig { name, value, rule });
        if !(cfg.cell_m.is_finite() && cfg.cell_m > 0.0) {
            return bad("cell_m", cfg.cell_m, "finite and > 0");
        }
        let n = (cfg.size_m / cfg.cell_m).round();
        if !(cfg.size_m.is_finite() && (2.0..=8192.0).contains(&n)) {
            return bad("size_m", cfg.size_m, "2 to 8192 cells of cell_m");
        }
        if !(cfg.recentre_after_m.is_finite() && cfg.recentre_after_m >= 0.0) {
            return bad("recentre_after_m", cfg.recentre_after_m, "finite and >= 0");
        }
        for (name, v, lo_open) in [
            ("blend", cfg.blend, true),
            ("confidence_gain", cfg.confidence_gain, true),
            ("label_blend", cfg.label_blend, false),
        ] {
            let ok = v <= 1.0 && if lo_open { v > 0.0 } else { v >= 0.0 };
            if !ok {
                return bad(name, f64::from(v), "in (0, 1] ([0, 1] for label_blend)");
            }
        }
        if !(centre_world[0].is_finite() && centre_world[1].is_finite()) {
            return Err(MemoryError::NonFinitePose);
        }
        let (x, y) = axes(&cfg, centre_world)?;
        let cells = x.len() * y.len();
        Ok(Self {
            cfg,
            x,
            y,
            mu: resident_zeros(cells),
            nu: resident_zeros(cells),
            confidence: resident_zeros(cells),
            changed: None,
            generation: 0,
            scratch: Vec::new(),
        })
    }

    pub fn config(&self) -> &MemoryConfig {
        &self.cfg
    }

    pub fn x(&self) -> &GridSpec {
        &self.x
    }

    pub fn y(&self) -> &GridSpec {
        &self.y
    }

    pub fn nx(&self) -> usize {
        self.x.len()
    }

    pub fn ny(&self) -> usize {
        self.y.len()
    }

    /// Changes how unseen cells read (the planner's costs of every unseen cell change with it:
    /// [`WorldMemory::take_changes`] reports the whole grid).
    pub fn set_unseen(&mut self, unseen: Unseen) {
        if self.cfg.unseen != unseen {
            self.cfg.unseen = unseen;
            self.changed = Some(self.whole());
        }
    }

    /// How many times the grid has moved.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The cell holding a world point, `None` outside the grid.
    pub fn cell_of(&self, world: [f64; 2]) -> Option<(usize, usize)> {
        Some((self.x.index_of(world[0])?, self.y.index_of(world[1])?))
    }

    /// The (μ, ν, confidence) of cell `(ix, iy)`, unseen cells read through [`Unseen`].
    pub fn cell(&self, ix: usize, iy: usize) -> (f32, f32, f32) {
        let i = iy * self.nx() + ix;
        let c = self.confidence[i];
        if c > 0.0 {
            (self.mu[i], self.nu[i], c)
        } else {
            let (mu, nu) = self.cfg.unseen.traction();
            (mu, nu, 0.0)
        }
    }

    /// The (μ, ν, confidence) at a world point (its cell), `None` outside the grid.
    pub fn at(&self, world: [f64; 2]) -> Option<(f32, f32, f32)> {
        let (ix, iy) = self.cell_of(world)?;
        Some(self.cell(ix, iy))
    }

    /// Moves the grid so it is centred on the robot again, when the robot is farther than
    /// `recentre_after_m` from the centre. Returns whether it moved.
    pub fn follow(&mut self, robot_world: [f64; 2]) -> Result<bool, MemoryError> {
        if !(robot_world[0].is_finite() && robot_world[1].is_finite()) {
            return Err(MemoryError::NonFinitePose);
        }
        let centre = [
            0.5 * (self.x.min_m + self.x.max_m),
            0.5 * (self.y.min_m + self.y.max_m),
        ];
        let far = (robot_world[0] - centre[0]).hypot(robot_world[1] - centre[1]);
        if far <= self.cfg.recentre_after_m {
            return Ok(false);
        }
        let (x, y) = axes(&self.cfg, robot_world)?;
        let cell = self.cfg.cell_m;
        let shift_x = ((x.min_m - self.x.min_m) / cell).round() as i64;
        let shift_y = ((y.min_m - self.y.min_m) / cell).round() as i64;
        let (nx, ny) = (self.nx(), self.ny());
        // In place: a grid that moves every few tens of metres must not allocate megabytes each
        // time (freed on one thread and allocated on another, they grow the process in steps).
        for cells in [&mut self.mu, &mut self.nu, &mut self.confidence] {
            shift_cells(cells, nx, ny, shift_x, shift_y);
        }
        (self.x, self.y) = (x, y);
        self.generation += 1;
        self.changed = Some(self.whole());
        Ok(true)
    }

    /// Fuses one BEV map placed at `world_from_ego`; `visibility` (one weight in [0, 1] per map
    /// cell) says how far each cell was seen, `None` for all of it. Returns how many world
    /// cells changed.
    pub fn fuse(
        &mut self,
        map: &BevMap,
        world_from_ego: Pose2,
        visibility: Option<&[f32]>,
    ) -> Result<usize, MemoryError> {
        if !world_from_ego.is_finite() {
            return Err(MemoryError::NonFinitePose);
        }
        let g = *map.grid();
        if let Some(v) = visibility
            && v.len() != g.cells()
        {
            return Err(MemoryError::WrongVisibility {
                got: v.len(),
                want: g.cells(),
            });
        }
        let nx = self.nx();
        let (blend, gain) = (self.cfg.blend, self.cfg.confidence_gain);
        let (mu, nu) = (map.mu(), map.nu());
        // Several map cells may fall in one world cell: each world cell takes the least μ and ν
        // among them (so a thin trunk is not averaged away) and the largest weight, once.
        let mut obs = std::mem::take(&mut self.scratch);
        obs.clear();
        for iy in 0..g.ny() {
            for ix in 0..g.nx() {
                let i = iy * g.nx() + ix;
                let w = visibility.map_or(1.0, |v| v[i]);
                // NaN and non-positive weights are unseen.
                if w.is_nan() || w <= 0.0 {
                    continue;
                }
                let p = world_from_ego.transform_point(g.centre_m(ix, iy));
                if let Some((wx, wy)) = self.cell_of(p) {
                    obs.push(((wy * nx + wx) as u32, mu[i], nu[i], w.min(1.0)));
                }
            }
        }
        obs.sort_unstable_by_key(|o| o.0);
        let mut touched: Option<CellRect> = None;
        let mut count = 0;
        let mut k = 0;
        while k < obs.len() {
            let (j, mut m, mut n, mut w) = obs[k];
            k += 1;
            while k < obs.len() && obs[k].0 == j {
                (m, n, w) = (m.min(obs[k].1), n.min(obs[k].2), w.max(obs[k].3));
                k += 1;
            }
            let j = j as usize;
            if self.confidence[j] > 0.0 {
                let a = w * blend;
                self.mu[j] += a * (m - self.mu[j]);
                self.nu[j] += a * (n - self.nu[j]);
            } else {
                (self.mu[j], self.nu[j]) = (m, n);
            }
            self.confidence[j] = (self.confidence[j] + w * gain).min(1.0);
            count += 1;
            let (wx, wy) = (j % nx, j / nx);
            {
                let r = CellRect {
                    x0: wx,
                    y0: wy,
                    x1: wx + 1,
                    y1: wy + 1,
                };
                touched = Some(touched.map_or(r, |t| t.union(r)));
            }
        }
        self.scratch = obs;
        if let Some(t) = touched {
            self.changed = Some(self.changed.map_or(t, |c| c.union(t)));
        }
        Ok(count)
    }

    /// Corrects the cells within `radius_m` of `world` toward the traction the robot measured
    /// there (the RHE's μ, ν), at the rate `label_blend`. Non-finite values are ignored.
    pub fn correct_driven(&mut self, world: [f64; 2], mu: f64, nu: f64, radius_m: f64) {
        let rate = self.cfg.label_blend;
        if rate <= 0.0 || !(mu.is_finite() && nu.is_finite() && radius_m.is_finite()) {
            return;
        }
        let (mu, nu) = (
            mu.clamp(0.0, 1.0) as f32,
            nu.clamp(0.0, f64::from(NU_MAX)) as f32,
        );
        let cell = self.cfg.cell_m;
        let reach = (radius_m / cell).ceil() as i64;
        let Some((cx, cy)) = self.cell_of(world) else {
            return;
        };
        let nx = self.nx();
        let mut rect: Option<CellRect> = None;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let (ix, iy) = (cx as i64 + dx, cy as i64 + dy);
                if ix < 0 || iy < 0 || ix >= nx as i64 || iy >= self.ny() as i64 {
                    continue;
                }
                let (ix, iy) = (ix as usize, iy as usize);
                let c = [self.x.centre_m(ix), self.y.centre_m(iy)];
                if (c[0] - world[0]).hypot(c[1] - world[1]) > radius_m {
                    continue;
                }
                let j = iy * nx + ix;
                if self.confidence[j] > 0.0 {
                    self.mu[j] += rate * (mu - self.mu[j]);
                    self.nu[j] += rate * (nu - self.nu[j]);
                } else {
                    (self.mu[j], self.nu[j]) = (mu, nu);
                }
                self.confidence[j] = self.confidence[j].max(rate);
                let r = CellRect {
                    x0: ix,
                    y0: iy,
                    x1: ix + 1,
                    y1: iy + 1,
                };
                rect = Some(rect.map_or(r, |t| t.union(r)));
            }
        }
        if let Some(t) = rect {
            self.changed = Some(self.changed.map_or(t, |c| c.union(t)));
        }
    }

    /// Forgets (marks unseen) the cells within `radius_m` of `world` whose μ is below
    /// `below_mu`: the robot stands there, so an obstacle remembered there is wrong.
    pub fn forget_obstacles_near(&mut self, world: [f64; 2], radius_m: f64, below_mu: f32) {
        let Some((cx, cy)) = self.cell_of(world) else {
            return;
        };
        if !radius_m.is_finite() {
            return;
        }
        let reach = (radius_m / self.cfg.cell_m).ceil() as i64;
        let (nx, ny) = (self.nx() as i64, self.ny() as i64);
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let (ix, iy) = (cx as i64 + dx, cy as i64 + dy);
                if ix < 0 || iy < 0 || ix >= nx || iy >= ny {
                    continue;
                }
                let (ix, iy) = (ix as usize, iy as usize);
                let c = [self.x.centre_m(ix), self.y.centre_m(iy)];
                let j = iy * self.nx() + ix;
                let near = (c[0] - world[0]).hypot(c[1] - world[1]) <= radius_m;
                if near && self.confidence[j] > 0.0 && self.mu[j] < below_mu {
                    self.confidence[j] = 0.0;
                    let r = CellRect {
                        x0: ix,
                        y0: iy,
                        x1: ix + 1,
                        y1: iy + 1,
                    };
                    self.changed = Some(self.changed.map_or(r, |t| t.union(r)));
                }
            }
        }
    }

    /// The cells changed since the last call (the whole grid after it moved), `None` when none.
    pub fn take_changes(&mut self) -> Option<CellRect> {
        self.changed.take()
    }

    /// The whole grid as a rectangle.
    pub fn whole(&self) -> CellRect {
        CellRect {
            x0: 0,
            y0: 0,
            x1: self.nx(),
            y1: self.ny(),
        }
    }

    /// The controller's map on `grid` placed at `world_from_ego`: where `fresh` (a map on the
    /// same grid and placement, with its visibility) saw a cell, its value; elsewhere the
    /// memory's, unseen cells read through [`Unseen`], and off the memory's grid the unseen
    /// value too.
    pub fn compose_local(
        &self,
        grid: &BevGrid,
        world_from_ego: Pose2,
        fresh: Option<(&BevMap, Option<&[f32]>)>,
        out: &mut BevMap,
    ) -> Result<(), MemoryError> {
        if !world_from_ego.is_finite() {
            return Err(MemoryError::NonFinitePose);
        }
        if let Some((f, Some(v))) = fresh
            && v.len() != f.grid().cells()
        {
            return Err(MemoryError::WrongVisibility {
                got: v.len(),
                want: f.grid().cells(),
            });
        }
        let fresh = fresh.filter(|(f, _)| f.grid() == grid);
        if out.grid() != grid {
            *out = BevMap::filled(*grid, 0.0, 0.0);
        }
        let unseen = self.cfg.unseen.traction();
        for iy in 0..grid.ny() {
            for ix in 0..grid.nx() {
                let i = iy * grid.nx() + ix;
                if let Some((f, v)) = fresh {
                    let seen = v.is_none_or(|v| v[i] >= 0.5);
                    if seen {
                        let (m, n) = f.cell(ix, iy);
                        out.set(ix, iy, m, n);
                        continue;
                    }
                }
                let p = world_from_ego.transform_point(grid.centre_m(ix, iy));
                let (m, n) = match self.at(p) {
                    Some((m, n, _)) => (m, n),
                    None => unseen,
                };
                out.set(ix, iy, m, n);
            }
        }
        Ok(())
    }

    /// The μ channel decimated by `factor` for display: each block's least μ among its seen
    /// cells (so thin obstacles stay) and its largest confidence, both as bytes 0–255 (a
    /// confidence of 0 marks a block never seen). Returns (columns, rows, μ, confidence).
    pub fn decimated(&self, factor: usize) -> (usize, usize, Vec<u8>, Vec<u8>) {
        let f = factor.max(1);
        let (nx, ny) = (self.nx(), self.ny());
        let (cx, cy) = (nx.div_ceil(f), ny.div_ceil(f));
        let mut mu = vec![0u8; cx * cy];
        let mut conf = vec![0u8; cx * cy];
        for by in 0..cy {
            for bx in 0..cx {
                let (mut m_min, mut c_max) = (f32::INFINITY, 0.0f32);
                for iy in by * f..((by + 1) * f).min(ny) {
                    for ix in bx * f..((bx + 1) * f).min(nx) {
                        let i = iy * nx + ix;
                        if self.confidence[i] > 0.0 {
                            m_min = m_min.min(self.mu[i]);
                            c_max = c_max.max(self.confidence[i]);
                        }
                    }
                }
                let b = by * cx + bx;
                if c_max > 0.0 {
                    mu[b] = (m_min.clamp(0.0, 1.0) * 255.0).round() as u8;
                    conf[b] = (c_max * 255.0).round() as u8;
                }
            }
        }
        (cx, cy, mu, conf)
    }

    /// The raw channels and confidence (row-major, x fastest), for the planner's costs.
    pub fn channels(&self) -> (&[f32], &[f32], &[f32]) {
        (&self.mu, &self.nu, &self.confidence)
    }
}

/// How the memory's cells become the route planner's costs (seconds per metre).
///
/// A cell's cost is the time to cross a metre of it: `1 / (cruise · μ)` (so mud is slow, not
/// forbidden), times `1 + nu_weight · (1 − ν)` (turning is slower where ν is low), times a
/// clearance factor that rises from 1 at `clearance_reach_m` beyond the floor to
/// `1 + clearance_penalty` at the floor. A cell is blocked when it is an obstacle
/// (μ < `obstacle_below_mu`) or its centre is closer to one than the floor: the footprint's
/// radius, the contact margin and half a cell diagonal (a point reads its nearest cell).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RouteCosts {
    pub cruise_mps: f64,
    pub obstacle_below_mu: f32,
    pub footprint_radius_m: f64,
    pub contact_margin_m: f64,
    pub clearance_reach_m: f64,
    pub clearance_penalty: f64,
    /// The lowest μ the time is computed with (slower ground is as slow as this).
    pub min_mu: f32,
    pub nu_weight: f64,
    /// The robot's ν relative to the maps' (the quadruped turns 2.5 times as well).
    pub nu_scale: f64,
}

impl RouteCosts {
    /// The wheeled robot at 0.7 m/s, with the controller's footprint (0.3 m) and obstacles.
    pub const DEFAULT: Self = Self {
        cruise_mps: 0.7,
        obstacle_below_mu: 0.15,
        footprint_radius_m: 0.3,
        contact_margin_m: 0.1,
        clearance_reach_m: 1.0,
        clearance_penalty: 1.0,
        min_mu: 0.05,
        nu_weight: 0.25,
        nu_scale: 1.0,
    };

    /// The least cost any cell can have: full traction, far from obstacles.
    pub fn floor_s_per_m(&self) -> f32 {
        (1.0 / self.cruise_mps.max(1e-3)) as f32
    }

    fn blocked_within_m(&self, cell_m: f64) -> f64 {
        self.footprint_radius_m + self.contact_margin_m + 0.5 * cell_m * std::f64::consts::SQRT_2
    }

    /// The cost of a cell of traction (μ, ν) whose centre is `d_m` from the nearest obstacle.
    pub fn cost_s_per_m(&self, mu: f32, nu: f32, d_m: f32, cell_m: f64) -> f32 {
        let floor = self.blocked_within_m(cell_m);
        if mu < self.obstacle_below_mu || f64::from(d_m) < floor {
            return f32::INFINITY;
        }
        let time = 1.0 / (self.cruise_mps.max(1e-3) * f64::from(mu.max(self.min_mu)));
        let nu_rel = (f64::from(nu) * self.nu_scale).clamp(0.0, 1.0);
        let turning = 1.0 + self.nu_weight * (1.0 - nu_rel);
        let near = if self.clearance_reach_m > 0.0 {
            (1.0 - (f64::from(d_m) - floor) / self.clearance_reach_m).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (time * turning * (1.0 + self.clearance_penalty * near)) as f32
    }
}

impl Default for RouteCosts {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// The scratch of [`WorldMemory::route_costs`], kept between calls.
#[derive(Debug, Clone, Default)]
pub struct RouteCostScratch {
    field: DistanceField,
    dist_m: Vec<f32>,
}

impl RouteCostScratch {
    /// Scratch already grown, in resident memory, for costing `memory`'s whole grid (which
    /// happens each time the grid moves): that first costing then neither allocates nor faults
    /// in some 12 MB inside one replan.
    pub fn for_grid(memory: &WorldMemory) -> Self {
        let cells = memory.nx() * memory.ny();
        let mut s = Self {
            field: DistanceField::with_room_for(cells),
            dist_m: Vec::new(),
        };
        s.dist_m.resize(cells, f32::INFINITY);
        s.dist_m.clear();
        s
    }
}

impl WorldMemory {
    /// The planner's cost of every cell whose cost the change `rect` can affect (the rectangle
    /// grown by the reach of the clearance rules), handed to `set(ix, iy, cost_s_per_m)`.
    /// Returns the rectangle that was set.
    pub fn route_costs(
        &self,
        rect: CellRect,
        costs: &RouteCosts,
        scratch: &mut RouteCostScratch,
        mut set: impl FnMut(usize, usize, f32),
    ) -> CellRect {
        let cell = self.cfg.cell_m;
        let reach_m = costs.blocked_within_m(cell) + costs.clearance_reach_m.max(0.0);
        let reach = (reach_m / cell).ceil() as usize + 1;
        let (nx, ny) = (self.nx(), self.ny());
        let grow = |r: CellRect, by: usize| CellRect {
            x0: r.x0.saturating_sub(by),
            y0: r.y0.saturating_sub(by),
            x1: (r.x1 + by).min(nx),
            y1: (r.y1 + by).min(ny),
        };
        let update = grow(rect, reach);
        let window = grow(update, reach);
        let (wx, wy) = (window.x1 - window.x0, window.y1 - window.y0);
        let obstacle = |i: usize| {
            let (ix, iy) = (window.x0 + i % wx, window.y0 + i / wx);
            self.cell(ix, iy).0 < costs.obstacle_below_mu
        };
        scratch
            .field
            .compute(wx, wy, cell, cell, obstacle, &mut scratch.dist_m);
        for iy in update.y0..update.y1 {
            for ix in update.x0..update.x1 {
                let (mu, nu, _) = self.cell(ix, iy);
                let d = scratch.dist_m[(iy - window.y0) * wx + (ix - window.x0)];
                set(ix, iy, costs.cost_s_per_m(mu, nu, d, cell));
            }
        }
        update
    }
}

/// The grid axes of a memory centred on `centre` (snapped to whole cells).
/// `n` zeros in memory that is resident now. A calloc'd grid's pages are faulted in one by one
/// the first time the grid moves (thousands of faults inside one step), and the process's memory
/// then grows by the grid's size long after it was made; one write per page avoids both.
fn resident_zeros(n: usize) -> Vec<f32> {
    let mut v = vec![0.0; n];
    for page in v.chunks_mut(1024) {
        page[0] = std::hint::black_box(0.0);
    }
    v
}

/// Moves a row-major `nx` × `ny` grid by whole cells: cell (ix, iy) takes what was at
/// (ix + `shift_x`, iy + `shift_y`), and a cell whose source lies outside the grid is cleared
/// (never seen). One move of the flat array, then the strips that moved in are cleared.
fn shift_cells(cells: &mut [f32], nx: usize, ny: usize, shift_x: i64, shift_y: i64) {
    let n = cells.len().min(nx * ny);
    let cells = &mut cells[..n];
    let offset = shift_y.saturating_mul(nx as i64).saturating_add(shift_x);
    let k = usize::try_from(offset.unsigned_abs()).unwrap_or(usize::MAX);
    if k >= n || shift_x.unsigned_abs() >= nx as u64 || shift_y.unsigned_abs() >= ny as u64 {
        cells.fill(0.0);
        return;
    }
    if offset > 0 {
        cells.copy_within(k.., 0);
    } else {
        cells.copy_within(..n - k, k);
    }
    // The rows and columns whose source was outside took what the flat move left there.
    let (sx, sy) = (shift_x as isize, shift_y as isize);
    let (nxi, nyi) = (nx as isize, ny as isize);
    for (iy, row) in cells.chunks_exact_mut(nx).enumerate() {
        let source_row = iy as isize + sy;
        if !(0..nyi).contains(&source_row) {
            row.fill(0.0);
        } else if sx > 0 {
            row[(nxi - sx) as usize..].fill(0.0);
        } else if sx < 0 {
            row[..(-sx) as usize].fill(0.0);
        }
    }
}

fn axes(cfg: &MemoryConfig, centre: [f64; 2]) -> Result<(GridSpec, GridSpec), MapError> {
    let n = (cfg.size_m / cfg.cell_m).round();
    let extent = n * cfg.cell_m;
    let snap = |c: f64| (c / cfg.cell_m).round() * cfg.cell_m - 0.5 * extent;
    let (x0, y0) = (snap(centre[0]), snap(centre[1]));
    Ok((
        GridSpec::new(x0, x0 + extent, cfg.cell_m)?,
        GridSpec::new(y0, y0 + extent, cfg.cell_m)?,
    ))
}

/// How far the camera sees each cell of `grid` on the ground (ego frame z = 0): 1 where the
/// cell's centre projects into the `width × height` image in front of the camera and within
/// `max_range_m`, else 0. `ego_from_camera` places the optical frame in the ego frame.
pub fn ground_visibility(
    grid: &BevGrid,
    intrinsics: &Intrinsics,
    width: usize,
    height: usize,
    ego_from_camera: &Rigid3,
    max_range_m: f64,
) -> Vec<f32> {
    let camera_from_ego = ego_from_camera.inverse();
    let mut out = vec![0.0; grid.cells()];
    for iy in 0..grid.ny() {
        for ix in 0..grid.nx() {
            let [x, y] = grid.centre_m(ix, iy);
            let p = camera_from_ego * nalgebra::Point3::new(x, y, 0.0);
            let Some((u, v, z)) = project(intrinsics, &p) else {
                continue;
            };
            let inside =
                u >= -0.5 && v >= -0.5 && u < width as f64 - 0.5 && v < height as f64 - 0.5;
            if inside && z <= max_range_m {
                out[iy * grid.nx() + ix] = 1.0;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests;
