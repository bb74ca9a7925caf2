// The simulator's camera shader: terrain (class from a raster), instanced trunks and walls,
// and instanced tall-grass cards. Every pipeline writes lit colour and metric z-depth.

struct Uniforms {
    clip_from_world: mat4x4<f32>,
    // z_cam = dot(view_z.xyz, p_world) + view_z.w
    view_z: vec4<f32>,
    // Unit vector toward the sun; w is the light's intensity (1 = default).
    sun: vec4<f32>,
    // Class raster: min x, min y, cell size, unused.
    grid: vec4<f32>,
    // Camera position in the world, w unused.
    eye: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var classes: texture_2d<u32>;

struct VOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) local: vec3<f32>,
    @location(3) @interpolate(flat) kind: u32,
    @location(4) extra: vec2<f32>,
};

struct FOut {
    @location(0) color: vec4<f32>,
    @location(1) depth: f32,
};

fn hash_u(x: u32) -> u32 {
    let v = x * 747796405u + 2891336453u;
    let w = ((v >> ((v >> 28u) + 4u)) ^ v) * 277803737u;
    return (w >> 22u) ^ w;
}

fn hash2(i: vec2<i32>) -> f32 {
    let h = hash_u(bitcast<u32>(i.x) ^ hash_u(bitcast<u32>(i.y) + 0x9e3779b9u));
    return f32(h >> 8u) / 16777216.0;
}

fn vnoise(p: vec2<f32>) -> f32 {
    let i = vec2<i32>(floor(p));
    let f = fract(p);
    let s = f * f * (3.0 - 2.0 * f);
    let a = mix(hash2(i), hash2(i + vec2<i32>(1, 0)), s.x);
    let b = mix(hash2(i + vec2<i32>(0, 1)), hash2(i + vec2<i32>(1, 1)), s.x);
    return mix(a, b, s.y);
}

fn base_rgb(kind: u32) -> vec3<f32> {
    switch kind {
        case 0u: { return vec3<f32>(0.26, 0.52, 0.17); }
        case 1u: { return vec3<f32>(0.66, 0.68, 0.28); }
        case 2u: { return vec3<f32>(0.36, 0.24, 0.11); }
        case 3u: { return vec3<f32>(0.52, 0.54, 0.60); }
        case 4u: { return vec3<f32>(0.72, 0.70, 0.64); }
        case 5u: { return vec3<f32>(0.33, 0.26, 0.22); }
        default: { return vec3<f32>(0.68, 0.36, 0.28); }
    }
}

fn light(n: vec3<f32>) -> f32 {
    return u.sun.w * (0.55 + 0.55 * max(dot(normalize(n), u.sun.xyz), 0.0));
}

fn shade_out(color: vec3<f32>, world: vec3<f32>) -> FOut {
    var o: FOut;
    o.color = vec4<f32>(clamp(color, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
    o.depth = dot(u.view_z.xyz, world) + u.view_z.w;
    return o;
}

// Ground texture of a class at a world point.
fn ground(kind: u32, p: vec2<f32>) -> vec3<f32> {
    let c = base_rgb(kind);
    switch kind {
        case 0u: {
            // Short grass: fine blade noise and broad patches of lighter and darker green.
            let t = 0.82 + 0.28 * vnoise(p * 14.0) + 0.12 * (vnoise(p * 0.6) - 0.5);
            let warm = 0.12 * vnoise(p * 0.25 + vec2<f32>(17.0, 3.0));
            return c * t + vec3<f32>(warm, warm * 0.5, 0.0);
        }
        case 1u: {
            // Under tall grass: dark, matted stems.
            return c * (0.45 + 0.2 * vnoise(p * 9.0));
        }
        case 2u: {
            // Mud: smooth, with darker wet puddles.
            let wet = smoothstep(0.6, 0.75, vnoise(p * 0.45 + vec2<f32>(5.0, 9.0)));
            let t = 0.85 + 0.22 * vnoise(p * 1.3);
            return mix(c * t, c * 0.62 + vec3<f32>(0.0, 0.01, 0.03), wet);
        }
        case 3u: {
            // Gravel: pebbles a few centimetres across, strongly speckled.
            let cell = vec2<i32>(floor(p * 22.0));
            let h = hash2(cell);
            let tint = hash2(cell + vec2<i32>(91, 17));
            return c * (0.55 + 0.8 * h) + vec3<f32>(0.06 * tint, 0.03 * tint, 0.0);
        }
        case 4u: {
            // Concrete: slabs with joints every metre.
            let f = fract(p);
            let joint = f.x < 0.02 || f.y < 0.02;
            let t = select(0.95 + 0.08 * vnoise(p * 4.0), 0.72, joint);
            return c * t;
        }
        case 5u: {
            return c * 0.7;
        }
        default: {
            return c * 0.8;
        }
    }
}

// ----- Terrain -----

@vertex
fn vs_terrain(@location(0) pos: vec3<f32>, @location(1) normal: vec3<f32>) -> VOut {
    var o: VOut;
    o.clip = u.clip_from_world * vec4<f32>(pos, 1.0);
    o.world = pos;
    o.normal = normal;
    o.local = pos;
    o.kind = 0u;
    o.extra = vec2<f32>(0.0);
    return o;
}

@fragment
fn fs_terrain(v: VOut) -> FOut {
    let dims = vec2<i32>(textureDimensions(classes));
    let cell = clamp(vec2<i32>(floor((v.world.xy - u.grid.xy) / u.grid.z)), vec2<i32>(0), dims - 1);
    let kind = textureLoad(classes, cell, 0).r;
    return shade_out(ground(kind, v.world.xy) * light(v.normal), v.world);
}

// ----- Trunks and walls (instanced unit meshes) -----

@vertex
fn vs_mesh(
    @location(0) pos: vec3<f32>,
    @location(1) normal: vec3<f32>,
    // x, y, ground z, yaw
    @location(2) place: vec4<f32>,
    // scale x, y, z, class id
    @location(3) scale: vec4<f32>,
) -> VOut {
    let c = cos(place.w);
    let s = sin(place.w);
    let l = pos * scale.xyz;
    let w = vec3<f32>(place.x + c * l.x - s * l.y, place.y + s * l.x + c * l.y, place.z + l.z);
    let n = normal / scale.xyz;
    var o: VOut;
    o.clip = u.clip_from_world * vec4<f32>(w, 1.0);
    o.world = w;
    o.normal = vec3<f32>(c * n.x - s * n.y, s * n.x + c * n.y, n.z);
    o.local = l;
    o.kind = u32(scale.w + 0.5);
    o.extra = scale.xy;
    return o;
}

@fragment
fn fs_mesh(v: VOut) -> FOut {
    let c = base_rgb(v.kind);
    var color: vec3<f32>;
    if v.kind == 5u {
        // Bark: vertical furrows around the trunk.
        let around = atan2(v.local.y, v.local.x) * v.extra.x * 18.0;
        let t = 0.65 + 0.5 * vnoise(vec2<f32>(around, v.local.z * 1.5));
        color = c * t;
    } else {
        // Brick: 22 × 8 cm bricks in running bond, light mortar.
        let along = v.local.x + v.local.y;
        let row = floor(v.local.z / 0.08);
        let shift = 0.5 * (row - 2.0 * floor(row / 2.0));
        let col = floor(along / 0.22 + shift);
        let fz = fract(v.local.z / 0.08);
        let fa = fract(along / 0.22 + shift);
        let mortar = fz < 0.14 || fa < 0.06;
        let brick = c * (0.8 + 0.35 * hash2(vec2<i32>(i32(col), i32(row))));
        color = select(brick, vec3<f32>(0.78, 0.76, 0.70), mortar);
    }
    return shade_out(color * light(v.normal), v.world);
}

// ----- Tall grass (instanced crossed cards, blades cut out in the fragment shader) -----

const CARD_WIDTH: f32 = 0.7;
const BLADES: f32 = 7.0;

@vertex
fn vs_grass(
    @builtin(vertex_index) vi: u32,
    // x, y, ground z, yaw
    @location(0) place: vec4<f32>,
    // height, shade, unused, unused
    @location(1) look: vec4<f32>,
) -> VOut {
    let card = vi / 6u;
    let corner = vi % 6u;
    // Two triangles: (0,0) (1,0) (1,1) / (0,0) (1,1) (0,1).
    var st: vec2<f32>;
    switch corner {
        case 0u: { st = vec2<f32>(0.0, 0.0); }
        case 1u: { st = vec2<f32>(1.0, 0.0); }
        case 2u: { st = vec2<f32>(1.0, 1.0); }
        case 3u: { st = vec2<f32>(0.0, 0.0); }
        case 4u: { st = vec2<f32>(1.0, 1.0); }
        default: { st = vec2<f32>(0.0, 1.0); }
    }
    let yaw = place.w + f32(card) * 1.0472;
    let dir = vec2<f32>(cos(yaw), sin(yaw));
    let off = (st.x - 0.5) * CARD_WIDTH;
    let w = vec3<f32>(place.xy + dir * off, place.z + st.y * look.x);
    var o: VOut;
    o.clip = u.clip_from_world * vec4<f32>(w, 1.0);
    o.world = w;
    o.normal = vec3<f32>(-dir.y, dir.x, 0.6);
    o.local = vec3<f32>(st, f32(card));
    o.kind = 1u;
    o.extra = vec2<f32>(look.y, place.x * 7.0 + place.y * 3.0);
    return o;
}

@fragment
fn fs_grass(v: VOut) -> FOut {
    let s = v.local.x;
    let t = v.local.y;
    let k = floor(s * BLADES);
    let seed = vec2<i32>(i32(k) + i32(v.local.z) * 13, i32(v.extra.y));
    let r1 = hash2(seed);
    let r2 = hash2(seed + vec2<i32>(7, 3));
    // Each blade tapers to a tip, leans a little, and has its own length.
    let lean = (r1 - 0.5) * 0.8;
    let bx = fract(s * BLADES) - 0.5 - lean * t;
    let top = 0.7 + 0.3 * r2;
    if t > top || abs(bx) > 0.46 * (1.0 - t / top) {
        discard;
    }
    let c = base_rgb(1u);
    // Dark green at the root, straw-yellow at the tips, varying per clump and per blade.
    let root = vec3<f32>(0.20, 0.36, 0.10);
    let tip = c * (0.9 + 0.3 * v.extra.x) + vec3<f32>(0.08 * r1, 0.04 * r1, 0.0);
    let color = mix(root, tip, smoothstep(0.0, 0.8, t)) * (0.85 + 0.3 * r2);
    return shade_out(color * light(v.normal), v.world);
}
