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

/// Property tests with a fixed case budget (`PROPTEST_CASES` raises it): no request, GeoJSON
/// of any shape or any text, makes the parser panic; it returns 1–200 valid waypoints or an
/// error that starts with the service's name.
#[cfg(test)]
mod fuzz {
    use proptest::prelude::*;
    use serde_json::{Value, json};

    use super::{MAX_WAYPOINTS, parse_waypoints};

    fn budget(default: u32) -> u32 {
        std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    }

    fn position() -> impl Strategy<Value = Value> {
        prop_oneof![
            4 => (-180.0..180.0_f64, -90.0..90.0_f64).prop_map(|(lon, lat)| json!([lon, lat])),
            1 => prop::collection::vec(any::<f64>().prop_map(|x| json!(x)), 0..4).prop_map(Value::Array),
            1 => Just(json!("40,-88")),
            1 => Just(Value::Null),
        ]
    }

    /// GeoJSON-like values: the known types with the fields they read, nested a few levels.
    fn geojson() -> impl Strategy<Value = Value> {
        let ty = prop::sample::select(vec![
            "Point",
            "MultiPoint",
            "LineString",
            "Polygon",
            "",
            "point",
        ]);
        let geometry = (ty, prop::collection::vec(position(), 0..5), position()).prop_map(
            |(ty, list, one)| match ty {
                "Point" => json!({"type": ty, "coordinates": one}),
                _ => json!({"type": ty, "coordinates": list}),
            },
        );
        geometry.prop_recursive(4, 32, 4, |inner| {
            prop_oneof![
                inner
                    .clone()
                    .prop_map(|g| json!({"type": "Feature", "geometry": g})),
                Just(json!({"type": "Feature"})),
                prop::collection::vec(inner, 0..4)
                    .prop_map(|fs| json!({"type": "FeatureCollection", "features": fs})),
                Just(json!({"type": "FeatureCollection", "features": 3})),
            ]
        })
    }

    /// `{waypoints: [...]}` with entries of any shape.
    fn listed() -> impl Strategy<Value = Value> {
        let entry = prop_oneof![
            (-100.0..100.0_f64, -200.0..200.0_f64)
                .prop_map(|(lat, lon)| json!({"lat_deg": lat, "lon_deg": lon})),
            any::<f64>().prop_map(|x| json!({"lat_deg": x, "lon_deg": x})),
            Just(json!({"lat_deg": "40"})),
            Just(json!([40.0, -88.0])),
        ];
        prop_oneof![
            prop::collection::vec(entry, 0..8).prop_map(|w| json!({"waypoints": w})),
            Just(json!({"waypoints": {}})),
        ]
    }

    fn check(req: &Value) {
        match parse_waypoints(req) {
            Ok(w) => {
                assert!((1..=MAX_WAYPOINTS).contains(&w.len()), "{}", w.len());
                assert!(
                    w.iter()
                        .all(|p| p.lat_deg.is_finite() && p.lon_deg.is_finite())
                );
            }
            Err(e) => assert!(e.starts_with("/mission/set_waypoints"), "{e}"),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: budget(256), ..ProptestConfig::default() })]

        #[test]
        fn no_geojson_panics(v in geojson()) {
            check(&v);
        }

        #[test]
        fn no_waypoint_list_panics(v in listed()) {
            check(&v);
        }

        #[test]
        fn no_text_panics(text in ".{0,120}") {
            if let Ok(v) = serde_json::from_str::<Value>(&text) {
                check(&v);
            }
        }
    }

    #[test]
    fn the_deepest_json_the_wire_allows_is_refused_not_overflowed() {
        // serde_json stops at 128 levels; the parser recurses once per level.
        let mut text = String::from(r#"{"type":"Point","coordinates":[-88.0,40.0]}"#);
        for _ in 0..60 {
            text = format!(r#"{{"type":"Feature","geometry":{text}}}"#);
        }
        let v: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        assert_eq!(parse_waypoints(&v).map(|w| w.len()), Ok(1));
    }
}
