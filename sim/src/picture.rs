//! Pictures for people: a top-down view of the world with the robot and the waypoints, a
//! colour map for depth, and side-by-side composition (the `sim snapshot` image).

use crate::surface::SurfaceClass;
use crate::world::World;
use nav::model::Pose2;

/// An RGB8 image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: u32, height: u32, fill: [u8; 3]) -> Self {
        let n = width as usize * height as usize;
        let mut rgb = Vec::with_capacity(n * 3);
        for _ in 0..n {
            rgb.extend_from_slice(&fill);
        }
        Self { width, height, rgb }
    }

    /// Sets a pixel; outside the image nothing happens.
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height) {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    pub fn get(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Nearest-neighbour upscaling by an integer factor.
    pub fn scaled(&self, k: u32) -> Self {
        let k = k.max(1);
        let mut out = Self::new(self.width * k, self.height * k, [0; 3]);
        for y in 0..out.height {
            for x in 0..out.width {
                out.put(i64::from(x), i64::from(y), self.get(x / k, y / k));
            }
        }
        out
    }

    pub fn disc(&mut self, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
        let r = r.max(0.5);
        let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
        let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    self.put(x, y, c);
                }
            }
        }
    }

    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], half_width: f64, c: [u8; 3]) {
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let n = (len * 2.0).ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            self.disc(
                a[0] + t * (b[0] - a[0]),
                a[1] + t * (b[1] - a[1]),
                half_width,
                c,
            );
        }
    }
}

fn to_u8(c: [f32; 3], k: f32) -> [u8; 3] {
    c.map(|v| (v * k * 255.0).clamp(0.0, 255.0) as u8)
}

/// A top-down view of the whole world, `height_px` tall: the classes, trunks, walls, the
/// route through the waypoints (ENU), the waypoints and the robot with its heading.
pub fn top_down(
    world: &World,
    robot: Pose2,
    waypoints_enu: &[[f64; 2]],
    height_px: u32,
) -> RgbImage {
    let (min_m, max_m) = world.bounds();
    let m_per_px = (max_m[1] - min_m[1]) / f64::from(height_px.max(1));
    let width_px = ((max_m[0] - min_m[0]) / m_per_px).round().max(1.0) as u32;
    let mut img = RgbImage::new(width_px, height_px, [0; 3]);
    let (_, _, _, heights) = world.height_grid();
    let (hmin, hmax) = heights
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &h| {
            (a.min(h), b.max(h))
        });
    let span = (hmax - hmin).max(1e-6);
    for py in 0..height_px {
        for px in 0..width_px {
            let x = min_m[0] + (f64::from(px) + 0.5) * m_per_px;
            let y = max_m[1] - (f64::from(py) + 0.5) * m_per_px;
            let class = world.surface_at(x, y).unwrap_or(SurfaceClass::Wall);
            // Shade by height so that hills show.
            let k = 0.85 + 0.3 * ((world.height_at(x, y) - hmin) / span) as f32;
            img.put(i64::from(px), i64::from(py), to_u8(class.base_rgb(), k));
        }
    }
    let to_px = |p: [f64; 2]| [(p[0] - min_m[0]) / m_per_px, (max_m[1] - p[1]) / m_per_px];
    for t in world.trees() {
        let [x, y] = to_px([t.x_m, t.y_m]);
        img.disc(x, y, (t.radius_m / m_per_px).max(1.2), [60, 40, 25]);
    }
    for w in world.walls() {
        img.line(
            to_px(w.a_m),
            to_px(w.b_m),
            (w.thickness_m / 2.0 / m_per_px).max(0.7),
            to_u8(SurfaceClass::Wall.base_rgb(), 0.8),
        );
    }
    let mut prev = to_px([robot.x_m, robot.y_m]);
    for &w in waypoints_enu {
        let p = to_px(w);
        img.line(prev, p, 0.5, [255, 255, 255]);
        prev = p;
    }
    for (i, &w) in waypoints_enu.iter().enumerate() {
        let [x, y] = to_px(w);
        let last = i + 1 == waypoints_enu.len();
        img.disc(x, y, 4.0, [20, 20, 20]);
        img.disc(x, y, 3.0, if last { [230, 40, 40] } else { [255, 220, 40] });
    }
    let [rx, ry] = to_px([robot.x_m, robot.y_m]);
    let (s, c) = robot.yaw_rad.sin_cos();
    img.line([rx, ry], [rx + 9.0 * c, ry - 9.0 * s], 0.8, [20, 60, 230]);
    img.disc(rx, ry, 4.5, [255, 255, 255]);
    img.disc(rx, ry, 3.5, [20, 60, 230]);
    img
}

/// A depth image as colour (square-root scale): near is yellow, far is dark blue, invalid (0) is black.
pub fn depth_to_rgb(width: u32, height: u32, depth_m: &[f32], max_m: f32) -> RgbImage {
    let mut img = RgbImage::new(width, height, [0; 3]);
    for (i, &d) in depth_m
        .iter()
        .enumerate()
        .take(width as usize * height as usize)
    {
        if d > 0.0 && d.is_finite() {
            // A square-root scale shows the near ground, where most pixels are.
            let t = (d / max_m).clamp(0.0, 1.0).sqrt();
            let c = [
                (1.0 - t) * 0.98 + t * 0.05,
                (1.0 - t) * 0.90 + t * 0.05,
                (1.0 - t) * 0.15 + t * 0.35,
            ];
            let x = (i % width as usize) as i64;
            let y = (i / width as usize) as i64;
            img.put(x, y, to_u8(c, 1.0));
        }
    }
    img
}

/// Images side by side, top-aligned, on a dark background with a few pixels between them.
pub fn side_by_side(images: &[RgbImage]) -> RgbImage {
    let gap = 4u32;
    let height = images.iter().map(|i| i.height).max().unwrap_or(1);
    let width =
        images.iter().map(|i| i.width).sum::<u32>() + gap * (images.len() as u32).saturating_sub(1);
    let mut out = RgbImage::new(width.max(1), height, [24, 24, 28]);
    let mut x0 = 0u32;
    for img in images {
        for y in 0..img.height {
            let src = (y * img.width * 3) as usize;
            let dst = ((y * out.width + x0) * 3) as usize;
            let n = (img.width * 3) as usize;
            out.rgb[dst..dst + n].copy_from_slice(&img.rgb[src..src + n]);
        }
        x0 += img.width + gap;
    }
    out
}
