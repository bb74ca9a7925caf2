//! The waypoints of `/mission/set_waypoints`: `{waypoints: [{lat_deg, lon_deg}]}`, or GeoJSON.
//!
//! The rule, the same as the console's (web/src/waypoints/formats.ts): the Point and
//! MultiPoint features are the waypoints; only when there are none are the vertices of the
//! LineStrings the waypoints. So `/mission/geojson` (the waypoints as Points plus the driven
//! track as a LineString) sets the same waypoints again, not the track. Both parsers run the
//! shared cases of `web/test/fixtures/geojson_waypoints_cases.json`.

use nav::geo::LatLonAlt;
use serde_json::Value;

/// The most waypoints a mission takes.
pub const MAX_WAYPOINTS: usize = 200;

/// The positions found in a GeoJSON value, by kind.
#[derive(Debug, Default)]
struct Found<'a> {
    points: Vec<&'a Value>,
    line_vertices: Vec<&'a Value>,
}

/// Parses the request of `/mission/set_waypoints`; the error names the waypoint or the part of
/// the GeoJSON that is wrong.
pub fn parse_waypoints(req: &Value) -> Result<Vec<LatLonAlt>, String> {
    let bad = |i: usize, what: &str| format!("/mission/set_waypoints: waypoint {i}: {what}");
    let mut out = Vec::new();
    if let Some(list) = req.get("waypoints") {
        let list = list
            .as_array()
            .ok_or("/mission/set_waypoints: `waypoints` must be a list")?;
        for (i, w) in list.iter().enumerate() {
            let lat = w.get("lat_deg").and_then(Value::as_f64);
            let lon = w.get("lon_deg").and_then(Value::as_f64);
            let (Some(lat), Some(lon)) = (lat, lon) else {
                return Err(bad(i, "needs numbers lat_deg and lon_deg"));
            };
            out.push(LatLonAlt::new(lat, lon, 0.0).map_err(|e| bad(i, &e.to_string()))?);
        }
    } else {
        let mut found = Found::default();
        collect(req, &mut found)?;
        let positions = if found.points.is_empty() {
            found.line_vertices
        } else {
            found.points
        };
        for (i, c) in positions.iter().enumerate() {
            let lon = c.get(0).and_then(Value::as_f64);
            let lat = c.get(1).and_then(Value::as_f64);
            let (Some(lat), Some(lon)) = (lat, lon) else {
                return Err(bad(i, "a GeoJSON position must be [lon, lat]"));
            };
            out.push(LatLonAlt::new(lat, lon, 0.0).map_err(|e| bad(i, &e.to_string()))?);
        }
    }
    if out.is_empty() || out.len() > MAX_WAYPOINTS {
        return Err(format!(
            "/mission/set_waypoints: expected 1–{MAX_WAYPOINTS} waypoints, got {}",
            out.len()
        ));
    }
    Ok(out)
}

fn coordinates<'a>(v: &'a Value, ty: &str) -> Result<&'a Vec<Value>, String> {
    v.get("coordinates")
        .and_then(Value::as_array)
        .ok_or_else(|| format!("/mission/set_waypoints: {ty} without coordinates"))
}

fn collect<'a>(v: &'a Value, out: &mut Found<'a>) -> Result<(), String> {
    let ty = v.get("type").and_then(Value::as_str).unwrap_or("");
    match ty {
        "FeatureCollection" => {
            let fs = v
                .get("features")
                .and_then(Value::as_array)
                .ok_or("/mission/set_waypoints: FeatureCollection without features")?;
            for f in fs {
                collect(f, out)?;
            }
        }
        "Feature" => collect(
            v.get("geometry")
                .ok_or("/mission/set_waypoints: Feature without geometry")?,
            out,
        )?,
        "Point" => out
            .points
            .push(v.get("coordinates").unwrap_or(&Value::Null)),
        "MultiPoint" => out.points.extend(coordinates(v, ty)?.iter()),
        "LineString" => out.line_vertices.extend(coordinates(v, ty)?.iter()),
        other => {
            return Err(format!(
                "/mission/set_waypoints: expected {{waypoints: [...]}} or GeoJSON \
                 (FeatureCollection, Feature, Point, MultiPoint, LineString), got type {other:?}"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shared_cases_parse_as_the_console_parses_them() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../web/test/fixtures/geojson_waypoints_cases.json"
        );
        let text = std::fs::read_to_string(path).unwrap_or_default();
        let cases: Vec<Value> = serde_json::from_str(&text).unwrap_or_default();
        assert!(cases.len() >= 5, "no cases in {path}");
        for c in &cases {
            let name = c["name"].as_str().unwrap_or("?");
            let got = parse_waypoints(&c["input"]).map(|w| w.len());
            if c["error"].as_bool() == Some(true) {
                assert!(got.is_err(), "{name}: expected an error, got {got:?}");
            } else {
                assert_eq!(got.ok(), c["count"].as_u64().map(|n| n as usize), "{name}");
            }
        }
    }
}
