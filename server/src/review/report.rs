//! The mission report: one self-contained HTML page (no script, no link outside it, so it opens
//! offline in any browser) or JSON for scripts, of one story or two side by side.

use std::fmt::Write as _;

use serde_json::{Value, json};

use super::svg::{TrackColour, error_map, esc, histogram, plot, track_map};
use super::{SERIES, Story};

/// Plot width, px.
const PLOT_W: f64 = 760.0;
/// Buckets per plot: about one per two pixels.
const BUCKETS: usize = 380;
/// The two stories' colours in a comparison.
const PAIR: [&str; 2] = ["#4cc9f0", "#f72585"];

const STYLE: &str = "body{font:14px system-ui,sans-serif;background:#0e1114;color:#e6e6e6;margin:24px;max-width:1100px}\
h1{font-size:22px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #333}\
table{border-collapse:collapse;margin:8px 0}td,th{padding:3px 10px;border-bottom:1px solid #2a2f36;text-align:left}\
th{color:#9aa}td.n{text-align:right;font-variant-numeric:tabular-nums}.bad{color:#ef476f}.good{color:#06d6a0}\
.missing{background:#3a2a12;padding:8px 12px;border-radius:6px}svg{display:block;margin:6px 0}\
.side{display:flex;gap:24px;flex-wrap:wrap}.legend span{display:inline-block;width:12px;height:12px;margin:0 4px 0 12px;vertical-align:middle}\
.track{display:none}#track-mu:checked~.track-mu,#track-nu:checked~.track-nu,#track-speed:checked~.track-speed{display:block}";

fn clock(s: f64) -> String {
    let s = s.max(0.0);
    format!("{}:{:04.1}", (s / 60.0).floor() as u64, s % 60.0)
}

/// The track coloured by μ, ν and speed: three maps and a choice between them made with radio
/// buttons and CSS alone, so the page still needs no script.
fn track_maps(s: &Story) -> String {
    let choices = [
        ("mu", "the estimator's μ", TrackColour::Mu),
        ("nu", "the estimator's ν", TrackColour::Nu),
        ("speed", "speed (0–1 m/s)", TrackColour::Speed),
    ];
    let mut out = String::from("<div class=\"tracks\">");
    for (i, (key, label, _)) in choices.iter().enumerate() {
        let checked = if i == 0 { " checked" } else { "" };
        let _ = write!(
            out,
            "<input type=\"radio\" name=\"track-by\" id=\"track-{key}\"{checked}><label for=\"track-{key}\">coloured by {label}</label> "
        );
    }
    for (key, _, colour) in choices {
        let _ = write!(
            out,
            "<div class=\"track track-{key}\">{}</div>",
            track_map(&[(s, colour)], 760.0, 520.0)
        );
    }
    out.push_str("</div>");
    out
}

/// The summary's rows: (label, value as text, value as a number for differences).
fn summary_rows(s: &Story) -> Vec<(&'static str, String, Option<f64>)> {
    let m = &s.summary;
    vec![
        (
            "success",
            if m.success {
                "yes".into()
            } else {
                format!("no ({})", m.final_state)
            },
            None,
        ),
        (
            "waypoints reached",
            format!("{} of {}", m.waypoints_reached, m.waypoints_total),
            Some(m.waypoints_reached as f64),
        ),
        ("duration", clock(m.duration_s), Some(m.duration_s)),
        (
            "distance (m)",
            format!("{:.1}", m.distance_m),
            Some(m.distance_m),
        ),
        (
            "mean speed (m/s)",
            format!("{:.3}", m.mean_speed_mps),
            Some(m.mean_speed_mps),
        ),
        (
            "moving speed (m/s)",
            format!("{:.3}", m.moving_speed_mps),
            Some(m.moving_speed_mps),
        ),
        (
            "time moving (s)",
            format!("{:.1}", m.moving_s),
            Some(m.moving_s),
        ),
        (
            "time stopped (s)",
            format!("{:.1}", m.stopped_s),
            Some(m.stopped_s),
        ),
        (
            "interventions",
            m.interventions.to_string(),
            Some(m.interventions as f64),
        ),
        (
            "collisions",
            m.collisions.to_string(),
            Some(f64::from(m.collisions)),
        ),
        ("labels", m.labels.to_string(), Some(m.labels as f64)),
    ]
}

fn head(title: &str) -> String {
    format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width,initial-scale=1\"><title>{}</title><style>{STYLE}</style></head><body>",
        esc(title)
    )
}

fn session_line(s: &Story) -> String {
    let get = |k: &str| s.session.get(k).cloned().unwrap_or_else(|| "?".into());
    format!(
        "{} · robot {} · perception {} · seed {} · {} · started {} · wayfaster {}<br>model: {}",
        esc(&get("scenario")),
        esc(&get("robot")),
        esc(&get("perception")),
        esc(&get("seed")),
        esc(&get("mode")),
        esc(&get("start_utc")),
        esc(&get("version")),
        esc(&get("model"))
    )
}

fn missing_block(s: &Story) -> String {
    if s.missing.is_empty() {
        return String::new();
    }
    let items: String = s
        .missing
        .iter()
        .map(|m| format!("<li>{}</li>", esc(m)))
        .collect();
    format!(
        "<div class=\"missing\"><b>Missing from {}:</b><ul>{items}</ul></div>",
        esc(&s.name)
    )
}

fn legs_table(s: &Story) -> String {
    let mut t = String::from(
        "<table><tr><th>mission</th><th>leg</th><th>result</th><th>from</th><th>to</th><th>distance (m)</th><th>duration (s)</th><th>mean speed (m/s)</th><th>stops</th><th>collisions</th></tr>",
    );
    for l in &s.legs {
        let _ = write!(
            t,
            "<tr><td class=\"n\">{}</td><td>→ {}</td><td class=\"{}\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{:.1}</td><td class=\"n\">{:.1}</td><td class=\"n\">{:.3}</td><td class=\"n\">{}</td><td class=\"n\">{}</td></tr>",
            l.mission,
            l.waypoint,
            if l.reached { "good" } else { "bad" },
            if l.reached { "reached" } else { "not reached" },
            clock(l.start_s),
            clock(l.end_s),
            l.distance_m,
            l.duration_s,
            l.mean_speed_mps,
            l.stops,
            l.collisions
        );
    }
    if s.legs.is_empty() {
        t.push_str("<tr><td colspan=\"10\">no mission legs</td></tr>");
    }
    t.push_str("</table>");
    t
}

fn stopped_table(s: &Story) -> String {
    let mut rows: Vec<(&String, &f64)> = s.summary.stopped_by_reason_s.iter().collect();
    rows.sort_by(|a, b| b.1.total_cmp(a.1));
    let mut t = String::from("<table><tr><th>standing because</th><th>seconds</th></tr>");
    for (why, secs) in rows {
        let _ = write!(
            t,
            "<tr><td>{}</td><td class=\"n\">{secs:.1}</td></tr>",
            esc(why)
        );
    }
    t.push_str("</table>");
    t
}

fn events_table(s: &Story) -> String {
    let mut t = String::from(
        "<table><tr><th>time</th><th>kind</th><th>what</th><th>where (E, N m)</th></tr>",
    );
    for e in &s.events {
        let at = match (e.x_m, e.y_m) {
            (Some(x), Some(y)) => format!("{x:.1}, {y:.1}"),
            _ => String::new(),
        };
        let _ = write!(
            t,
            "<tr><td class=\"n\">{}</td><td>{}</td><td>{}</td><td class=\"n\">{at}</td></tr>",
            clock(e.t_s),
            e.kind,
            esc(&e.text)
        );
    }
    t.push_str("</table>");
    t
}

fn parameters_table(s: &Story) -> String {
    let mut t =
        String::from("<table><tr><th>time</th><th>parameter</th><th>old</th><th>new</th></tr>");
    for (k, v) in &s.initial_parameters {
        let _ = write!(
            t,
            "<tr><td>start</td><td>{}</td><td></td><td>{}</td></tr>",
            esc(k),
            esc(v)
        );
    }
    for p in &s.parameters {
        let _ = write!(
            t,
            "<tr><td class=\"n\">{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            clock(p.t_s),
            esc(&p.name),
            esc(p.old.as_deref().unwrap_or("")),
            esc(&p.new)
        );
    }
    t.push_str("</table>");
    t
}

fn plots(stories: &[(&Story, &str)]) -> String {
    let end = stories
        .iter()
        .map(|(s, _)| s.summary.duration_s)
        .fold(0.0, f64::max)
        .max(1e-9);
    let mut out = String::new();
    for spec in SERIES {
        let decimated: Vec<(super::Decimated, &str)> = stories
            .iter()
            .filter_map(|(s, c)| Some((s.series.get(spec.key)?.decimated(0.0, end, BUCKETS), *c)))
            .collect();
        if decimated.is_empty() {
            continue;
        }
        let lines: Vec<(&super::Decimated, &str)> =
            decimated.iter().map(|(d, c)| (d, *c)).collect();
        let events = if stories.len() == 1 {
            &stories[0].0.events[..]
        } else {
            &[]
        };
        out.push_str(&plot(
            spec.label,
            spec.unit,
            &lines,
            events,
            (0.0, end),
            PLOT_W,
        ));
    }
    out
}

/// Where the map was wrong: the figures, the places and the histograms.
fn map_error_section(s: &Story) -> String {
    let Some(m) = &s.map_errors else {
        return String::new();
    };
    let opt = |v: Option<f64>| v.map_or_else(|| "—".to_owned(), |x| format!("{x:.3}"));
    let mut out = format!(
        "<h2>Where the map was wrong</h2><p>The map's μ and ν at each labelled place, from the newest map made at least {:.1} s before the robot got there, against the label the estimator found there ({} of {} labels predicted).</p>\
         <table><tr><th></th><th>μ</th><th>ν</th></tr>\
         <tr><th>MAE against the labels</th><td class=\"n\">{:.3}</td><td class=\"n\">{:.3}</td></tr>\
         <tr><th>bias (map − label)</th><td class=\"n\">{:+.3}</td><td class=\"n\">{:+.3}</td></tr>\
         <tr><th>MAE against the truth (sim)</th><td class=\"n\">{}</td><td class=\"n\">{}</td></tr></table>",
        m.lead_s,
        m.matched,
        m.labels,
        m.mae_mu,
        m.mae_nu,
        m.bias_mu,
        m.bias_nu,
        opt(m.true_mae_mu),
        opt(m.true_mae_nu)
    );
    out.push_str("<p>Each labelled place by the map's μ error (green right, amber 0.25 off, red 0.5 or more):</p>");
    out.push_str(&error_map(s, 760.0, 420.0));
    out.push_str("<div class=\"side\">");
    out.push_str(&histogram("map μ − label μ", &m.histogram_mu, "#ffd166"));
    out.push_str(&histogram("map ν − label ν", &m.histogram_nu, "#06d6a0"));
    out.push_str("</div>");
    out
}

/// The report of one recording.
pub fn html(s: &Story) -> String {
    let mut out = head(&format!("Mission report: {}", s.name));
    let _ = write!(
        out,
        "<h1>Mission report: {}</h1><p>{}</p>",
        esc(&s.name),
        session_line(s)
    );
    out.push_str(&missing_block(s));
    out.push_str("<h2>Summary</h2><table>");
    for (k, v, _) in summary_rows(s) {
        let _ = write!(out, "<tr><th>{k}</th><td class=\"n\">{}</td></tr>", esc(&v));
    }
    out.push_str("</table>");
    out.push_str(&stopped_table(s));
    out.push_str("<h2>Legs</h2>");
    out.push_str(&legs_table(s));
    out.push_str("<h2>Track (dots are events)</h2>");
    out.push_str(&track_maps(s));
    out.push_str("<h2>Timeline (min–max per bucket; vertical ticks are events)</h2>");
    out.push_str(&plots(&[(s, PAIR[0])]));
    out.push_str(&map_error_section(s));
    out.push_str("<h2>Events</h2>");
    out.push_str(&events_table(s));
    out.push_str("<h2>Parameters</h2>");
    out.push_str(&parameters_table(s));
    out.push_str("</body></html>\n");
    out
}

/// Two recordings side by side: both tracks on one map, the summaries with their difference
/// (B − A), and the plots on one time axis.
pub fn compare_html(a: &Story, b: &Story) -> String {
    let mut out = head(&format!("Comparison: {} vs {}", a.name, b.name));
    let _ = write!(
        out,
        "<h1>Comparison</h1><p class=\"legend\"><span style=\"background:{}\"></span>A: {} — {}<br><span style=\"background:{}\"></span>B: {} — {}</p>",
        PAIR[0],
        esc(&a.name),
        session_line(a),
        PAIR[1],
        esc(&b.name),
        session_line(b)
    );
    out.push_str(&missing_block(a));
    out.push_str(&missing_block(b));
    out.push_str("<h2>Summary</h2><table><tr><th></th><th>A</th><th>B</th><th>B − A</th></tr>");
    for ((k, va, na), (_, vb, nb)) in summary_rows(a).into_iter().zip(summary_rows(b)) {
        let diff = match (na, nb) {
            (Some(x), Some(y)) => format!("{:+.3}", y - x),
            _ => String::new(),
        };
        let _ = write!(
            out,
            "<tr><th>{k}</th><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{diff}</td></tr>",
            esc(&va),
            esc(&vb)
        );
    }
    out.push_str("</table><h2>Legs</h2><div class=\"side\"><div><b>A</b>");
    out.push_str(&legs_table(a));
    out.push_str("</div><div><b>B</b>");
    out.push_str(&legs_table(b));
    out.push_str("</div></div><h2>Tracks</h2>");
    out.push_str(&track_map(
        &[
            (a, TrackColour::Solid(PAIR[0])),
            (b, TrackColour::Solid(PAIR[1])),
        ],
        760.0,
        520.0,
    ));
    out.push_str("<h2>Timeline (A blue, B pink)</h2>");
    out.push_str(&plots(&[(a, PAIR[0]), (b, PAIR[1])]));
    out.push_str("</body></html>\n");
    out
}

/// The report as JSON: the summary, legs, events, parameters, session and what is missing.
pub fn json(s: &Story) -> Value {
    json!({
        "name": s.name,
        "session": s.session,
        "complete": s.complete,
        "summary": s.summary,
        "legs": s.legs,
        "events": s.events,
        "initial_parameters": s.initial_parameters,
        "parameters": s.parameters,
        "missing": s.missing,
        "map_errors": s.map_errors.as_ref().map(|m| json!({"labels": m.labels, "matched": m.matched,
            "lead_s": m.lead_s, "mae_mu": m.mae_mu, "mae_nu": m.mae_nu, "bias_mu": m.bias_mu,
            "bias_nu": m.bias_nu, "true_mae_mu": m.true_mae_mu, "true_mae_nu": m.true_mae_nu,
            "histogram_mu": m.histogram_mu, "histogram_nu": m.histogram_nu})),
        "series_samples": s.series.iter().map(|(k, v)| (k.to_string(), v.t_s.len())).collect::<std::collections::BTreeMap<_, _>>(),
    })
}
