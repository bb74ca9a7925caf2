//! `wayfaster plan`: one MPPI plan on a map read from a PNG, drawn as a picture with the top-K
//! rollouts coloured by weight and the chosen path.
//!
//! The PNG is a top-down view in the ego frame with forward up: row 0 is the far front
//! (x = x_max), the bottom row is behind the robot (x = `--x-min-m`), column 0 is the left edge
//! (y = +width·cell/2). One pixel is one cell of `--cell-m` metres; the robot sits at ego (0, 0)
//! facing up. Pixel values map to traction linearly (0 → 0, 255 → 1): a grey image gives
//! μ = ν = grey; a colour image gives μ = ν = luma (Rec. 601), or with `--channels rg`, μ = red
//! and ν = green. Alpha is ignored; 16-bit and palette images are reduced to 8 bits first.

use anyhow::{Context, bail};
use nav::control::{ControlInput, ControlOutput, Mppi, MppiConfig, MppiParams};
use nav::map::{BevGrid, BevMap, GridSpec, PlacedMap};
use nav::model::{Command, Pose2};
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

/// How pixel channels become μ and ν.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Channels {
    /// μ = ν = grey (or luma of a colour image).
    Luma,
    /// μ = red, ν = green (a grey image gives μ = ν = grey).
    Rg,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map, a PNG (see the module docs for the mapping).
    #[arg(long)]
    map_png: PathBuf,
    /// The goal in the ego frame, metres: X,Y (x forward, y left).
    #[arg(long, value_parser = parse_xy, allow_hyphen_values = true)]
    goal: [f64; 2],
    /// Where to write the picture.
    #[arg(long)]
    out: PathBuf,
    /// Metres per pixel of the input.
    #[arg(long, default_value_t = 0.1)]
    cell_m: f64,
    /// The ego x of the image's bottom edge (the robot is at x = 0).
    #[arg(long, default_value_t = -2.0, allow_hyphen_values = true)]
    x_min_m: f64,
    /// How pixel channels map to μ and ν.
    #[arg(long, value_enum, default_value_t = Channels::Luma)]
    channels: Channels,
    /// Clearance kernel (odd, 1–9).
    #[arg(long, default_value_t = 3)]
    clearance_k: usize,
    /// Rollouts per optimize call.
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// MPPI temperature, relative to the cost spread (smaller is greedier; > 0).
    #[arg(long, default_value_t = MppiParams::default().lambda)]
    lambda: f64,
    /// Optimize calls at the same pose before drawing (each warm-starts the next).
    #[arg(long, default_value_t = 10)]
    iterations: usize,
    /// Reference speed along the straight line to the goal.
    #[arg(long, default_value_t = 0.7)]
    cruise_mps: f64,
    /// Output pixels per map cell.
    #[arg(long, default_value_t = 6)]
    scale: usize,
}

fn parse_xy(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [x, y] = parts.as_slice() else {
        return Err(format!("expected X,Y in metres, got {s:?}"));
    };
    let parse = |v: &str| {
        v.parse::<f64>()
            .ok()
            .filter(|f| f.is_finite())
            .ok_or_else(|| format!("{v:?} is not a finite number"))
    };
    Ok([parse(x)?, parse(y)?])
}

/// An 8-bit image as decoded: width, height, channels per pixel and the bytes.
#[derive(Debug)]
struct Image {
    width: usize,
    height: usize,
    channels: usize,
    data: Vec<u8>,
}

fn read_png(path: &Path) -> anyhow::Result<Image> {
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("reading the PNG header of {}", path.display()))?;
    let size = reader
        .output_buffer_size()
        .with_context(|| format!("{}: image too large", path.display()))?;
    let mut data = vec![0; size];
    let info = reader
        .next_frame(&mut data)
        .with_context(|| format!("decoding {}", path.display()))?;
    let channels = info.color_type.samples();
    let (width, height) = (info.width as usize, info.height as usize);
    data.truncate(info.line_size * height);
    if info.line_size != width * channels {
        bail!("{}: unexpected row size {}", path.display(), info.line_size);
    }
    Ok(Image {
        width,
        height,
        channels,
        data,
    })
}

/// The ego map of an image: rows run from the front (top) back, columns from left to right.
fn map_from_image(img: &Image, args: &Args) -> anyhow::Result<BevMap> {
    let (w, h) = (img.width as f64, img.height as f64);
    let cell = args.cell_m;
    let grid = BevGrid {
        x: GridSpec::new(args.x_min_m, args.x_min_m + h * cell, cell)
            .context("--x-min-m/--cell-m and the image height")?,
        y: GridSpec::new(-w * cell / 2.0, w * cell / 2.0, cell)
            .context("--cell-m and the image width")?,
    };
    let mut map = BevMap::filled(grid, 0.0, 0.0);
    for iy in 0..grid.ny() {
        for ix in 0..grid.nx() {
            let (row, col) = (img.height - 1 - ix, img.width - 1 - iy);
            let px = &img.data[(row * img.width + col) * img.channels..][..img.channels];
            let (mu, nu) = match (img.channels, args.channels) {
                (1 | 2, _) => (px[0], px[0]),
                (_, Channels::Rg) => (px[0], px[1]),
                (_, Channels::Luma) => {
                    let l = 0.299 * f32::from(px[0])
                        + 0.587 * f32::from(px[1])
                        + 0.114 * f32::from(px[2]);
                    let l = l.round().clamp(0.0, 255.0) as u8;
                    (l, l)
                }
            };
            map.set(ix, iy, f32::from(mu) / 255.0, f32::from(nu) / 255.0);
        }
    }
    Ok(map)
}

/// An RGB canvas with the map's orientation (forward up, left on the left).
#[derive(Debug)]
struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    /// Metres to pixels: the grid and the output scale.
    grid: BevGrid,
    px_per_m: f64,
}

impl Canvas {
    fn new(map: &BevMap, scale: usize) -> Self {
        let grid = *map.grid();
        let (nx, ny) = (grid.nx(), grid.ny());
        let (width, height) = (ny * scale, nx * scale);
        let mut rgb = vec![0; width * height * 3];
        for row in 0..height {
            for col in 0..width {
                let (ix, iy) = (nx - 1 - row / scale, ny - 1 - col / scale);
                let (mu, nu) = map.cell(ix, iy);
                // Untraversable is dark brown, full traction light grey-green.
                let c = [
                    30.0 + 170.0 * mu,
                    25.0 + 195.0 * (0.5 * mu + 0.5 * nu),
                    20.0 + 160.0 * mu,
                ];
                let i = (row * width + col) * 3;
                for (k, v) in c.iter().enumerate() {
                    rgb[i + k] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        Self {
            width,
            height,
            rgb,
            grid,
            px_per_m: scale as f64 / grid.x.cell_m,
        }
    }

    /// The pixel coordinates (column, row) of an ego point.
    fn to_px(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (self.grid.y.max_m - p[1]) * self.px_per_m,
            (self.grid.x.max_m - p[0]) * self.px_per_m,
        ]
    }

    fn dot(&mut self, c: [f64; 2], radius: f64, colour: [u8; 3]) {
        let r = radius.ceil() as i64;
        let (cx, cy) = (c[0].floor() as i64, c[1].floor() as i64);
        for dy in -r..=r {
            for dx in -r..=r {
                if ((dx * dx + dy * dy) as f64) > radius * radius + 0.5 {
                    continue;
                }
                let (x, y) = (cx + dx, cy + dy);
                if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
                    let i = (y as usize * self.width + x as usize) * 3;
                    self.rgb[i..i + 3].copy_from_slice(&colour);
                }
            }
        }
    }

    fn line(&mut self, a: [f64; 2], b: [f64; 2], radius: f64, colour: [u8; 3]) {
        let (pa, pb) = (self.to_px(a), self.to_px(b));
        let n = ((pb[0] - pa[0]).abs().max((pb[1] - pa[1]).abs()).ceil() as usize).max(1);
        for i in 0..=n {
            let f = i as f64 / n as f64;
            let p = [pa[0] + f * (pb[0] - pa[0]), pa[1] + f * (pb[1] - pa[1])];
            self.dot(p, radius, colour);
        }
    }

    fn polyline(&mut self, pts: &[[f64; 2]], radius: f64, colour: [u8; 3]) {
        for w in pts.windows(2) {
            self.line(w[0], w[1], radius, colour);
        }
    }

    fn write(&self, path: &Path) -> anyhow::Result<()> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut enc =
            png::Encoder::new(BufWriter::new(file), self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc
            .write_header()
            .with_context(|| format!("writing {}", path.display()))?;
        writer
            .write_image_data(&self.rgb)
            .with_context(|| format!("writing {}", path.display()))?;
        writer
            .finish()
            .with_context(|| format!("finishing {}", path.display()))?;
        Ok(())
    }
}

/// A weight in [0, 1] as a colour from dark blue (low) through magenta to yellow (high).
fn weight_colour(w: f64) -> [u8; 3] {
    let w = w.clamp(0.0, 1.0);
    let r = 60.0 + 195.0 * w.sqrt();
    let g = 40.0 + 200.0 * w * w;
    let b = 200.0 * (1.0 - w) + 40.0;
    [r as u8, g as u8, b as u8]
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    if !(args.cell_m.is_finite() && args.cell_m > 0.0) {
        bail!(
            "--cell-m must be a positive number of metres, got {}",
            args.cell_m
        );
    }
    if !(1..=32).contains(&args.scale) {
        bail!("--scale must be 1-32 pixels per cell, got {}", args.scale);
    }
    let img = read_png(&args.map_png)?;
    let map = map_from_image(&img, args)
        .with_context(|| format!("building the map from {}", args.map_png.display()))?;
    let cfg = MppiConfig {
        samples: args.samples,
        params: MppiParams {
            clearance_k: args.clearance_k,
            lambda: args.lambda,
            ..MppiParams::default()
        },
        ..MppiConfig::default()
    };
    let (steps, dt_s) = (cfg.steps, cfg.dt_s);
    let mut mppi =
        Mppi::new(cfg).context("controller settings (--samples, --clearance-k, --lambda)")?;
    let placed = PlacedMap {
        map,
        world_from_ego: Pose2::default(),
    };
    // A straight line from the robot to the goal at cruise speed, holding at the goal.
    let goal = args.goal;
    let dist = goal[0].hypot(goal[1]);
    let yaw = goal[1].atan2(goal[0]);
    let reference: Vec<Pose2> = (1..=steps)
        .map(|i| {
            let s = (args.cruise_mps * dt_s * i as f64).min(dist);
            let f = if dist > 0.0 { s / dist } else { 0.0 };
            Pose2::new(f * goal[0], f * goal[1], yaw)
        })
        .collect();
    let mut out = ControlOutput::default();
    for _ in 0..args.iterations.max(1) {
        mppi.optimize_into(
            &ControlInput {
                now_ns: 0,
                pose_in_world: Pose2::default(),
                estimate_ok: true,
                map: &placed,
                map_t_ns: 0,
                reference: &reference,
                current_command: Command::STOP,
            },
            &mut out,
        );
        if let Some(reason) = &out.stop_reason {
            bail!("the controller stopped: {reason}");
        }
    }
    let mut canvas = Canvas::new(&placed.map, args.scale);
    let w_max = out
        .rollouts_world
        .iter()
        .map(|r| r.weight)
        .fold(0.0, f64::max);
    // Lightest first, so the heaviest rollouts are drawn on top.
    for r in out.rollouts_world.iter().rev() {
        let w = if w_max > 0.0 { r.weight / w_max } else { 0.0 };
        canvas.polyline(&r.path_world, 0.6, weight_colour(w));
    }
    canvas.polyline(
        &reference.iter().map(|p| [p.x_m, p.y_m]).collect::<Vec<_>>(),
        0.8,
        [255, 255, 255],
    );
    let best: Vec<[f64; 2]> = out.best_path_world.iter().map(|p| [p.x_m, p.y_m]).collect();
    canvas.polyline(&best, 2.0, [0, 230, 90]);
    canvas.dot(canvas.to_px([0.0, 0.0]), 5.0, [240, 240, 255]);
    canvas.line([0.0, 0.0], [0.5, 0.0], 2.0, [240, 240, 255]);
    let g = canvas.to_px(goal);
    canvas.line(
        [goal[0] - 0.25, goal[1] - 0.25],
        [goal[0] + 0.25, goal[1] + 0.25],
        1.5,
        [255, 60, 60],
    );
    canvas.line(
        [goal[0] - 0.25, goal[1] + 0.25],
        [goal[0] + 0.25, goal[1] - 0.25],
        1.5,
        [255, 60, 60],
    );
    canvas.dot(g, 1.5, [255, 60, 60]);
    canvas.write(&args.out)?;
    let end = out.best_path_world.last().copied().unwrap_or_default();
    println!(
        "plan: command v={:.2} m/s ω={:.2} rad/s, path ends at ({:.2}, {:.2}), cost {:.1}, \
         {:.0} effective samples (λ = {} relative, temperature {:.3}); wrote {}",
        out.command.v_mps,
        out.command.omega_radps,
        end.x_m,
        end.y_m,
        out.total_cost,
        out.effective_samples,
        args.lambda,
        out.temperature,
        args.out.display()
    );
    for c in &out.critics {
        println!(
            "  {:<14} {:>8} weight {:>6.2} cost {:>9.2}",
            c.name,
            if c.enabled { "on" } else { "off" },
            c.weight,
            c.cost
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes a small grey PNG, plans on it and checks the picture and the mapping.
    fn check(pixels: &[u8], width: usize, height: usize) -> BevMap {
        let dir = std::env::temp_dir().join(format!("wayfaster-plan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let input = dir.join(format!("in-{width}x{height}.png"));
        let mut enc = png::Encoder::new(
            BufWriter::new(File::create(&input).unwrap()),
            width as u32,
            height as u32,
        );
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().unwrap();
        w.write_image_data(pixels).unwrap();
        w.finish().unwrap();
        let args = Args {
            map_png: input.clone(),
            goal: [3.0, 0.0],
            out: dir.join("plan.png"),
            cell_m: 0.1,
            x_min_m: -2.0,
            channels: Channels::Luma,
            clearance_k: 3,
            samples: 256,
            lambda: MppiParams::default().lambda,
            iterations: 2,
            cruise_mps: 0.7,
            scale: 2,
        };
        main(&args).unwrap();
        let out = read_png(&args.out).unwrap();
        assert_eq!((out.width, out.height), (width * 2, height * 2));
        let map = map_from_image(&read_png(&input).unwrap(), &args).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        map
    }

    #[test]
    fn the_png_maps_forward_up_and_left_left() {
        let (w, h) = (40, 60);
        let mut px = vec![255u8; w * h];
        // Top-left pixel dark: the front-left corner of the map.
        px[0] = 0;
        // Bottom-right pixel mid-grey: the rear-right corner.
        px[w * h - 1] = 51;
        let map = check(&px, w, h);
        let g = *map.grid();
        assert_eq!((g.nx(), g.ny()), (60, 40));
        assert!((g.x.max_m - 4.0).abs() < 1e-9 && (g.y.max_m - 2.0).abs() < 1e-9);
        assert_eq!(map.cell(59, 39), (0.0, 0.0));
        assert!((map.cell(0, 0).0 - 0.2).abs() < 1e-6);
        assert_eq!(map.cell(30, 20), (1.0, 1.0));
    }

    #[test]
    fn goals_parse_and_bad_input_is_refused() {
        let [x, y] = parse_xy("7,-1.5").unwrap();
        assert!((x - 7.0).abs() < 1e-12 && (y + 1.5).abs() < 1e-12);
        assert!(parse_xy("7").is_err());
        assert!(parse_xy("a,1").is_err());
        assert!(parse_xy("1,NaN").is_err());
        assert!(read_png(Path::new("/nonexistent/map.png")).is_err());
    }
}
