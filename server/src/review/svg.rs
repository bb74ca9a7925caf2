//! Inline SVG pictures for the report: the driven track on a map and the timeline's plots.
//! Plain strings, so the HTML needs no script and opens offline.

use std::fmt::Write as _;

use super::{Decimated, Event, Story};

/// Escapes text for HTML and SVG.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// CSS for a colour.
fn css([r, g, b]: [u8; 3]) -> String {
    format!("rgb({r},{g},{b})")
}

/// The traversability ramp the console's maps use (0 blocked → 1 free), as CSS.
pub fn ramp(t: f64) -> String {
    css(protocol::colours::traversability(t))
}

/// The colour of an event's marker.
pub fn event_colour(kind: &str) -> &'static str {
    protocol::colours::event(kind)
}

/// The most track points a map draws: about two per pixel of its width.
const MAP_POINTS: usize = 1500;

/// What a track is coloured by.
#[derive(Clone, Copy)]
pub enum TrackColour<'a> {
    /// The estimator's μ along the track.
    Mu,
    /// The estimator's ν along the track.
    Nu,
    /// The speed along the track, on the same ramp over 0–1 m/s (as the console).
    Speed,
    /// One colour per story.
    Solid(&'a str),
}

/// The tracks of `stories` on one map (equal scale on both axes, north up), with their
/// waypoints and, for a single story, its events.
pub fn track_map(stories: &[(&Story, TrackColour<'_>)], width: f64, height: f64) -> String {
    let mut xs: Vec<f64> = Vec::new();
    let mut ys: Vec<f64> = Vec::new();
    for (s, _) in stories {
        xs.extend(s.track.iter().map(|p| p.x_m));
        ys.extend(s.track.iter().map(|p| p.y_m));
        xs.extend(s.waypoints.iter().map(|w| w[0]));
        ys.extend(s.waypoints.iter().map(|w| w[1]));
    }
    let mut out = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" width="{width}" height="{height}" class="map"><rect width="100%" height="100%" fill="#15191e"/>"##
    );
    if xs.is_empty() {
        out.push_str(r##"<text x="12" y="24" fill="#aaa">no track</text></svg>"##);
        return out;
    }
    let (x0, x1) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let (y0, y1) = (
        ys.iter().copied().fold(f64::INFINITY, f64::min),
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let margin = 24.0;
    let k = ((width - 2.0 * margin) / (x1 - x0).max(1.0))
        .min((height - 2.0 * margin) / (y1 - y0).max(1.0));
    let cx = width / 2.0 - (x0 + x1) / 2.0 * k;
    let cy = height / 2.0 + (y0 + y1) / 2.0 * k;
    let at = |x: f64, y: f64| (cx + x * k, cy - y * k);
    // A 10 m scale bar.
    let bar = 10.0 * k;
    let _ = write!(
        out,
        r##"<line x1="{m}" y1="{y}" x2="{x2}" y2="{y}" stroke="#ccc" stroke-width="2"/><text x="{m}" y="{ty}" fill="#ccc" font-size="11">10 m</text>"##,
        m = margin,
        y = height - 10.0,
        x2 = margin + bar,
        ty = height - 14.0
    );
    for (s, colour) in stories {
        let track = s.track_points(MAP_POINTS);
        match colour {
            TrackColour::Mu | TrackColour::Nu | TrackColour::Speed => {
                for w in track.windows(2) {
                    let (a, b) = (at(w[0].x_m, w[0].y_m), at(w[1].x_m, w[1].y_m));
                    let value = match colour {
                        TrackColour::Nu => w[1].nu,
                        TrackColour::Speed => Some(w[1].speed_mps.clamp(0.0, 1.0)),
                        _ => w[1].mu,
                    };
                    let c = value.map_or_else(|| "#888".to_owned(), ramp);
                    let _ = write!(
                        out,
                        r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{c}" stroke-width="3" stroke-linecap="round"/>"#,
                        a.0, a.1, b.0, b.1
                    );
                }
            }
            TrackColour::Solid(c) => {
                let pts: Vec<String> = track
                    .iter()
                    .map(|p| {
                        let (x, y) = at(p.x_m, p.y_m);
                        format!("{x:.1},{y:.1}")
                    })
                    .collect();
                let _ = write!(
                    out,
                    r#"<polyline points="{}" fill="none" stroke="{c}" stroke-width="2.5" stroke-opacity="0.85"/>"#,
                    pts.join(" ")
                );
            }
        }
        // A lap route repeats its waypoints: each place is drawn once, with its first number.
        let mut drawn: Vec<[f64; 2]> = Vec::new();
        for (i, w) in s.waypoints.iter().enumerate() {
            if drawn.iter().any(|d| (d[0] - w[0]).hypot(d[1] - w[1]) < 0.1) {
                continue;
            }
            drawn.push(*w);
            let (x, y) = at(w[0], w[1]);
            let _ = write!(
                out,
                r##"<circle cx="{x:.1}" cy="{y:.1}" r="9" fill="#1b263b" stroke="#fff"/><text x="{x:.1}" y="{ty:.1}" fill="#fff" font-size="11" text-anchor="middle">{n}</text>"##,
                ty = y + 4.0,
                n = i + 1
            );
        }
    }
    if let [(s, _)] = stories {
        for e in &s.events {
            if let (Some(x), Some(y)) = (e.x_m, e.y_m) {
                let (px, py) = at(x, y);
                let _ = write!(
                    out,
                    r##"<circle cx="{px:.1}" cy="{py:.1}" r="4" fill="{c}" stroke="#000" stroke-width="0.5"><title>{t:.1} s · {text}</title></circle>"##,
                    c = event_colour(e.kind),
                    t = e.t_s,
                    text = esc(&e.text)
                );
            }
        }
    }
    out.push_str("</svg>");
    out
}

/// One plot: each series as its min–max band over `[x0, x1]`, with the events as ticks.
pub fn plot(
    title: &str,
    unit: &str,
    lines: &[(&Decimated, &str)],
    events: &[Event],
    x: (f64, f64),
    width: f64,
) -> String {
    let height = 110.0;
    let (left, right, top, bottom) = (56.0, 8.0, 18.0, 18.0);
    let values = lines.iter().flat_map(|(d, _)| d.min.iter().chain(&d.max));
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
        (a.min(v), b.max(v))
    });
    let mut out = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" width="{width}" height="{height}" class="plot"><rect width="100%" height="100%" fill="#15191e"/><text x="{left}" y="12" fill="#ddd" font-size="11">{t}{u}</text>"##,
        t = esc(title),
        u = if unit.is_empty() {
            String::new()
        } else {
            format!(" ({})", esc(unit))
        }
    );
    if !lo.is_finite() || x.1 <= x.0 {
        out.push_str(r##"<text x="60" y="60" fill="#888" font-size="11">no data</text></svg>"##);
        return out;
    }
    let (lo, hi) = if hi - lo < 1e-9 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    };
    let sx = |t: f64| left + (t - x.0) / (x.1 - x.0) * (width - left - right);
    let sy = |v: f64| top + (hi - v) / (hi - lo) * (height - top - bottom);
    for (v, anchor) in [(hi, top + 4.0), (lo, height - bottom)] {
        let _ = write!(
            out,
            r##"<text x="{x}" y="{anchor}" fill="#999" font-size="10" text-anchor="end">{v:.3}</text>"##,
            x = left - 4.0
        );
    }
    let _ = write!(
        out,
        r##"<text x="{left}" y="{y}" fill="#999" font-size="10">{a:.0}</text><text x="{r}" y="{y}" fill="#999" font-size="10" text-anchor="end">{b:.0}</text>"##,
        y = height - 4.0,
        r = width - right,
        a = x.0,
        b = x.1
    );
    for e in events {
        let px = sx(e.t_s);
        let _ = write!(
            out,
            r#"<line x1="{px:.1}" y1="{top}" x2="{px:.1}" y2="{b}" stroke="{c}" stroke-opacity="0.45"><title>{t:.1} s · {text}</title></line>"#,
            b = height - bottom,
            c = event_colour(e.kind),
            t = e.t_s,
            text = esc(&e.text)
        );
    }
    for (d, colour) in lines {
        let upper: Vec<String> = d
            .t_s
            .iter()
            .zip(&d.max)
            .map(|(t, v)| format!("{:.1},{:.1}", sx(*t), sy(*v)))
            .collect();
        let lower: Vec<String> = d
            .t_s
            .iter()
            .zip(&d.min)
            .rev()
            .map(|(t, v)| format!("{:.1},{:.1}", sx(*t), sy(*v)))
            .collect();
        let _ = write!(
            out,
            r#"<polygon points="{} {}" fill="{colour}" fill-opacity="0.35" stroke="{colour}" stroke-width="1"/>"#,
            upper.join(" "),
            lower.join(" ")
        );
    }
    out.push_str("</svg>");
    out
}

/// A colour for an absolute error: green at 0, amber at half the scale's end, red from its end
/// on (`protocol::colours`).
pub fn error_colour(e: f64) -> String {
    css(protocol::colours::error(e))
}

/// The labelled places on the track, each coloured by the map's μ error there.
pub fn error_map(s: &Story, width: f64, height: f64) -> String {
    let Some(m) = &s.map_errors else {
        return String::new();
    };
    let xs = s
        .track
        .iter()
        .map(|p| p.x_m)
        .chain(m.points.iter().map(|p| p.x_m));
    let ys = s
        .track
        .iter()
        .map(|p| p.y_m)
        .chain(m.points.iter().map(|p| p.y_m));
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let (y0, y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let margin = 24.0;
    let k = ((width - 2.0 * margin) / (x1 - x0).max(1.0))
        .min((height - 2.0 * margin) / (y1 - y0).max(1.0));
    let cx = width / 2.0 - (x0 + x1) / 2.0 * k;
    let cy = height / 2.0 + (y0 + y1) / 2.0 * k;
    let mut out = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" width="{width}" height="{height}" class="errmap"><rect width="100%" height="100%" fill="#15191e"/>"##
    );
    let pts: Vec<String> = s
        .track
        .iter()
        .map(|p| format!("{:.1},{:.1}", cx + p.x_m * k, cy - p.y_m * k))
        .collect();
    let _ = write!(
        out,
        r##"<polyline points="{}" fill="none" stroke="#555" stroke-width="1.5"/>"##,
        pts.join(" ")
    );
    for p in &m.points {
        let e = p.predicted_mu - p.label_mu;
        let _ = write!(
            out,
            r#"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="{}"><title>{:.1} s: map μ {:.2}, label μ {:.2}</title></circle>"#,
            cx + p.x_m * k,
            cy - p.y_m * k,
            error_colour(e),
            p.t_s,
            p.predicted_mu,
            p.label_mu
        );
    }
    out.push_str("</svg>");
    out
}

/// Counts over [−1, 1] as bars.
pub fn histogram(title: &str, counts: &[usize], colour: &str) -> String {
    let (w, h) = (360.0, 140.0);
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let bw = (w - 20.0) / counts.len().max(1) as f64;
    let mut out = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {h}" width="{w}" height="{h}" class="hist"><rect width="100%" height="100%" fill="#15191e"/><text x="10" y="14" fill="#ddd" font-size="11">{}</text>"##,
        esc(title)
    );
    for (i, &c) in counts.iter().enumerate() {
        let bh = (c as f64 / max) * (h - 40.0);
        let _ = write!(
            out,
            r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{bh:.1}" fill="{colour}"><title>{c}</title></rect>"#,
            10.0 + i as f64 * bw,
            h - 20.0 - bh,
            bw - 1.0
        );
    }
    let _ = write!(
        out,
        r##"<text x="10" y="{y}" fill="#999" font-size="10">−1</text><text x="{m}" y="{y}" fill="#999" font-size="10" text-anchor="middle">0</text><text x="{r}" y="{y}" fill="#999" font-size="10" text-anchor="end">+1</text></svg>"##,
        y = h - 6.0,
        m = w / 2.0,
        r = w - 10.0
    );
    out
}
