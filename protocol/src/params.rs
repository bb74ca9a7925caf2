//! The one table of parameters: name, type, range, default, unit, and who may set it.
//!
//! The pipeline validates every `setParameters` value against this table before it looks at
//! the meaning of the value; the console builds its parameter panel from the table's JSON copy
//! (`web/src/protocol.json`) and docs/protocol.md shows it as a table.

use serde_json::Value;

use crate::ProtocolError;

/// Who may set a parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LeaseRule {
    /// Only the client that holds the control lease.
    Required,
    /// Any client; the value is this client's own (it changes nothing for the others).
    PerClient,
    /// Any client, and the value is shared.
    None,
}

impl LeaseRule {
    /// The rule in words, for docs/protocol.md.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Required => "yes",
            Self::PerClient => "no: this client's own",
            Self::None => "no: shared by every client",
        }
    }
}

/// The type and range of a parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamKind {
    /// An integer in `min..=max` with `(v − min) % step == 0`.
    Integer {
        /// Smallest value.
        min: i64,
        /// Largest value.
        max: i64,
        /// Spacing of the allowed values from `min` on.
        step: i64,
    },
    /// A finite number in `[min, max]`, or `(min, max]` when `min_exclusive`.
    Float {
        /// Lower bound.
        min: f64,
        /// Whether `min` itself is refused.
        min_exclusive: bool,
        /// Upper bound (a magnitude limit where the meaning has none).
        max: f64,
        /// The console's input step (a presentation hint; any value in range is taken).
        step: f64,
    },
    /// One of these strings.
    Choice(&'static [&'static str]),
}

/// A parameter's default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamDefault {
    /// An integer.
    Integer(i64),
    /// A number.
    Float(f64),
    /// A string.
    Text(&'static str),
    /// Chosen at start-up (the perception mode: learned when the model loads).
    AtStartUp,
}

/// One parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSpec {
    /// Wire name.
    pub name: &'static str,
    /// Type and range.
    pub kind: ParamKind,
    /// Value at start-up.
    pub default: ParamDefault,
    /// Unit of the value (SI), if it has one.
    pub unit: Option<&'static str>,
    /// Who may set it.
    pub lease: LeaseRule,
    /// Short label for the console.
    pub label: &'static str,
    /// What it does.
    pub description: &'static str,
}

/// A value that passed [`ParamSpec::validate`].
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    /// An integer parameter.
    Integer(i64),
    /// A number parameter.
    Float(f64),
    /// A choice parameter: one of its options.
    Text(&'static str),
}

impl ParamValue {
    /// The value as JSON.
    pub fn to_json(&self) -> Value {
        match self {
            Self::Integer(i) => Value::from(*i),
            Self::Float(x) => Value::from(*x),
            Self::Text(s) => Value::from(*s),
        }
    }
}

/// Upper bound of every cost weight: far above any useful value, far below where the cost's
/// arithmetic stops being finite.
pub const MAX_WEIGHT: f64 = 1000.0;

const fn weight(name: &'static str, label: &'static str, default: f64, step: f64) -> ParamSpec {
    ParamSpec {
        name,
        kind: ParamKind::Float {
            min: 0.0,
            min_exclusive: false,
            max: MAX_WEIGHT,
            step,
        },
        default: ParamDefault::Float(default),
        unit: None,
        lease: LeaseRule::Required,
        label,
        description: "",
    }
}

const fn described(mut p: ParamSpec, description: &'static str) -> ParamSpec {
    p.description = description;
    p
}

/// Every parameter, in docs/protocol.md order.
pub const PARAMETERS: [ParamSpec; 15] = [
    ParamSpec {
        name: "clearance_k",
        kind: ParamKind::Integer {
            min: 1,
            max: 9,
            step: 2,
        },
        default: ParamDefault::Integer(3),
        unit: Some("cells"),
        lease: LeaseRule::Required,
        label: "Clearance kernel k",
        description: "size of the min-filter that widens the margin around obstacles (odd)",
    },
    described(
        weight("w_mu", "W μ", 6.0, 0.1),
        "reward weight of linear traversability μ",
    ),
    described(
        weight("w_nu", "W ν", 1.0, 0.1),
        "reward weight of angular traversability ν",
    ),
    described(
        weight("q_pos", "Q position", 1.0, 0.1),
        "weight of the distance to the reference path",
    ),
    described(
        weight("q_yaw", "Q yaw", 0.05, 0.01),
        "weight of the heading error to the reference path",
    ),
    described(
        weight("r_v", "R v", 0.5, 0.01),
        "weight of the speed's deviation from the reference speed",
    ),
    described(
        weight("r_omega", "R ω", 0.1, 0.01),
        "weight of the turn rate's deviation from the reference turn rate",
    ),
    described(
        weight("qn_pos", "Q terminal", 4.0, 0.1),
        "weight of the distance to the reference at the horizon's end",
    ),
    ParamSpec {
        name: "lambda",
        kind: ParamKind::Float {
            min: 0.0,
            min_exclusive: true,
            max: 10.0,
            step: 0.01,
        },
        default: ParamDefault::Float(0.1),
        unit: None,
        lease: LeaseRule::Required,
        label: "λ temperature",
        description: "MPPI temperature relative to the cost spread: weights are \
                      exp(−(c − c_min) / (λ·(c_mean − c_min))); smaller is greedier",
    },
    ParamSpec {
        name: "max_speed_mps",
        kind: ParamKind::Float {
            min: 0.0,
            min_exclusive: true,
            max: 2.0,
            step: 0.05,
        },
        default: ParamDefault::Float(0.7),
        unit: Some("m/s"),
        lease: LeaseRule::Required,
        label: "Speed limit",
        description: "the controller's speed limit and cruise speed",
    },
    ParamSpec {
        name: "camera_quality",
        kind: ParamKind::Integer {
            min: 10,
            max: 95,
            step: 1,
        },
        default: ParamDefault::Integer(70),
        unit: None,
        lease: LeaseRule::PerClient,
        label: "Camera quality",
        description: "JPEG quality ceiling of this client's camera images",
    },
    ParamSpec {
        name: "perception_mode",
        kind: ParamKind::Choice(&["geometric", "oracle", "learned"]),
        default: ParamDefault::AtStartUp,
        unit: None,
        lease: LeaseRule::Required,
        label: "Perception",
        description: "map source; `learned` is refused with the reason (also in \
                      `/robot/state.perception_note`) when the model or ONNX Runtime did not \
                      load",
    },
    ParamSpec {
        name: "unseen_ground",
        kind: ParamKind::Choice(&["optimistic", "cautious"]),
        default: ParamDefault::Text("optimistic"),
        unit: None,
        lease: LeaseRule::Required,
        label: "Unseen ground",
        description: "how the world memory reads ground the robot has never seen: \
                      `optimistic` as traversable (μ = ν = 1: routes go through the unknown and \
                      find out), `cautious` as slow ground (μ = ν = 0.4: routes prefer ground \
                      already seen)",
    },
    ParamSpec {
        name: "bev_channel",
        kind: ParamKind::Choice(&["mu", "nu"]),
        default: ParamDefault::Text("mu"),
        unit: None,
        lease: LeaseRule::Required,
        label: "BEV channel",
        description: "the channel `/bev/image` shows (every client sees it, so the controller \
                      chooses)",
    },
    ParamSpec {
        name: "map_detail",
        kind: ParamKind::Choice(&["full", "compact", "low"]),
        default: ParamDefault::Text("full"),
        unit: None,
        lease: LeaseRule::PerClient,
        label: "Map detail",
        description: "how this client gets the maps and the plan (`protocol::map_detail`): \
                      `full` as published; `compact` the grids' fields as uint8 fractions and \
                      `/mppi/plan` at most 5 Hz; `low` as `compact` with `/bev/grid` in cells \
                      twice as large (each the least of its block)",
    },
];

/// The parameter of this name.
pub fn spec(name: &str) -> Result<&'static ParamSpec, ProtocolError> {
    PARAMETERS
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| ProtocolError::UnknownParameter(name.to_owned()))
}

impl ParamSpec {
    /// Checks a value's type and range; the error names the parameter, the rule and the value.
    pub fn validate(&self, v: &Value) -> Result<ParamValue, ProtocolError> {
        let bad = |why: String| ProtocolError::BadParameter {
            name: self.name,
            why,
            got: v.to_string(),
        };
        match self.kind {
            ParamKind::Integer { min, max, step } => {
                let i = v
                    .as_i64()
                    .ok_or_else(|| bad("expected an integer".into()))?;
                let stepped = step <= 1 || (i - min).rem_euclid(step) == 0;
                if !(min..=max).contains(&i) || !stepped {
                    return Err(bad(self.range_text()));
                }
                Ok(ParamValue::Integer(i))
            }
            ParamKind::Float {
                min,
                min_exclusive,
                max,
                ..
            } => {
                let x = v
                    .as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| bad("expected a finite number".into()))?;
                let above = if min_exclusive { x > min } else { x >= min };
                if !above || x > max {
                    return Err(bad(self.range_text()));
                }
                Ok(ParamValue::Float(x))
            }
            ParamKind::Choice(options) => v
                .as_str()
                .and_then(|s| options.iter().find(|o| **o == s))
                .map(|o| ParamValue::Text(o))
                .ok_or_else(|| bad(format!("expected one of {}", options.join(", ")))),
        }
    }

    /// The range in words, e.g. "must be odd and in 1–9" or "must be in (0, 2]".
    pub fn range_text(&self) -> String {
        match self.kind {
            ParamKind::Integer { min, max, step } if step == 2 && min % 2 == 1 => {
                format!("must be odd and in {min}–{max}")
            }
            ParamKind::Integer { min, max, step } if step > 1 => {
                format!("must be in {min}–{max} in steps of {step}")
            }
            ParamKind::Integer { min, max, .. } => format!("must be an integer in {min}–{max}"),
            ParamKind::Float {
                min,
                min_exclusive,
                max,
                ..
            } => {
                let open = if min_exclusive { '(' } else { '[' };
                format!("must be a finite number in {open}{min}, {max}]")
            }
            ParamKind::Choice(options) => format!("must be one of {}", options.join(", ")),
        }
    }

    /// The type's name in docs and JSON: `integer`, `float` or `string`.
    pub fn type_name(&self) -> &'static str {
        match self.kind {
            ParamKind::Integer { .. } => "integer",
            ParamKind::Float { .. } => "float",
            ParamKind::Choice(_) => "string",
        }
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    fn check(name: &str, v: &Value) -> Result<ParamValue, String> {
        spec(name)
            .and_then(|p| p.validate(v))
            .map_err(|e| e.to_string())
    }

    #[test]
    fn values_are_checked_against_the_table() {
        assert_eq!(check("clearance_k", &json!(5)), Ok(ParamValue::Integer(5)));
        assert_eq!(
            check("clearance_k", &json!(4)),
            Err("parameter clearance_k: must be odd and in 1–9, got 4".into())
        );
        assert!(check("clearance_k", &json!(11)).is_err());
        assert!(check("clearance_k", &json!(2.5)).is_err());
        assert_eq!(check("w_mu", &json!(2.0)), Ok(ParamValue::Float(2.0)));
        // A weight so large that the costs overflow is refused by the table's magnitude limit.
        assert!(check("w_mu", &json!(1e39)).is_err_and(|e| e.contains("[0, 1000]")));
        assert!(check("w_mu", &json!(-1.0)).is_err());
        assert!(check("w_mu", &json!("x")).is_err_and(|e| e.contains("finite number")));
        assert!(check("lambda", &json!(0.0)).is_err());
        assert!(check("max_speed_mps", &json!(3.0)).is_err());
        assert_eq!(
            check("perception_mode", &json!("oracle")),
            Ok(ParamValue::Text("oracle"))
        );
        assert!(check("bev_channel", &json!("z")).is_err_and(|e| e.contains("mu, nu")));
        assert_eq!(
            check("nope", &json!(1)),
            Err("unknown parameter \"nope\"".into())
        );
    }

    #[test]
    fn every_default_passes_its_own_rule() {
        for p in &PARAMETERS {
            let v = match p.default {
                ParamDefault::Integer(i) => json!(i),
                ParamDefault::Float(x) => json!(x),
                ParamDefault::Text(s) => json!(s),
                ParamDefault::AtStartUp => continue,
            };
            assert!(p.validate(&v).is_ok(), "{}", p.name);
            assert!(!p.description.is_empty(), "{} has no description", p.name);
        }
        let mut names: Vec<_> = PARAMETERS.iter().map(|p| p.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), PARAMETERS.len(), "a parameter is listed twice");
    }
}
