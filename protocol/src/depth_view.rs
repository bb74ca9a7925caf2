//! How `/camera/depth` colours depth, so that the server's colour map and the console's legend
//! are one definition. Depth is mapped by its logarithm over [`NEAR_M`, `FAR_M`] (the range the
//! perception network takes): each doubling of distance gets the same share of the ramp, so the
//! 1–8 m where most ground lies takes nearly two thirds of it (a linear 0–20 m map gave it a
//! third, and inverse depth a quarter). The ramp runs from warm (near) to cool (far).

/// The nearest depth on the ramp; nearer is drawn as near.
pub const NEAR_M: f32 = 0.3;
/// The farthest depth on the ramp; farther is drawn as far.
pub const FAR_M: f32 = 8.0;

/// The ramp's colour stops from near (t = 0) to far (t = 1), evenly spaced (a turbo-like
/// order: red, orange, yellow, green, cyan, blue, dark blue).
pub const STOPS: [[u8; 3]; 7] = [
    [180, 4, 38],
    [244, 109, 67],
    [253, 219, 127],
    [166, 217, 106],
    [69, 185, 197],
    [49, 104, 204],
    [30, 40, 110],
];

/// Where `depth_m` lies on the ramp (0 near, 1 far), by log depth; `None` for no depth (zero,
/// negative or not finite).
pub fn position(depth_m: f32) -> Option<f32> {
    if !(depth_m.is_finite() && depth_m > 0.0) {
        return None;
    }
    let t = (depth_m.clamp(NEAR_M, FAR_M) / NEAR_M).ln() / (FAR_M / NEAR_M).ln();
    Some(t.clamp(0.0, 1.0))
}

/// The ramp's colour at `t` ∈ [0, 1], linear between the stops.
pub fn colour(t: f32) -> [u8; 3] {
    let x = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    std::array::from_fn(|k| {
        (f32::from(a[k]) + (f32::from(b[k]) - f32::from(a[k])) * f).round() as u8
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::float_cmp)]
    fn near_and_far_are_the_ends_and_one_to_eight_metres_take_most_of_the_ramp() {
        assert_eq!(position(0.1), Some(0.0));
        assert_eq!(position(NEAR_M), Some(0.0));
        assert_eq!(position(FAR_M), Some(1.0));
        assert_eq!(position(50.0), Some(1.0));
        assert_eq!(position(0.0), None);
        assert_eq!(position(f32::NAN), None);
        // 1–8 m, where the ground the camera sees lies, takes most of the ramp.
        let one = position(1.0).unwrap_or(0.0);
        assert!(one > 0.35 && one < 0.38, "{one}");
        assert_eq!(colour(0.0), STOPS[0]);
        assert_eq!(colour(1.0), STOPS[6]);
    }
}
