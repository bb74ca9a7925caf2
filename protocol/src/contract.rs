//! The derived copies of the contract: the JSON the console reads (`web/src/protocol.json`)
//! and the tables of docs/protocol.md. Tests check that both files hold what these functions
//! make; `WAYFASTER_BLESS=1 cargo test -p protocol` rewrites them.

use serde_json::{Map, Value, json};

use crate::params::{PARAMETERS, ParamDefault, ParamKind, ParamSpec};
use crate::services::SERVICES;
use crate::topics::{TOPICS, TopicEncoding};

fn param_json(p: &ParamSpec) -> Value {
    let mut m = Map::new();
    m.insert("name".into(), json!(p.name));
    m.insert("type".into(), json!(p.type_name()));
    match p.kind {
        ParamKind::Integer { min, max, step } => {
            m.insert("min".into(), json!(min));
            m.insert("max".into(), json!(max));
            m.insert("step".into(), json!(step));
        }
        ParamKind::Float {
            min,
            min_exclusive,
            max,
            step,
        } => {
            m.insert("min".into(), json!(min));
            if min_exclusive {
                m.insert("min_exclusive".into(), json!(true));
            }
            m.insert("max".into(), json!(max));
            m.insert("step".into(), json!(step));
        }
        ParamKind::Choice(options) => {
            m.insert("options".into(), json!(options));
        }
    }
    let default = match p.default {
        ParamDefault::Integer(i) => json!(i),
        ParamDefault::Float(x) => json!(x),
        ParamDefault::Text(s) => json!(s),
        ParamDefault::AtStartUp => Value::Null,
    };
    m.insert("default".into(), default);
    m.insert("unit".into(), json!(p.unit));
    m.insert("lease".into(), json!(p.lease));
    m.insert("label".into(), json!(p.label));
    m.insert("description".into(), json!(p.description));
    Value::Object(m)
}

/// The contract as the console reads it: parameters, services, topics, the depth view's
/// colour map and the colours the console shares with the report.
pub fn contract_json() -> Value {
    json!({
        "parameters": PARAMETERS.iter().map(param_json).collect::<Vec<_>>(),
        "services": SERVICES.iter().map(|s| json!({"name": s.name, "lease": s.lease,
            "description": s.description})).collect::<Vec<_>>(),
        "topics": TOPICS.iter().map(|t| json!({"topic": t.topic, "encoding": t.encoding,
            "schema_name": t.schema_name, "priority": t.priority,
            "description": t.description})).collect::<Vec<_>>(),
        "map_detail": {"u8_full_scale": crate::map_detail::U8_FULL_SCALE,
            "plan_min_interval_ms": crate::map_detail::PLAN_MIN_INTERVAL_MS,
            "low_cell_factor": crate::map_detail::LOW_CELL_FACTOR},
        "depth_view": {"near_m": crate::depth_view::NEAR_M, "far_m": crate::depth_view::FAR_M,
            "scale": "log", "stops": crate::depth_view::STOPS},
        "colours": {
            "traversability": crate::colours::TRAVERSABILITY,
            "error_full_scale": crate::colours::ERROR_FULL_SCALE,
            "error": crate::colours::ERROR,
            "events": crate::colours::EVENTS.iter().map(|(k, c)| (k.to_string(), json!(c)))
                .collect::<Map<String, Value>>(),
            "event_default": crate::colours::EVENT_DEFAULT,
        },
    })
}

/// `web/src/protocol.json`'s text: pretty JSON with a final newline.
pub fn contract_text() -> String {
    let mut s = serde_json::to_string_pretty(&contract_json()).unwrap_or_default();
    s.push('\n');
    s
}

/// The range as the docs show it: the words of the validation error, without "must be".
fn range_cell(p: &ParamSpec) -> String {
    let text = p.range_text();
    text.strip_prefix("must be ").unwrap_or(&text).to_owned()
}

fn default_cell(p: &ParamSpec) -> String {
    match p.default {
        ParamDefault::Integer(i) => i.to_string(),
        ParamDefault::Float(x) => x.to_string(),
        ParamDefault::Text(s) => format!("`{s}`"),
        ParamDefault::AtStartUp => "at start-up".into(),
    }
}

/// The parameters table of docs/protocol.md.
pub fn parameters_markdown() -> String {
    let mut s = String::from(
        "| name | type | range | default | unit | lease | meaning |\n|---|---|---|---|---|---|---|\n",
    );
    for p in &PARAMETERS {
        s += &format!(
            "| `{}` | {} | {} | {} | {} | {} | {} |\n",
            p.name,
            p.type_name(),
            range_cell(p),
            default_cell(p),
            p.unit.unwrap_or(""),
            p.lease.describe(),
            p.description
        );
    }
    s
}

/// The services table of docs/protocol.md.
pub fn services_markdown() -> String {
    let mut s = String::from(
        "| id | name | request | response | lease | meaning |\n|---|---|---|---|---|---|\n",
    );
    for (i, v) in SERVICES.iter().enumerate() {
        s += &format!(
            "| {} | `{}` | {} | {} | {} | {} |\n",
            i + 1,
            v.name,
            v.request,
            v.response,
            v.lease.describe(),
            v.description
        );
    }
    s
}

/// The channels table of docs/protocol.md.
pub fn topics_markdown() -> String {
    let mut s = String::from(
        "| topic | schema | encoding | priority | rate | notes |\n|---|---|---|---|---|---|\n",
    );
    for t in &TOPICS {
        let encoding = match t.encoding {
            TopicEncoding::Protobuf => "protobuf",
            TopicEncoding::Json => "json",
        };
        let priority = serde_json::to_value(t.priority)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        s += &format!(
            "| `{}` | `{}` | {} | {} | {} | {} |\n",
            t.topic, t.schema_name, encoding, priority, t.rate, t.description
        );
    }
    s
}

/// The limits table of docs/protocol.md.
pub fn limits_markdown() -> String {
    let mut s = String::from("| bound | value | unit | at the bound |\n|---|---|---|---|\n");
    for l in &crate::limits::LIMITS {
        s += &format!(
            "| {} | {} | {} | {} |\n",
            l.name, l.value, l.unit, l.meaning
        );
    }
    s
}

/// Replaces the text between `<!-- BEGIN name -->` and `<!-- END name -->` in `doc`; `None`
/// when the markers are missing.
pub fn splice(doc: &str, name: &str, body: &str) -> Option<String> {
    let begin = format!("<!-- BEGIN {name} (generated by protocol::contract; do not edit) -->\n");
    let end = format!("<!-- END {name} -->");
    let a = doc.find(&begin)? + begin.len();
    let b = a + doc[a..].find(&end)?;
    Some(format!("{}{}{}", &doc[..a], body, &doc[b..]))
}

/// docs/protocol.md with every generated table brought up to date.
pub fn protocol_doc(doc: &str) -> Option<String> {
    let doc = splice(doc, "channels", &topics_markdown())?;
    let doc = splice(&doc, "parameters", &parameters_markdown())?;
    let doc = splice(&doc, "services", &services_markdown())?;
    splice(&doc, "limits", &limits_markdown())
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;

    fn repo(path: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(path)
    }

    /// Compares a derived file with what the contract makes; with `WAYFASTER_BLESS=1` it
    /// rewrites the file instead.
    fn check_current(path: &str, want: &str) {
        let p = repo(path);
        if std::env::var_os("WAYFASTER_BLESS").is_some() {
            std::fs::write(&p, want).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            return;
        }
        let have = std::fs::read_to_string(&p).unwrap_or_default();
        assert!(
            have == want,
            "{path} is not what protocol::contract makes: run `WAYFASTER_BLESS=1 cargo test -p \
             protocol` and commit the result"
        );
    }

    #[test]
    fn the_consoles_copy_is_current() {
        check_current("web/src/protocol.json", &contract_text());
    }

    #[test]
    fn the_docs_tables_are_current() {
        let doc = std::fs::read_to_string(repo("docs/protocol.md")).unwrap_or_default();
        let want = protocol_doc(&doc).unwrap_or_else(|| {
            panic!("docs/protocol.md lacks the BEGIN/END markers of the generated tables")
        });
        check_current("docs/protocol.md", &want);
    }

    #[test]
    fn splice_replaces_only_between_markers() {
        let b = "<!-- BEGIN t (generated by protocol::contract; do not edit) -->\n";
        let doc = format!("a\n{b}old\n<!-- END t -->\nz");
        assert_eq!(
            splice(&doc, "t", "new\n"),
            Some(format!("a\n{b}new\n<!-- END t -->\nz"))
        );
        assert_eq!(splice("no markers", "t", "x"), None);
    }
}
