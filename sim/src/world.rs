//! The generated world: a surface-class raster, a gentle height field, tree trunks, walls and
//! tall-grass clumps, built deterministically from a scenario and its seed.

use crate::SimError;
use crate::scenario::{ScatterKind, Scenario, Side};
use crate::surface::SurfaceClass;
use nav::model::{Traction, TractionField};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Cell size of the surface-class raster, metres.
pub const CLASS_CELL_M: f64 = 0.2;
/// Node spacing of the height grid, metres.
pub const HEIGHT_CELL_M: f64 = 1.0;
/// Default blade height of tall grass, metres.
pub const DEFAULT_GRASS_HEIGHT_M: f64 = 0.8;
/// Spacing of the tall-grass clump lattice, metres (each clump is jittered within its cell).
pub const GRASS_SPACING_M: f64 = 0.4;
/// The clearance kept between the start pose and any obstacle, metres.
pub const START_CLEARANCE_M: f64 = 0.35;

const BUCKET_M: f64 = 4.0;
/// The largest radius an obstacle query may use (robot footprint), metres.
pub const MAX_QUERY_RADIUS_M: f64 = 1.0;

/// A vertical tree trunk (a cylinder).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tree {
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
    pub height_m: f64,
}

/// A straight wall: a box around the segment `a → b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    pub a_m: [f64; 2],
    pub b_m: [f64; 2],
    pub thickness_m: f64,
    pub height_m: f64,
}

impl Wall {
    /// Distance from a point to the wall's surface (negative inside).
    pub fn distance_m(&self, x: f64, y: f64) -> f64 {
        segment_distance(self.a_m, self.b_m, [x, y]) - self.thickness_m / 2.0
    }
}

/// One clump of tall grass: a few crossed blade cards around a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrassClump {
    pub x_m: f64,
    pub y_m: f64,
    /// Ground height at the clump.
    pub z_m: f64,
    pub height_m: f64,
    pub yaw_rad: f64,
    /// Per-clump colour variation in [0, 1].
    pub shade: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Obstacle {
    Tree(usize),
    Wall(usize),
}

/// The world: everything the physics, the sensors and the renderer need to know.
#[derive(Debug, Clone)]
pub struct World {
    min_m: [f64; 2],
    max_m: [f64; 2],
    nx: usize,
    ny: usize,
    classes: Vec<u8>,
    hnx: usize,
    hny: usize,
    heights_m: Vec<f64>,
    trees: Vec<Tree>,
    walls: Vec<Wall>,
    grass: Vec<GrassClump>,
    bnx: usize,
    bny: usize,
    buckets: Vec<Vec<Obstacle>>,
}

fn segment_distance(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (qx, qy) = (a[0] + t * dx - p[0], a[1] + t * dy - p[1]);
    (qx * qx + qy * qy).sqrt()
}

fn polyline_distance(points: &[[f64; 2]], p: [f64; 2]) -> f64 {
    match points {
        [] => f64::INFINITY,
        [only] => ((only[0] - p[0]).powi(2) + (only[1] - p[1]).powi(2)).sqrt(),
        _ => points
            .windows(2)
            .map(|w| segment_distance(w[0], w[1], p))
            .fold(f64::INFINITY, f64::min),
    }
}

/// A seeded generator for one stream of the world's procedural placement.
fn stream(seed: u64, stream_id: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(seed ^ stream_id.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

impl World {
    /// Builds the world of a scenario. The same scenario (and seed) gives the same world, bit
    /// for bit. A start pose inside an obstacle is an error naming the file and `start`.
    pub fn generate(scenario: &Scenario) -> Result<Self, SimError> {
        let spec = scenario.spec();
        let min_m = spec.world.min_m;
        let max_m = spec.world.max_m;
        let nx = ((max_m[0] - min_m[0]) / CLASS_CELL_M).ceil() as usize;
        let ny = ((max_m[1] - min_m[1]) / CLASS_CELL_M).ceil() as usize;
        let mut classes = vec![spec.world.base.id(); nx * ny];
        let mut grass_h = vec![DEFAULT_GRASS_HEIGHT_M as f32; nx * ny];

        let centre = |ix: usize, iy: usize| {
            [
                min_m[0] + (ix as f64 + 0.5) * CLASS_CELL_M,
                min_m[1] + (iy as f64 + 0.5) * CLASS_CELL_M,
            ]
        };
        let cell_range = |lo: [f64; 2], hi: [f64; 2]| {
            let ix0 = ((lo[0] - min_m[0]) / CLASS_CELL_M).floor().max(0.0) as usize;
            let iy0 = ((lo[1] - min_m[1]) / CLASS_CELL_M).floor().max(0.0) as usize;
            let ix1 = (((hi[0] - min_m[0]) / CLASS_CELL_M).ceil().max(0.0) as usize).min(nx);
            let iy1 = (((hi[1] - min_m[1]) / CLASS_CELL_M).ceil().max(0.0) as usize).min(ny);
            (ix0, iy0, ix1, iy1)
        };

        // Regions, in file order.
        for r in &spec.regions {
            let (lo, hi) = r.shape.bounds();
            let (ix0, iy0, ix1, iy1) = cell_range(lo, hi);
            let h = r.grass_height_m.unwrap_or(DEFAULT_GRASS_HEIGHT_M) as f32;
            for iy in iy0..iy1 {
                for ix in ix0..ix1 {
                    let [x, y] = centre(ix, iy);
                    if r.shape.contains(x, y) {
                        classes[iy * nx + ix] = r.class.id();
                        grass_h[iy * nx + ix] = h;
                    }
                }
            }
        }

        let mut route = vec![[spec.start.x_m, spec.start.y_m]];
        route.extend(scenario.waypoints_enu());

        // Buildings: a concrete floor and four walls with doorway gaps.
        let mut walls = Vec::new();
        let mut wall_sources = Vec::new();
        for (bi, b) in spec.buildings.iter().enumerate() {
            let (ix0, iy0, ix1, iy1) = cell_range(b.min_m, b.max_m);
            for iy in iy0..iy1 {
                for ix in ix0..ix1 {
                    classes[iy * nx + ix] = SurfaceClass::Concrete.id();
                }
            }
            let [x0, y0] = b.min_m;
            let [x1, y1] = b.max_m;
            let sides = [
                (Side::South, [x0, y0]),
                (Side::East, [x1, y0]),
                (Side::North, [x0, y1]),
                (Side::West, [x0, y0]),
            ];
            for (side, a) in sides {
                // Positions along the wall (x for south/north, y for east/west).
                let horizontal = matches!(side, Side::South | Side::North);
                let (lo, hi) = if horizontal { (x0, x1) } else { (y0, y1) };
                let mut gaps: Vec<(f64, f64)> = b
                    .doors
                    .iter()
                    .filter(|d| d.side == side)
                    .map(|d| (d.at_m - d.width_m / 2.0, d.at_m + d.width_m / 2.0))
                    .collect();
                gaps.sort_by(|p, q| p.0.total_cmp(&q.0));
                let mut pieces = Vec::new();
                let mut cursor = lo;
                for (g0, g1) in gaps {
                    if g0 > cursor {
                        pieces.push((cursor, g0));
                    }
                    cursor = cursor.max(g1);
                }
                if hi > cursor {
                    pieces.push((cursor, hi));
                }
                let fixed = if horizontal { a[1] } else { a[0] };
                let half = b.wall_m / 2.0;
                for (mut p0, mut p1) in pieces {
                    // South and north walls reach over the corners so that the corners are closed.
                    if horizontal {
                        if p0 <= lo {
                            p0 -= half;
                        }
                        if p1 >= hi {
                            p1 += half;
                        }
                    }
                    let (a_m, b_m) = if horizontal {
                        ([p0, fixed], [p1, fixed])
                    } else {
                        ([fixed, p0], [fixed, p1])
                    };
                    walls.push(Wall {
                        a_m,
                        b_m,
                        thickness_m: b.wall_m,
                        height_m: b.height_m,
                    });
                    wall_sources.push(format!("buildings[{bi}] ({side:?} wall)"));
                }
            }
            for (wi, w) in b.inner_walls.iter().enumerate() {
                walls.push(Wall {
                    a_m: w.from_m,
                    b_m: w.to_m,
                    thickness_m: w.thickness_m,
                    height_m: w.height_m,
                });
                wall_sources.push(format!("buildings[{bi}].inner_walls[{wi}]"));
            }
        }
        for (wi, w) in spec.walls.iter().enumerate() {
            walls.push(Wall {
                a_m: w.from_m,
                b_m: w.to_m,
                thickness_m: w.thickness_m,
                height_m: w.height_m,
            });
            wall_sources.push(format!("walls[{wi}]"));
        }
        let building_rects: Vec<([f64; 2], [f64; 2])> =
            spec.buildings.iter().map(|b| (b.min_m, b.max_m)).collect();

        // Trees: hand-placed, then scattered.
        let mut trees: Vec<Tree> = spec
            .trees
            .iter()
            .map(|t| Tree {
                x_m: t.at_m[0],
                y_m: t.at_m[1],
                radius_m: t.radius_m,
                height_m: t.height_m,
            })
            .collect();
        let mut tree_sources: Vec<String> =
            (0..trees.len()).map(|i| format!("trees[{i}]")).collect();

        for (si, s) in spec.scatter.iter().enumerate() {
            let mut rng = stream(spec.seed, 1 + si as u64);
            let (lo, hi) = s.area.map_or((min_m, max_m), |a| (a.min_m, a.max_m));
            match s.kind {
                ScatterKind::Tree => {
                    let hr = s.height_m.unwrap_or([6.0, 12.0]);
                    let mut placed = 0u32;
                    let mut attempts = 0u32;
                    let first = trees.len();
                    while placed < s.count && attempts < s.count.saturating_mul(20) {
                        attempts += 1;
                        let x = rng.random_range(lo[0]..=hi[0]);
                        let y = rng.random_range(lo[1]..=hi[1]);
                        let r = rng.random_range(s.radius_m[0]..=s.radius_m[1]);
                        let h = rng.random_range(hr[0]..=hr[1]);
                        if polyline_distance(&route, [x, y]) < s.clear_of_route_m + r {
                            continue;
                        }
                        let in_building = building_rects.iter().any(|(a, b)| {
                            x > a[0] - 1.0 && x < b[0] + 1.0 && y > a[1] - 1.0 && y < b[1] + 1.0
                        });
                        if in_building || walls.iter().any(|w| w.distance_m(x, y) < r + 0.5) {
                            continue;
                        }
                        let spacing = s.min_spacing_m.max(0.0);
                        let crowded = trees[first..].iter().any(|t| {
                            (t.x_m - x).powi(2) + (t.y_m - y).powi(2)
                                < (spacing + t.radius_m + r).powi(2)
                        });
                        if crowded {
                            continue;
                        }
                        trees.push(Tree {
                            x_m: x,
                            y_m: y,
                            radius_m: r,
                            height_m: h,
                        });
                        tree_sources.push(format!("scatter[{si}]"));
                        placed += 1;
                    }
                }
                ScatterKind::Patch => {
                    let class = s.class.unwrap_or(SurfaceClass::ShortGrass);
                    let hr = s
                        .height_m
                        .unwrap_or([DEFAULT_GRASS_HEIGHT_M, DEFAULT_GRASS_HEIGHT_M]);
                    let mut placed = 0u32;
                    let mut attempts = 0u32;
                    while placed < s.count && attempts < s.count.saturating_mul(20) {
                        attempts += 1;
                        let cx = rng.random_range(lo[0]..=hi[0]);
                        let cy = rng.random_range(lo[1]..=hi[1]);
                        let r = rng.random_range(s.radius_m[0]..=s.radius_m[1]);
                        let h = rng.random_range(hr[0]..=hr[1]) as f32;
                        let p1: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                        let p2: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                        if polyline_distance(&route, [cx, cy]) < s.clear_of_route_m + r * 1.3 {
                            continue;
                        }
                        placed += 1;
                        let reach = r * 1.3;
                        let (ix0, iy0, ix1, iy1) =
                            cell_range([cx - reach, cy - reach], [cx + reach, cy + reach]);
                        for iy in iy0..iy1 {
                            for ix in ix0..ix1 {
                                let [x, y] = centre(ix, iy);
                                let (dx, dy) = (x - cx, y - cy);
                                let th = dy.atan2(dx);
                                let rr = r
                                    * (1.0
                                        + 0.2 * (3.0 * th + p1).sin()
                                        + 0.1 * (5.0 * th + p2).sin());
                                let inside_building = building_rects
                                    .iter()
                                    .any(|(a, b)| x >= a[0] && x <= b[0] && y >= a[1] && y <= b[1]);
                                if dx * dx + dy * dy <= rr * rr && !inside_building {
                                    classes[iy * nx + ix] = class.id();
                                    grass_h[iy * nx + ix] = h;
                                }
                            }
                        }
                    }
                }
            }
        }

        // The start must be clear of every obstacle.
        let [sx, sy] = [spec.start.x_m, spec.start.y_m];
        for (w, src) in walls.iter().zip(&wall_sources) {
            let d = w.distance_m(sx, sy);
            if d < START_CLEARANCE_M {
                return Err(SimError::Field {
                    file: scenario.source().to_owned(),
                    field: "start".into(),
                    message: format!(
                        "({sx}, {sy}) is {:.2} m from the wall of {src} (inside it when negative); \
                         it must be at least {START_CLEARANCE_M} m clear",
                        d
                    ),
                });
            }
        }
        for (t, src) in trees.iter().zip(&tree_sources) {
            let d = ((t.x_m - sx).powi(2) + (t.y_m - sy).powi(2)).sqrt() - t.radius_m;
            if d < START_CLEARANCE_M {
                return Err(SimError::Field {
                    file: scenario.source().to_owned(),
                    field: "start".into(),
                    message: format!(
                        "({sx}, {sy}) is {d:.2} m from the trunk of {src} at ({:.2}, {:.2}); \
                         it must be at least {START_CLEARANCE_M} m clear",
                        t.x_m, t.y_m
                    ),
                });
            }
        }

        // Obstacles into the class raster (cells whose centre is inside, plus the centre cell).
        for t in &trees {
            let (ix0, iy0, ix1, iy1) = cell_range(
                [t.x_m - t.radius_m, t.y_m - t.radius_m],
                [t.x_m + t.radius_m, t.y_m + t.radius_m],
            );
            for iy in iy0..iy1 {
                for ix in ix0..ix1 {
                    let [x, y] = centre(ix, iy);
                    if (x - t.x_m).powi(2) + (y - t.y_m).powi(2) <= t.radius_m * t.radius_m {
                        classes[iy * nx + ix] = SurfaceClass::Trunk.id();
                    }
                }
            }
            if let (Some(ix), Some(iy)) =
                (index_of(t.x_m, min_m[0], nx), index_of(t.y_m, min_m[1], ny))
            {
                classes[iy * nx + ix] = SurfaceClass::Trunk.id();
            }
        }
        for w in &walls {
            let half = w.thickness_m / 2.0;
            let lo = [w.a_m[0].min(w.b_m[0]) - half, w.a_m[1].min(w.b_m[1]) - half];
            let hi = [w.a_m[0].max(w.b_m[0]) + half, w.a_m[1].max(w.b_m[1]) + half];
            let (ix0, iy0, ix1, iy1) = cell_range(lo, hi);
            // Walls thinner than a cell still mark the cells their axis crosses.
            let grow = (CLASS_CELL_M / 2.0 - half).max(0.0);
            for iy in iy0..iy1 {
                for ix in ix0..ix1 {
                    let [x, y] = centre(ix, iy);
                    if w.distance_m(x, y) <= grow {
                        classes[iy * nx + ix] = SurfaceClass::Wall.id();
                    }
                }
            }
        }

        // Height field: the sum of the hills at each node.
        let hnx = ((max_m[0] - min_m[0]) / HEIGHT_CELL_M).ceil() as usize + 1;
        let hny = ((max_m[1] - min_m[1]) / HEIGHT_CELL_M).ceil() as usize + 1;
        let mut heights_m = vec![0.0; hnx * hny];
        for iy in 0..hny {
            for ix in 0..hnx {
                let x = min_m[0] + ix as f64 * HEIGHT_CELL_M;
                let y = min_m[1] + iy as f64 * HEIGHT_CELL_M;
                heights_m[iy * hnx + ix] = spec
                    .hills
                    .iter()
                    .map(|h| {
                        let r2 = (x - h.centre_m[0]).powi(2) + (y - h.centre_m[1]).powi(2);
                        h.height_m * (-r2 / (2.0 * h.radius_m * h.radius_m)).exp()
                    })
                    .sum();
            }
        }

        let mut world = Self {
            min_m,
            max_m,
            nx,
            ny,
            classes,
            hnx,
            hny,
            heights_m,
            trees,
            walls,
            grass: Vec::new(),
            bnx: 0,
            bny: 0,
            buckets: Vec::new(),
        };

        // Tall-grass clumps on a jittered lattice over the tall-grass cells.
        let mut rng = stream(spec.seed, 0);
        let gnx = ((max_m[0] - min_m[0]) / GRASS_SPACING_M).floor() as usize;
        let gny = ((max_m[1] - min_m[1]) / GRASS_SPACING_M).floor() as usize;
        let mut grass = Vec::new();
        for gy in 0..gny {
            for gx in 0..gnx {
                let cx = min_m[0] + (gx as f64 + 0.5) * GRASS_SPACING_M;
                let cy = min_m[1] + (gy as f64 + 0.5) * GRASS_SPACING_M;
                if world.surface_at(cx, cy) != Some(SurfaceClass::TallGrass) {
                    continue;
                }
                let jx: f64 = rng.random_range(-0.5..0.5);
                let jy: f64 = rng.random_range(-0.5..0.5);
                let yaw: f64 = rng.random_range(0.0..std::f64::consts::PI);
                let dh: f64 = rng.random_range(-0.12..0.12);
                let shade: f32 = rng.random_range(0.0..1.0);
                let x = cx + jx * GRASS_SPACING_M;
                let y = cy + jy * GRASS_SPACING_M;
                let base_h = index_of(x, min_m[0], nx)
                    .zip(index_of(y, min_m[1], ny))
                    .map_or(DEFAULT_GRASS_HEIGHT_M, |(ix, iy)| {
                        f64::from(grass_h[iy * nx + ix])
                    });
                grass.push(GrassClump {
                    x_m: x,
                    y_m: y,
                    z_m: world.height_at(x, y),
                    height_m: (base_h * (1.0 + dh)).max(0.1),
                    yaw_rad: yaw,
                    shade,
                });
            }
        }
        world.grass = grass;
        world.build_buckets();
        Ok(world)
    }

    fn build_buckets(&mut self) {
        self.bnx = ((self.max_m[0] - self.min_m[0]) / BUCKET_M).ceil() as usize + 1;
        self.bny = ((self.max_m[1] - self.min_m[1]) / BUCKET_M).ceil() as usize + 1;
        let mut buckets = vec![Vec::new(); self.bnx * self.bny];
        let mut insert = |lo: [f64; 2], hi: [f64; 2], o: Obstacle| {
            let m = MAX_QUERY_RADIUS_M;
            let bx0 = self.bucket_index(lo[0] - m, self.min_m[0], self.bnx);
            let by0 = self.bucket_index(lo[1] - m, self.min_m[1], self.bny);
            let bx1 = self.bucket_index(hi[0] + m, self.min_m[0], self.bnx);
            let by1 = self.bucket_index(hi[1] + m, self.min_m[1], self.bny);
            for by in by0..=by1 {
                for bx in bx0..=bx1 {
                    buckets[by * self.bnx + bx].push(o);
                }
            }
        };
        for (i, t) in self.trees.iter().enumerate() {
            insert(
                [t.x_m - t.radius_m, t.y_m - t.radius_m],
                [t.x_m + t.radius_m, t.y_m + t.radius_m],
                Obstacle::Tree(i),
            );
        }
        for (i, w) in self.walls.iter().enumerate() {
            let h = w.thickness_m / 2.0;
            insert(
                [w.a_m[0].min(w.b_m[0]) - h, w.a_m[1].min(w.b_m[1]) - h],
                [w.a_m[0].max(w.b_m[0]) + h, w.a_m[1].max(w.b_m[1]) + h],
                Obstacle::Wall(i),
            );
        }
        self.buckets = buckets;
    }

    fn bucket_index(&self, v: f64, min: f64, n: usize) -> usize {
        (((v - min) / BUCKET_M).floor().max(0.0) as usize).min(n - 1)
    }

    /// The world's extent in ENU metres: `(min, max)`.
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        (self.min_m, self.max_m)
    }

    /// Whether a point is inside the world's extent.
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        x_m >= self.min_m[0] && x_m <= self.max_m[0] && y_m >= self.min_m[1] && y_m <= self.max_m[1]
    }

    /// The class at a point (trunks and walls included), or `None` outside the world.
    pub fn surface_at(&self, x_m: f64, y_m: f64) -> Option<SurfaceClass> {
        let ix = index_of(x_m, self.min_m[0], self.nx)?;
        let iy = index_of(y_m, self.min_m[1], self.ny)?;
        SurfaceClass::from_id(self.classes[iy * self.nx + ix])
    }

    /// The ground height at a point (bilinear between the height nodes); 0 outside.
    pub fn height_at(&self, x_m: f64, y_m: f64) -> f64 {
        let u = ((x_m - self.min_m[0]) / HEIGHT_CELL_M).clamp(0.0, (self.hnx - 1) as f64);
        let v = ((y_m - self.min_m[1]) / HEIGHT_CELL_M).clamp(0.0, (self.hny - 1) as f64);
        let (ix, iy) = (
            (u as usize).min(self.hnx - 2),
            (v as usize).min(self.hny - 2),
        );
        let (fx, fy) = (u - ix as f64, v - iy as f64);
        let h = |i: usize, j: usize| self.heights_m[j * self.hnx + i];
        let a = h(ix, iy) * (1.0 - fx) + h(ix + 1, iy) * fx;
        let b = h(ix, iy + 1) * (1.0 - fx) + h(ix + 1, iy + 1) * fx;
        a * (1.0 - fy) + b * fy
    }

    /// The ground's gradient (∂h/∂x, ∂h/∂y) at a point, by central differences.
    pub fn slope_at(&self, x_m: f64, y_m: f64) -> [f64; 2] {
        let d = 0.25;
        [
            (self.height_at(x_m + d, y_m) - self.height_at(x_m - d, y_m)) / (2.0 * d),
            (self.height_at(x_m, y_m + d) - self.height_at(x_m, y_m - d)) / (2.0 * d),
        ]
    }

    /// Distance from a point to the nearest trunk, wall or world edge (negative inside one),
    /// capped at [`MAX_QUERY_RADIUS_M`]: what lies farther is not looked at.
    pub fn clearance_m(&self, x_m: f64, y_m: f64) -> f64 {
        if !(x_m.is_finite() && y_m.is_finite()) {
            return f64::NEG_INFINITY;
        }
        let edge = (x_m - self.min_m[0])
            .min(self.max_m[0] - x_m)
            .min(y_m - self.min_m[1])
            .min(self.max_m[1] - y_m);
        let bx = self.bucket_index(x_m, self.min_m[0], self.bnx);
        let by = self.bucket_index(y_m, self.min_m[1], self.bny);
        self.buckets[by * self.bnx + bx]
            .iter()
            .map(|o| match *o {
                Obstacle::Tree(i) => {
                    let t = &self.trees[i];
                    (t.x_m - x_m).hypot(t.y_m - y_m) - t.radius_m
                }
                Obstacle::Wall(i) => self.walls[i].distance_m(x_m, y_m),
            })
            .fold(edge.min(MAX_QUERY_RADIUS_M), f64::min)
    }

    /// Whether a disc of radius `radius_m` (at most [`MAX_QUERY_RADIUS_M`]) touches a trunk,
    /// a wall or the world's edge.
    pub fn disc_hits_obstacle(&self, x_m: f64, y_m: f64, radius_m: f64) -> bool {
        let r = radius_m.min(MAX_QUERY_RADIUS_M);
        if x_m - r < self.min_m[0]
            || x_m + r > self.max_m[0]
            || y_m - r < self.min_m[1]
            || y_m + r > self.max_m[1]
            || !(x_m.is_finite() && y_m.is_finite())
        {
            return true;
        }
        let bx = self.bucket_index(x_m, self.min_m[0], self.bnx);
        let by = self.bucket_index(y_m, self.min_m[1], self.bny);
        self.buckets[by * self.bnx + bx].iter().any(|o| match *o {
            Obstacle::Tree(i) => {
                let t = &self.trees[i];
                (t.x_m - x_m).powi(2) + (t.y_m - y_m).powi(2) < (t.radius_m + r).powi(2)
            }
            Obstacle::Wall(i) => self.walls[i].distance_m(x_m, y_m) < r,
        })
    }

    /// The class raster: `(nx, ny, cell_m, ids)`, row-major with x fastest, cell centres at
    /// `min + (i + ½)·cell_m`.
    pub fn class_raster(&self) -> (usize, usize, f64, &[u8]) {
        (self.nx, self.ny, CLASS_CELL_M, &self.classes)
    }

    /// The height nodes: `(nx, ny, spacing_m, heights)`, node `(i, j)` at `min + (i, j)·spacing`.
    pub fn height_grid(&self) -> (usize, usize, f64, &[f64]) {
        (self.hnx, self.hny, HEIGHT_CELL_M, &self.heights_m)
    }

    pub fn trees(&self) -> &[Tree] {
        &self.trees
    }

    pub fn walls(&self) -> &[Wall] {
        &self.walls
    }

    pub fn grass(&self) -> &[GrassClump] {
        &self.grass
    }

    /// A 64-bit FNV-1a digest of everything generated, over the exact bits of every number.
    pub fn digest(&self) -> u64 {
        let mut h = Fnv::default();
        for v in self.min_m.iter().chain(&self.max_m) {
            h.f64(*v);
        }
        h.bytes(&self.classes);
        self.heights_m.iter().for_each(|v| h.f64(*v));
        for t in &self.trees {
            [t.x_m, t.y_m, t.radius_m, t.height_m]
                .iter()
                .for_each(|v| h.f64(*v));
        }
        for w in &self.walls {
            [
                w.a_m[0],
                w.a_m[1],
                w.b_m[0],
                w.b_m[1],
                w.thickness_m,
                w.height_m,
            ]
            .iter()
            .for_each(|v| h.f64(*v));
        }
        for g in &self.grass {
            [
                g.x_m,
                g.y_m,
                g.z_m,
                g.height_m,
                g.yaw_rad,
                f64::from(g.shade),
            ]
            .iter()
            .for_each(|v| h.f64(*v));
        }
        h.0
    }
}

impl TractionField for World {
    /// The true (wheeled) traction of the ground at a point; 0 on obstacles and outside.
    fn traction_at(&self, x_m: f64, y_m: f64) -> Traction {
        self.surface_at(x_m, y_m)
            .map_or(Traction::NONE, SurfaceClass::traction)
    }
}

fn index_of(v: f64, min: f64, n: usize) -> Option<usize> {
    let u = (v - min) / CLASS_CELL_M;
    (u >= 0.0 && u < n as f64).then_some(u as usize)
}

/// FNV-1a, 64 bit: a small stable digest for determinism checks.
#[derive(Debug)]
pub(crate) struct Fnv(pub u64);

impl Default for Fnv {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    pub fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= u64::from(x);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }

    pub fn f64(&mut self, v: f64) {
        self.bytes(&v.to_bits().to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::BUILTIN_NAMES;

    /// Parses scenario text and generates its world, or returns the error's message.
    fn check(text: &str) -> Result<World, String> {
        let s = Scenario::from_toml_str(text, "bad.toml").map_err(|e| e.to_string())?;
        World::generate(&s).map_err(|e| e.to_string())
    }

    const HEAD: &str = "name = \"t\"\nseed = 1\n[datum]\nlat_deg = 40.0\nlon_deg = -88.0\n\
        [world]\nmin_m = [-20.0, -20.0]\nmax_m = [20.0, 20.0]\n\
        [start]\nx_m = 0.0\ny_m = 0.0\n[[waypoints]]\nlat_deg = 40.0001\nlon_deg = -88.0\n";

    #[test]
    fn builtins_are_big_deterministic_and_have_their_classes() {
        for name in BUILTIN_NAMES {
            let s = Scenario::builtin(name).unwrap();
            let (lo, hi) = World::generate(&s).unwrap().bounds();
            assert!(hi[0] - lo[0] >= 200.0 && hi[1] - lo[1] >= 200.0, "{name}");
            let a = World::generate(&s).unwrap().digest();
            assert_eq!(a, World::generate(&s).unwrap().digest(), "{name}");
        }
        let s = Scenario::builtin("belltower").unwrap();
        let w = World::generate(&s).unwrap();
        assert_eq!(s.waypoints().len(), 4);
        assert_eq!(w.surface_at(20.0, 0.0), Some(SurfaceClass::TallGrass));
        assert_eq!(w.surface_at(110.0, 18.0), Some(SurfaceClass::Mud));
        assert_eq!(w.surface_at(58.0, 0.0), Some(SurfaceClass::Wall));
        assert_eq!(w.surface_at(112.0, 55.0), Some(SurfaceClass::Concrete));
        assert!(
            !w.disc_hits_obstacle(112.0, 48.0, 0.3),
            "the doorway is open"
        );
        assert!(!w.grass().is_empty());
        let forest = World::generate(&Scenario::builtin("forest-loop").unwrap()).unwrap();
        assert!(forest.trees().len() > 500);
        // A different seed gives a different world.
        let text = include_str!("../scenarios/open-field.toml").replace("seed = 1", "seed = 2");
        let other = Scenario::from_toml_str(&text, "x").unwrap();
        let base = Scenario::builtin("open-field").unwrap();
        assert_ne!(
            World::generate(&other).unwrap().digest(),
            World::generate(&base).unwrap().digest()
        );
    }

    #[test]
    fn bad_input_names_the_file_and_field() {
        let e = check("name = \"t\"\nseed = [oops").err().unwrap();
        assert!(e.contains("bad.toml") && e.contains("line 2"), "{e}");
        let e = check(&format!(
            "{HEAD}[[regions]]\nclass = \"mud\"\nrect = {{ min_m = [0.0, 0.0], max_m = [30.0, 5.0] }}\n"
        ))
        .err()
        .unwrap();
        assert!(
            e.contains("bad.toml")
                && e.contains("regions[0].rect.max_m")
                && e.contains("outside the world"),
            "{e}"
        );
        let e = check(&format!(
            "{HEAD}[[walls]]\nfrom_m = [-5.0, 0.0]\nto_m = [5.0, 0.0]\n"
        ))
        .err()
        .unwrap();
        assert!(
            e.contains("bad.toml") && e.contains("start") && e.contains("walls[0]"),
            "{e}"
        );
        let e = check(&format!("{HEAD}[[regions]]\nclass = \"mud\"\n"))
            .err()
            .unwrap();
        assert!(e.contains("regions[0]") && e.contains("exactly one"), "{e}");
        let e = check(&format!(
            "{HEAD}[[hills]]\ncentre_m = [0.0, 0.0]\nradius_m = 2.0\nheight_m = 5.0\n"
        ))
        .err()
        .unwrap();
        assert!(e.contains("hills[0]") && e.contains("gentle"), "{e}");
        let e = check(&HEAD.replace("lat_deg = 40.0001", "lat_deg = 41.0"))
            .err()
            .unwrap();
        assert!(
            e.contains("waypoints[0]") && e.contains("outside the world"),
            "{e}"
        );
        let e = check(&format!("{HEAD}colour = 3\n")).err().unwrap();
        assert!(e.contains("bad.toml") && e.contains("colour"), "{e}");
        assert!(Scenario::builtin("nowhere").is_err());
        assert!(
            Scenario::from_path(std::path::Path::new("/nonexistent/x.toml"))
                .err()
                .unwrap()
                .to_string()
                .contains("/nonexistent/x.toml")
        );
    }
}
