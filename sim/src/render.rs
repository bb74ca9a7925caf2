//! Offscreen, headless RGB-D rendering with wgpu: one render pass writes lit colour and metric
//! z-depth for the terrain, trunks, walls and tall grass, and both images come back in one
//! submit. Runs on any adapter, Mesa's lavapipe (llvmpipe) included.

use crate::camera::CameraRig;
use crate::world::World;
use nalgebra::{Matrix4, Point3, Vector3};
use nav::perceive::Rigid3;
use std::sync::{Arc, Mutex};
use wgpu::util::DeviceExt;

/// The command that installs the software Vulkan driver the renderer can always use.
pub const ADAPTER_FIX: &str = "apt-get install mesa-vulkan-drivers libvulkan1";

/// Why rendering failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error(
        "no wgpu adapter found ({found} adapters seen{filter}); install Mesa's software Vulkan driver: {ADAPTER_FIX}"
    )]
    NoAdapter { found: usize, filter: String },
    #[error("wgpu device request on {adapter} failed: {message}")]
    Device { adapter: String, message: String },
    #[error("wgpu error on {adapter}: {message}")]
    Gpu { adapter: String, message: String },
    #[error("the camera thread: {message}")]
    Thread { message: String },
    #[error("the renderer has no world loaded; call load_world first")]
    NoWorld,
    #[error("image {width}×{height} is not supported (1 to 4096 pixels a side)")]
    BadSize { width: u32, height: u32 },
}

/// A rendered frame without sensor noise: RGB8 and exact z-depth (0 where nothing was hit).
#[derive(Debug, Clone, PartialEq)]
pub struct RawFrame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
}

/// The environment variable that picks an adapter by a substring of its name.
pub const ADAPTER_ENV: &str = "WAYFASTER_ADAPTER";

const NEAR_M: f64 = 0.05;
const FAR_M: f64 = 400.0;
const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const ZBUF_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const SKY: wgpu::Color = wgpu::Color {
    r: 0.62,
    g: 0.75,
    b: 0.92,
    a: 1.0,
};

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Uniforms {
    clip_from_world: [f32; 16],
    view_z: [f32; 4],
    sun: [f32; 4],
    grid: [f32; 4],
    eye: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    pos: [f32; 3],
    normal: [f32; 3],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Instance {
    place: [f32; 4],
    scale: [f32; 4],
}

/// One terrain tile: its index range, the grass clumps on it, and a bounding sphere.
#[derive(Debug, Clone, Copy)]
struct Tile {
    centre: [f64; 3],
    radius: f64,
    first_index: u32,
    index_count: u32,
    first_grass: u32,
    grass_count: u32,
}

/// Side of a terrain tile, metres.
const TILE_M: f64 = 16.0;
/// Terrain tiles farther than this are not drawn: at 0.3 m camera height, ground beyond it is
/// within a pixel of the horizon.
const TERRAIN_RANGE_M: f64 = 90.0;
/// Grass beyond this is a few pixels tall and is not drawn.
const GRASS_RANGE_M: f64 = 40.0;

#[derive(Debug)]
struct Scene {
    bind_group: wgpu::BindGroup,
    terrain_vb: wgpu::Buffer,
    terrain_ib: wgpu::Buffer,
    tiles: Vec<Tile>,
    trees: wgpu::Buffer,
    tree_count: u32,
    walls: wgpu::Buffer,
    wall_count: u32,
    grass: wgpu::Buffer,
    grass_count: u32,
}

/// An offscreen renderer for one camera rig. Building it is expensive (device, pipelines);
/// build it once, load a world, then render as many frames as needed.
#[derive(Debug)]
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter_name: String,
    adapter_backend: String,
    rig: CameraRig,
    color: wgpu::Texture,
    depth: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    zbuf_view: wgpu::TextureView,
    padded_row: u32,
    readback: wgpu::Buffer,
    uniforms: wgpu::Buffer,
    layout: wgpu::BindGroupLayout,
    terrain: wgpu::RenderPipeline,
    mesh: wgpu::RenderPipeline,
    grass: wgpu::RenderPipeline,
    cylinder_vb: wgpu::Buffer,
    cylinder_verts: u32,
    box_vb: wgpu::Buffer,
    box_verts: u32,
    errors: Arc<Mutex<Vec<String>>>,
    grid: [f32; 4],
    scene: Option<Scene>,
    lighting: Lighting,
}

/// The sun that lights a rendered frame. Datasets randomize it so a network does not learn one
/// afternoon's shading as a property of the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Direction toward the sun, anticlockwise from east (ENU), radians.
    pub sun_azimuth_rad: f64,
    /// The sun's height above the horizon, radians.
    pub sun_elevation_rad: f64,
    /// A gain on all light (1 = the default exposure).
    pub intensity: f64,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            sun_azimuth_rad: 2.4,
            sun_elevation_rad: 0.85,
            intensity: 1.0,
        }
    }
}

impl Lighting {
    /// A random sun drawn from `u` (three numbers in [0, 1)): any azimuth, elevation 15°–75°,
    /// and an intensity from 0.7 (overcast) to 1.25 (bright).
    pub fn from_unit(u: [f64; 3]) -> Self {
        Self {
            sun_azimuth_rad: std::f64::consts::TAU * u[0],
            sun_elevation_rad: (15.0 + 60.0 * u[1]).to_radians(),
            intensity: 0.7 + 0.55 * u[2],
        }
    }
}

/// The adapters wgpu can see, as `(name, backend, device type)`.
pub fn list_adapters() -> Vec<(String, String, String)> {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| {
            let i = a.get_info();
            (
                i.name,
                format!("{:?}", i.backend),
                format!("{:?}", i.device_type),
            )
        })
        .collect()
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let ty = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let backend = match info.backend {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    };
    (ty, backend)
}

fn pick_adapter() -> Result<wgpu::Adapter, RenderError> {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
    let found = adapters.len();
    let filter = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty());
    let mut candidates: Vec<wgpu::Adapter> = adapters
        .into_iter()
        .filter(|a| {
            filter
                .as_ref()
                .is_none_or(|f| a.get_info().name.to_lowercase().contains(&f.to_lowercase()))
        })
        .collect();
    candidates.sort_by_key(|a| rank(&a.get_info()));
    candidates
        .into_iter()
        .next()
        .ok_or_else(|| RenderError::NoAdapter {
            found,
            filter: filter.map_or(String::new(), |f| {
                format!(", none matching {ADAPTER_ENV}={f}")
            }),
        })
}

fn cylinder_mesh(sides: usize) -> Vec<Vertex> {
    // A unit cylinder: radius 1, z from 0 to 1, smooth side normals, a flat top.
    let mut v = Vec::new();
    let at = |k: usize| {
        let a = k as f32 / sides as f32 * std::f32::consts::TAU;
        (a.cos(), a.sin())
    };
    for k in 0..sides {
        let (c0, s0) = at(k);
        let (c1, s1) = at(k + 1);
        let p = |c: f32, s: f32, z: f32| Vertex {
            pos: [c, s, z],
            normal: [c, s, 0.0],
        };
        v.extend([p(c0, s0, 0.0), p(c1, s1, 0.0), p(c1, s1, 1.0)]);
        v.extend([p(c0, s0, 0.0), p(c1, s1, 1.0), p(c0, s0, 1.0)]);
        let top = |c: f32, s: f32| Vertex {
            pos: [c, s, 1.0],
            normal: [0.0, 0.0, 1.0],
        };
        v.extend([top(0.0, 0.0), top(c0, s0), top(c1, s1)]);
    }
    v
}

fn box_mesh() -> Vec<Vertex> {
    // A box over x, y ∈ [−1, 1] and z ∈ [0, 1]: four sides and a top, outward normals.
    let mut v = Vec::new();
    let mut quad = |a: [f32; 3], b: [f32; 3], c: [f32; 3], d: [f32; 3], n: [f32; 3]| {
        for pos in [a, b, c, a, c, d] {
            v.push(Vertex { pos, normal: n });
        }
    };
    quad(
        [-1., -1., 0.],
        [1., -1., 0.],
        [1., -1., 1.],
        [-1., -1., 1.],
        [0., -1., 0.],
    );
    quad(
        [1., -1., 0.],
        [1., 1., 0.],
        [1., 1., 1.],
        [1., -1., 1.],
        [1., 0., 0.],
    );
    quad(
        [1., 1., 0.],
        [-1., 1., 0.],
        [-1., 1., 1.],
        [1., 1., 1.],
        [0., 1., 0.],
    );
    quad(
        [-1., 1., 0.],
        [-1., -1., 0.],
        [-1., -1., 1.],
        [-1., 1., 1.],
        [-1., 0., 0.],
    );
    quad(
        [-1., -1., 1.],
        [1., -1., 1.],
        [1., 1., 1.],
        [-1., 1., 1.],
        [0., 0., 1.],
    );
    v
}

fn buffer_or_dummy(
    device: &wgpu::Device,
    label: &str,
    bytes: &[u8],
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    let dummy = [0u8; 32];
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: if bytes.is_empty() { &dummy } else { bytes },
        usage,
    })
}

impl Renderer {
    /// Picks an adapter (a real GPU first, then a software one; `WAYFASTER_ADAPTER` narrows the
    /// choice by name), opens a device and builds the pipelines for `rig`'s image size.
    pub fn new(rig: &CameraRig) -> Result<Self, RenderError> {
        let (width, height) = (rig.width, rig.height);
        if !(1..=4096).contains(&width) || !(1..=4096).contains(&height) {
            return Err(RenderError::BadSize { width, height });
        }
        let adapter = pick_adapter()?;
        let info = adapter.get_info();
        let adapter_name = info.name.clone();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("sim-renderer"),
            required_features: wgpu::Features::empty(),
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| RenderError::Device {
            adapter: adapter_name.clone(),
            message: e.to_string(),
        })?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));

        let target = |format, usage, label| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let copy_src = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
        let color = target(COLOR_FORMAT, copy_src, "colour");
        let depth = target(DEPTH_FORMAT, copy_src, "z-depth");
        let zbuf = target(
            ZBUF_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
            "z-buffer",
        );
        let color_view = color.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());
        let zbuf_view = zbuf.create_view(&Default::default());
        let padded_row = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: u64::from(padded_row) * u64::from(height) * 2,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("uniforms"),
            size: size_of::<Uniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("render.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scene"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Uint,
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let vertex_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
        let instance_attrs = wgpu::vertex_attr_array![2 => Float32x4, 3 => Float32x4];
        let grass_attrs = wgpu::vertex_attr_array![0 => Float32x4, 1 => Float32x4];
        let vertex_layout = wgpu::VertexBufferLayout {
            array_stride: size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &vertex_attrs,
        };
        let instance_layout = wgpu::VertexBufferLayout {
            array_stride: size_of::<Instance>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &instance_attrs,
        };
        let grass_layout = wgpu::VertexBufferLayout {
            array_stride: size_of::<Instance>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &grass_attrs,
        };
        let targets = [
            Some(wgpu::ColorTargetState {
                format: COLOR_FORMAT,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            }),
            Some(wgpu::ColorTargetState {
                format: DEPTH_FORMAT,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            }),
        ];
        let pipeline = |vs: &str,
                        fs: &str,
                        buffers: &[Option<wgpu::VertexBufferLayout<'_>>],
                        cull: Option<wgpu::Face>| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(vs),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(vs),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    cull_mode: cull,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: ZBUF_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &targets,
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let terrain = pipeline(
            "vs_terrain",
            "fs_terrain",
            &[Some(vertex_layout.clone())],
            None,
        );
        let mesh = pipeline(
            "vs_mesh",
            "fs_mesh",
            &[Some(vertex_layout), Some(instance_layout)],
            None,
        );
        let grass = pipeline("vs_grass", "fs_grass", &[Some(grass_layout)], None);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                adapter: adapter_name,
                message: e.to_string(),
            });
        }
        let cyl = cylinder_mesh(12);
        let bx = box_mesh();
        let cylinder_vb = buffer_or_dummy(
            &device,
            "cylinder",
            bytemuck::cast_slice(&cyl),
            wgpu::BufferUsages::VERTEX,
        );
        let box_vb = buffer_or_dummy(
            &device,
            "box",
            bytemuck::cast_slice(&bx),
            wgpu::BufferUsages::VERTEX,
        );
        Ok(Self {
            device,
            queue,
            adapter_name,
            adapter_backend: format!("{:?}", info.backend),
            rig: *rig,
            color,
            depth,
            color_view,
            depth_view,
            zbuf_view,
            padded_row,
            readback,
            uniforms,
            layout,
            terrain,
            mesh,
            grass,
            cylinder_vb,
            cylinder_verts: cyl.len() as u32,
            box_vb,
            box_verts: bx.len() as u32,
            errors,
            grid: [0.0; 4],
            scene: None,
            lighting: Lighting::default(),
        })
    }

    /// Sets the sun for the frames rendered from now on.
    pub fn set_lighting(&mut self, lighting: Lighting) {
        self.lighting = lighting;
    }

    /// The sun frames are rendered with.
    pub fn lighting(&self) -> Lighting {
        self.lighting
    }

    /// The adapter's name (e.g. `llvmpipe (LLVM 19.1.7, 256 bits)`).
    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    /// The adapter's backend (e.g. `Vulkan`).
    pub fn adapter_backend(&self) -> &str {
        &self.adapter_backend
    }

    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }

    /// Uploads a world's geometry: the terrain mesh, the class raster, trunks, walls, grass.
    pub fn load_world(&mut self, world: &World) -> Result<(), RenderError> {
        let device = &self.device;
        let (min_m, _) = world.bounds();
        let (hnx, hny, hcell, heights) = world.height_grid();
        let mut verts = Vec::with_capacity(hnx * hny);
        let h = |i: usize, j: usize| heights[j.min(hny - 1) * hnx + i.min(hnx - 1)];
        for j in 0..hny {
            for i in 0..hnx {
                let dx = (h(i + 1, j) - h(i.saturating_sub(1), j)) / (2.0 * hcell);
                let dy = (h(i, j + 1) - h(i, j.saturating_sub(1))) / (2.0 * hcell);
                let n = [-dx, -dy, 1.0];
                let len = (n[0] * n[0] + n[1] * n[1] + 1.0).sqrt();
                verts.push(Vertex {
                    pos: [
                        (min_m[0] + i as f64 * hcell) as f32,
                        (min_m[1] + j as f64 * hcell) as f32,
                        h(i, j) as f32,
                    ],
                    normal: [(n[0] / len) as f32, (n[1] / len) as f32, (1.0 / len) as f32],
                });
            }
        }
        // The terrain is cut into square tiles, each a contiguous index range, so that a frame
        // draws only the tiles near the camera and inside its field of view.
        let tile_cells = (TILE_M / hcell).round().max(1.0) as usize;
        let (tnx, tny) = (
            (hnx - 1).div_ceil(tile_cells),
            (hny - 1).div_ceil(tile_cells),
        );
        let mut indices: Vec<u32> = Vec::with_capacity((hnx - 1) * (hny - 1) * 6);
        let mut tiles = Vec::with_capacity(tnx * tny);
        for ty in 0..tny {
            for tx in 0..tnx {
                let first = indices.len() as u32;
                let (i0, j0) = (tx * tile_cells, ty * tile_cells);
                let (i1, j1) = (
                    (i0 + tile_cells).min(hnx - 1),
                    (j0 + tile_cells).min(hny - 1),
                );
                let (mut zlo, mut zhi) = (f64::INFINITY, f64::NEG_INFINITY);
                for j in j0..j1 {
                    for i in i0..i1 {
                        let a = (j * hnx + i) as u32;
                        let b = a + 1;
                        let c = a + hnx as u32;
                        let d = c + 1;
                        indices.extend([a, b, d, a, d, c]);
                        zlo = zlo.min(h(i, j));
                        zhi = zhi.max(h(i, j));
                    }
                }
                zlo = zlo.min(h(i1, j1));
                zhi = zhi.max(h(i1, j1));
                let half = [
                    (i1 - i0) as f64 * hcell / 2.0,
                    (j1 - j0) as f64 * hcell / 2.0,
                ];
                tiles.push(Tile {
                    centre: [
                        min_m[0] + i0 as f64 * hcell + half[0],
                        min_m[1] + j0 as f64 * hcell + half[1],
                        (zlo + zhi) / 2.0,
                    ],
                    // Grass and its height stick up out of the tile: pad the bound by 1.5 m.
                    radius: (half[0].powi(2) + half[1].powi(2) + ((zhi - zlo) / 2.0 + 1.5).powi(2))
                        .sqrt(),
                    first_index: first,
                    index_count: indices.len() as u32 - first,
                    first_grass: 0,
                    grass_count: 0,
                });
            }
        }
        let tile_of = |x: f64, y: f64| {
            let tx = (((x - min_m[0]) / (tile_cells as f64 * hcell))
                .floor()
                .max(0.0) as usize)
                .min(tnx - 1);
            let ty = (((y - min_m[1]) / (tile_cells as f64 * hcell))
                .floor()
                .max(0.0) as usize)
                .min(tny - 1);
            ty * tnx + tx
        };
        let trees: Vec<Instance> = world
            .trees()
            .iter()
            .map(|t| Instance {
                place: [
                    t.x_m as f32,
                    t.y_m as f32,
                    (world.height_at(t.x_m, t.y_m) - 0.2) as f32,
                    0.0,
                ],
                scale: [
                    t.radius_m as f32,
                    t.radius_m as f32,
                    (t.height_m + 0.2) as f32,
                    5.0,
                ],
            })
            .collect();
        let walls: Vec<Instance> = world
            .walls()
            .iter()
            .map(|w| {
                let (dx, dy) = (w.b_m[0] - w.a_m[0], w.b_m[1] - w.a_m[1]);
                let cx = (w.a_m[0] + w.b_m[0]) / 2.0;
                let cy = (w.a_m[1] + w.b_m[1]) / 2.0;
                let len = (dx * dx + dy * dy).sqrt();
                Instance {
                    place: [
                        cx as f32,
                        cy as f32,
                        (world.height_at(cx, cy) - 0.3) as f32,
                        dy.atan2(dx) as f32,
                    ],
                    scale: [
                        (len / 2.0) as f32,
                        (w.thickness_m / 2.0) as f32,
                        (w.height_m + 0.3) as f32,
                        6.0,
                    ],
                }
            })
            .collect();
        // Grass clumps sorted by tile, so that each tile's clumps are one instance range.
        let mut by_tile: Vec<(usize, Instance)> = world
            .grass()
            .iter()
            .map(|g| {
                (
                    tile_of(g.x_m, g.y_m),
                    Instance {
                        place: [g.x_m as f32, g.y_m as f32, g.z_m as f32, g.yaw_rad as f32],
                        scale: [g.height_m as f32, g.shade, 0.0, 0.0],
                    },
                )
            })
            .collect();
        by_tile.sort_by_key(|(t, _)| *t);
        for (k, (t, _)) in by_tile.iter().enumerate() {
            let tile = &mut tiles[*t];
            if tile.grass_count == 0 {
                tile.first_grass = k as u32;
            }
            tile.grass_count += 1;
        }
        let grass: Vec<Instance> = by_tile.into_iter().map(|(_, g)| g).collect();

        let (nx, ny, cell_m, classes) = world.class_raster();
        let limit = device.limits().max_texture_dimension_2d as usize;
        if nx > limit || ny > limit {
            return Err(RenderError::Gpu {
                adapter: self.adapter_name.clone(),
                message: format!(
                    "class raster {nx}×{ny} exceeds the adapter's texture limit {limit}"
                ),
            });
        }
        let size = wgpu::Extent3d {
            width: nx as u32,
            height: ny as u32,
            depth_or_array_layers: 1,
        };
        let class_tex = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("classes"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R8Uint,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        self.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &class_tex,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            classes,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(nx as u32),
                rows_per_image: Some(ny as u32),
            },
            size,
        );
        let class_view = class_tex.create_view(&Default::default());
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scene"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: self.uniforms.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&class_view),
                },
            ],
        });
        let vb = wgpu::BufferUsages::VERTEX;
        self.scene = Some(Scene {
            bind_group,
            terrain_vb: buffer_or_dummy(device, "terrain", bytemuck::cast_slice(&verts), vb),
            terrain_ib: buffer_or_dummy(
                device,
                "terrain-index",
                bytemuck::cast_slice(&indices),
                wgpu::BufferUsages::INDEX,
            ),
            tiles,
            trees: buffer_or_dummy(device, "trees", bytemuck::cast_slice(&trees), vb),
            tree_count: trees.len() as u32,
            walls: buffer_or_dummy(device, "walls", bytemuck::cast_slice(&walls), vb),
            wall_count: walls.len() as u32,
            grass: buffer_or_dummy(device, "grass", bytemuck::cast_slice(&grass), vb),
            grass_count: grass.len() as u32,
        });
        self.grid = [min_m[0] as f32, min_m[1] as f32, cell_m as f32, 0.0];
        Ok(())
    }

    /// Renders one frame from `world_from_camera` (the optical frame: z forward, x right, y
    /// down) and reads back colour and z-depth in one submit.
    pub fn render(&mut self, world_from_camera: &Rigid3) -> Result<RawFrame, RenderError> {
        let Some(scene) = self.scene.as_ref() else {
            return Err(RenderError::NoWorld);
        };
        let (w, h) = (self.rig.width, self.rig.height);
        let k = self.rig.intrinsics;
        let (wf, hf) = (f64::from(w), f64::from(h));
        let cam_from_world = world_from_camera.inverse();
        let (n, f) = (NEAR_M, FAR_M);
        // The projection of the OpenCV pinhole (pixel centres at integers) into wgpu's clip space.
        #[rustfmt::skip]
        let proj = Matrix4::new(
            2.0 * k.fx / wf, 0.0, 2.0 * (k.cx + 0.5) / wf - 1.0, 0.0,
            0.0, -2.0 * k.fy / hf, 1.0 - 2.0 * (k.cy + 0.5) / hf, 0.0,
            0.0, 0.0, f / (f - n), -f * n / (f - n),
            0.0, 0.0, 1.0, 0.0,
        );
        let view = cam_from_world.to_homogeneous();
        // nalgebra stores matrices column-major, as the shader's mat4x4 wants them.
        let clip = (proj * view).cast::<f32>();
        let clip_cols: [f32; 16] = std::array::from_fn(|i| clip[i]);
        let sun = {
            let l = self.lighting;
            let (az, el) = (l.sun_azimuth_rad, l.sun_elevation_rad);
            [
                (el.cos() * az.cos()) as f32,
                (el.cos() * az.sin()) as f32,
                el.sin() as f32,
                l.intensity as f32,
            ]
        };
        let u = Uniforms {
            clip_from_world: clip_cols,
            view_z: std::array::from_fn(|c| view[(2, c)] as f32),
            sun,
            grid: self.grid,
            eye: {
                let t = world_from_camera.translation.vector;
                [t.x as f32, t.y as f32, t.z as f32, 0.0]
            },
        };
        self.queue
            .write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&u));

        let frustum = Frustum::new(&cam_from_world, &self.rig);
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("rgbd"),
                color_attachments: &[
                    Some(wgpu::RenderPassColorAttachment {
                        view: &self.color_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(SKY),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                    Some(wgpu::RenderPassColorAttachment {
                        view: &self.depth_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                ],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.zbuf_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_bind_group(0, &scene.bind_group, &[]);
            pass.set_pipeline(&self.terrain);
            pass.set_vertex_buffer(0, scene.terrain_vb.slice(..));
            pass.set_index_buffer(scene.terrain_ib.slice(..), wgpu::IndexFormat::Uint32);
            let visible: Vec<(Tile, f64)> = scene
                .tiles
                .iter()
                .filter_map(|t| frustum.distance(t.centre, t.radius).map(|d| (*t, d)))
                .collect();
            for (t, d) in &visible {
                if t.index_count > 0 && *d < TERRAIN_RANGE_M {
                    pass.draw_indexed(t.first_index..t.first_index + t.index_count, 0, 0..1);
                }
            }
            pass.set_pipeline(&self.mesh);
            if scene.tree_count > 0 {
                pass.set_vertex_buffer(0, self.cylinder_vb.slice(..));
                pass.set_vertex_buffer(1, scene.trees.slice(..));
                pass.draw(0..self.cylinder_verts, 0..scene.tree_count);
            }
            if scene.wall_count > 0 {
                pass.set_vertex_buffer(0, self.box_vb.slice(..));
                pass.set_vertex_buffer(1, scene.walls.slice(..));
                pass.draw(0..self.box_verts, 0..scene.wall_count);
            }
            if scene.grass_count > 0 {
                pass.set_pipeline(&self.grass);
                pass.set_vertex_buffer(0, scene.grass.slice(..));
                for (t, d) in &visible {
                    if t.grass_count > 0 && *d < GRASS_RANGE_M {
                        pass.draw(0..18, t.first_grass..t.first_grass + t.grass_count);
                    }
                }
            }
        }
        let plane = u64::from(self.padded_row) * u64::from(h);
        let extent = wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        };
        for (i, tex) in [&self.color, &self.depth].into_iter().enumerate() {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: tex,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: plane * i as u64,
                        bytes_per_row: Some(self.padded_row),
                        rows_per_image: Some(h),
                    },
                },
                extent,
            );
        }
        self.queue.submit([enc.finish()]);
        let slice = self.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        let gpu_err = |message: String| RenderError::Gpu {
            adapter: self.adapter_name.clone(),
            message,
        };
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| gpu_err(e.to_string()))?;
        rx.recv()
            .map_err(|e| gpu_err(e.to_string()))?
            .map_err(|e| gpu_err(e.to_string()))?;
        let mut rgb = Vec::with_capacity((w * h * 3) as usize);
        let mut depth_m = Vec::with_capacity((w * h) as usize);
        {
            let view = slice
                .get_mapped_range()
                .map_err(|e| gpu_err(e.to_string()))?;
            let row = self.padded_row as usize;
            for y in 0..h as usize {
                let line = &view[y * row..y * row + w as usize * 4];
                for px in line.chunks_exact(4) {
                    rgb.extend_from_slice(&px[..3]);
                }
                let off = plane as usize + y * row;
                let line = &view[off..off + w as usize * 4];
                for px in line.chunks_exact(4) {
                    depth_m.push(f32::from_le_bytes([px[0], px[1], px[2], px[3]]).max(0.0));
                }
            }
        }
        self.readback.unmap();
        if let Some(e) = self.errors.lock().ok().and_then(|mut v| v.pop()) {
            return Err(gpu_err(e));
        }
        Ok(RawFrame {
            width: w,
            height: h,
            rgb,
            depth_m,
        })
    }
}

/// The camera's view volume as four side planes through the optical centre.
#[derive(Debug)]
struct Frustum {
    cam_from_world: Rigid3,
    /// Unit normals (camera frame) of the side planes, pointing out of the volume.
    planes: [Vector3<f64>; 4],
}

impl Frustum {
    fn new(cam_from_world: &Rigid3, rig: &CameraRig) -> Self {
        let k = rig.intrinsics;
        let left = (k.cx + 0.5) / k.fx;
        let right = (f64::from(rig.width) - 0.5 - k.cx) / k.fx;
        let top = (k.cy + 0.5) / k.fy;
        let bottom = (f64::from(rig.height) - 0.5 - k.cy) / k.fy;
        Self {
            cam_from_world: *cam_from_world,
            planes: [
                Vector3::new(1.0, 0.0, -right).normalize(),
                Vector3::new(-1.0, 0.0, -left).normalize(),
                Vector3::new(0.0, 1.0, -bottom).normalize(),
                Vector3::new(0.0, -1.0, -top).normalize(),
            ],
        }
    }

    /// The distance from the camera to a sphere's centre, or `None` when it is out of view.
    fn distance(&self, centre: [f64; 3], radius: f64) -> Option<f64> {
        let p = (self.cam_from_world * Point3::from(centre)).coords;
        if p.z < -radius || self.planes.iter().any(|n| n.dot(&p) > radius) {
            return None;
        }
        Some((p.norm() - radius).max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::world_from_base;
    use crate::surface::SurfaceClass;

    const WALL: &str =
        "[[walls]]\nfrom_m = [6.0, -5.0]\nto_m = [6.0, 5.0]\nthickness_m = 0.4\nheight_m = 3.0\n";

    /// A renderer loaded with a test scene, and the camera at the origin facing east; fails
    /// with the adapter fix if there is no adapter.
    fn facing_east(extra: &str) -> (Renderer, CameraRig, Rigid3) {
        let s = crate::sim::tests::scene("short_grass", extra);
        let world = World::generate(&s).unwrap();
        let rig = CameraRig::zed2_like();
        let mut r = Renderer::new(&rig).unwrap_or_else(|e| panic!("{e}"));
        r.load_world(&world).unwrap();
        let wc = world_from_base(0.0, 0.0, 0.0, 0.0, 0.0, 0.0) * rig.base_from_camera;
        (r, rig, wc)
    }

    /// Renders a test scene from the origin facing east.
    fn check(extra: &str) -> (RawFrame, CameraRig, Rigid3) {
        let (mut r, rig, wc) = facing_east(extra);
        let a = r.render(&wc).unwrap();
        let b = r.render(&wc).unwrap();
        assert_eq!(a, b, "two renders of the same pose differ");
        (a, rig, wc)
    }

    #[test]
    fn a_dimmer_lower_sun_renders_a_darker_frame_with_the_same_depth() {
        let (mut r, _, wc) = facing_east(WALL);
        let bright = r.render(&wc).unwrap();
        r.set_lighting(Lighting::from_unit([0.5, 0.0, 0.0]));
        assert!((r.lighting().intensity - 0.7).abs() < 1e-12);
        let dim = r.render(&wc).unwrap();
        // The sky is a clear colour, not lit: compare the pixels that see the world.
        let mean = |f: &RawFrame| {
            let lit: Vec<f64> = f
                .depth_m
                .iter()
                .enumerate()
                .filter(|(_, d)| d.is_finite() && **d < 100.0)
                .flat_map(|(i, _)| f.rgb[3 * i..3 * i + 3].iter().map(|&x| f64::from(x)))
                .collect();
            lit.iter().sum::<f64>() / lit.len().max(1) as f64
        };
        assert!(
            mean(&dim) < 0.9 * mean(&bright),
            "{} vs {}",
            mean(&dim),
            mean(&bright)
        );
        assert_eq!(
            dim.depth_m, bright.depth_m,
            "lighting must not move the geometry"
        );
    }

    /// The z-depth of pixel (u, v) on the plane `n·p = d`, analytically.
    fn analytic_depth(rig: &CameraRig, wc: &Rigid3, u: f64, v: f64, n: [f64; 3], d: f64) -> f64 {
        let k = rig.intrinsics;
        let ray = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        let dir = wc.rotation * ray;
        let c = wc.translation.vector;
        let n = Vector3::from(n);
        // p = c + s·dir with the ray's optical z equal to 1, so s is the z-depth.
        (d - n.dot(&c)) / n.dot(&dir)
    }

    /// The class whose base colour has the nearest chromaticity to the mean of a 3×3 window.
    fn looks_like(f: &RawFrame, u: u32, v: u32) -> SurfaceClass {
        let mut m = [0.0f32; 3];
        for dv in 0..3 {
            for du in 0..3 {
                let i = (((v + dv - 1) * f.width + u + du - 1) * 3) as usize;
                for (c, acc) in m.iter_mut().enumerate() {
                    *acc += f32::from(f.rgb[i + c]);
                }
            }
        }
        let chroma = |c: [f32; 3]| {
            let s = c[0] + c[1] + c[2];
            c.map(|x| x / s)
        };
        let p = chroma(m);
        let dist = |c: SurfaceClass| {
            let q = chroma(c.base_rgb());
            (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f32>()
        };
        SurfaceClass::ALL
            .into_iter()
            .min_by(|a, b| dist(*a).total_cmp(&dist(*b)))
            .unwrap()
    }

    #[test]
    fn depth_matches_the_analytic_distance_and_pixels_look_like_their_class() {
        let mud =
            "[[regions]]\nclass = \"mud\"\nrect = { min_m = [0.5, -3.0], max_m = [5.0, 3.0] }\n";
        let (f, rig, wc) = check(&format!("{WALL}{mud}"));
        let depth = |u: u32, v: u32| f64::from(f.depth_m[(v * f.width + u) as usize]);
        // The wall's face is the plane x = 5.8.
        for (u, v) in [(160, 60), (100, 55), (250, 62)] {
            let want = analytic_depth(&rig, &wc, f64::from(u), f64::from(v), [1.0, 0.0, 0.0], 5.8);
            let got = depth(u, v);
            assert!(
                (got - want).abs() < 0.01,
                "wall pixel ({u}, {v}): {got} m, want {want} m"
            );
            assert_eq!(looks_like(&f, u, v), SurfaceClass::Wall, "pixel ({u}, {v})");
        }
        // The ground is the plane z = 0; these pixels see the mud.
        for (u, v) in [(160, 100), (60, 140), (280, 120)] {
            let want = analytic_depth(&rig, &wc, f64::from(u), f64::from(v), [0.0, 0.0, 1.0], 0.0);
            let got = depth(u, v);
            assert!(
                (got - want).abs() < 0.01,
                "ground pixel ({u}, {v}): {got} m, want {want} m"
            );
            assert_eq!(looks_like(&f, u, v), SurfaceClass::Mud, "pixel ({u}, {v})");
        }
        // The sky has no depth.
        assert!(depth(2, 2) <= 0.0);
    }

    #[test]
    fn tall_grass_occludes_in_depth() {
        let grass = "[[regions]]\nclass = \"tall_grass\"\nrect = { min_m = [2.0, -4.0], max_m = [5.0, 4.0] }\ngrass_height_m = 0.8\n";
        let (open, rig, wc) = check(WALL);
        let (hidden, _, _) = check(&format!("{WALL}{grass}"));
        // Row 66 is about level with the camera (0.3 m up): it meets the wall through the grass.
        let v = 66u32;
        let row = |f: &RawFrame| -> Vec<f64> {
            (120..200)
                .map(|u| f64::from(f.depth_m[(v * f.width + u) as usize]))
                .collect()
        };
        let median = |mut xs: Vec<f64>| {
            xs.sort_by(f64::total_cmp);
            xs[xs.len() / 2]
        };
        let wall = analytic_depth(&rig, &wc, 160.0, f64::from(v), [1.0, 0.0, 0.0], 5.8);
        assert!(
            (median(row(&open)) - wall).abs() < 0.1,
            "{} vs {wall}",
            median(row(&open))
        );
        let m = median(row(&hidden));
        assert!(
            m > 1.5 && m < 5.2,
            "depth through the grass is {m} m, the wall is at {wall} m"
        );
        assert!(row(&hidden).iter().filter(|d| **d > 5.5).count() < 8);
        assert_eq!(looks_like(&hidden, 160, 70), SurfaceClass::TallGrass);
    }

    #[test]
    fn the_camera_sits_where_the_rig_says() {
        // Sanity of the extrinsic: the optical axis points forward and 10° down.
        let rig = CameraRig::zed2_like();
        let m = rig.base_from_camera;
        let axis = m.rotation * Vector3::z();
        assert!((axis.x - crate::camera::CAMERA_PITCH_DOWN_RAD.cos()).abs() < 1e-12);
        assert!((axis.z + crate::camera::CAMERA_PITCH_DOWN_RAD.sin()).abs() < 1e-12);
        let t = m.translation.vector;
        assert!((t - Vector3::new(0.17, 0.06, 0.3)).amax() < 1e-12);
    }
}
