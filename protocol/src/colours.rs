//! The colours the console and the report share, so that a map, a track and an event look the
//! same in the browser and in a report opened offline: the traversability ramp, the map-error
//! scale and the event kinds. The console reads them from the contract (`colours`); the report
//! calls these functions.

/// The traversability ramp (viridis-like), 0 blocked → 1 free, evenly spaced stops.
pub const TRAVERSABILITY: [[u8; 3]; 5] = [
    [68, 1, 84],
    [59, 82, 139],
    [33, 145, 140],
    [94, 201, 98],
    [253, 231, 37],
];

/// The absolute error drawn as fully wrong (red); errors beyond it are drawn as it.
pub const ERROR_FULL_SCALE: f64 = 0.5;

/// The error scale's stops from no error to [`ERROR_FULL_SCALE`]: green, amber, red.
pub const ERROR: [[u8; 3]; 3] = [[60, 200, 60], [255, 200, 60], [255, 40, 60]];

/// Each event kind's colour (`#rrggbb`); a kind not listed gets [`EVENT_DEFAULT`].
pub const EVENTS: &[(&str, &str)] = &[
    ("waypoint", "#06d6a0"),
    ("stop", "#ef476f"),
    ("estop", "#ef476f"),
    ("collision", "#ff9f1c"),
    ("fault", "#ff9f1c"),
    ("parameter", "#8ecae6"),
    ("lease", "#c77dff"),
    ("takeover", "#c77dff"),
    ("perception", "#ffd166"),
    ("mission", "#e0e0e0"),
];

/// The colour of an event kind that [`EVENTS`] does not list.
pub const EVENT_DEFAULT: &str = "#e0e0e0";

/// `stops` at `t` ∈ [0, 1] (evenly spaced, linear between them); not finite reads as 0.
pub fn interpolate(stops: &[[u8; 3]], t: f64) -> [u8; 3] {
    let Some(last) = stops.len().checked_sub(1).filter(|&n| n > 0) else {
        return stops.first().copied().unwrap_or([0, 0, 0]);
    };
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * last as f64;
    let i = (x.floor() as usize).min(last - 1);
    let f = x - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    std::array::from_fn(|k| {
        (f64::from(a[k]) + (f64::from(b[k]) - f64::from(a[k])) * f).round() as u8
    })
}

/// The traversability ramp's colour at `t`.
pub fn traversability(t: f64) -> [u8; 3] {
    interpolate(&TRAVERSABILITY, t)
}

/// The error scale's colour for the error `e` (its sign ignored).
pub fn error(e: f64) -> [u8; 3] {
    interpolate(&ERROR, e.abs() / ERROR_FULL_SCALE)
}

/// The colour of event kind `kind`.
pub fn event(kind: &str) -> &'static str {
    EVENTS
        .iter()
        .find(|(k, _)| *k == kind)
        .map_or(EVENT_DEFAULT, |(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scales_end_at_their_stops_and_events_fall_back() {
        assert_eq!(traversability(0.0), TRAVERSABILITY[0]);
        assert_eq!(traversability(1.0), TRAVERSABILITY[4]);
        assert_eq!(traversability(f64::NAN), TRAVERSABILITY[0]);
        assert_eq!(error(0.0), ERROR[0]);
        assert_eq!(error(-0.25), ERROR[1]);
        assert_eq!(error(3.0), ERROR[2]);
        assert_eq!(event("waypoint"), "#06d6a0");
        assert_eq!(event("something new"), EVENT_DEFAULT);
        assert_eq!(interpolate(&[], 0.5), [0, 0, 0]);
        assert_eq!(interpolate(&[[1, 2, 3]], 0.5), [1, 2, 3]);
    }
}
