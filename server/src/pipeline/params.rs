//! The tunable parameters: their current values, and `setParameters` (all or none). Type,
//! range and lease rule come from the protocol's table ([`protocol::PARAMETERS`]); this module
//! adds only what the table cannot say (the learned mode's availability, the controller's own
//! checks).

use nav::control::{MppiConfig, MppiParams};
use nav::map::{BevGrid, Clearance};
use protocol::{ClientId, LeaseRule, PARAMETERS, ParamValue, PerceptionMode, Reply, params};
use serde_json::{Value, json};

use super::Pipeline;
use crate::sinks::Note;

/// The parameters' current values.
#[derive(Debug, Clone)]
pub struct Params {
    /// Controller parameters, the clearance kernel among them.
    pub mppi: MppiParams,
    /// JPEG quality ceiling (default for clients that set none).
    pub camera_quality: u8,
    /// Map source.
    pub perception: PerceptionMode,
    /// Which channel `/bev/image` shows: `mu` or `nu`.
    pub bev_channel: &'static str,
    /// How the world memory reads ground never seen.
    pub unseen: nav::memory::Unseen,
}

impl Params {
    /// The values at start-up: the protocol table's defaults, and `perception`.
    pub fn initial(perception: PerceptionMode) -> Self {
        let mut p = Self {
            mppi: MppiParams::default(),
            camera_quality: 70,
            perception,
            bev_channel: "mu",
            unseen: nav::memory::Unseen::Optimistic,
        };
        for spec in &PARAMETERS {
            let v = match spec.default {
                params::ParamDefault::Integer(i) => json!(i),
                params::ParamDefault::Float(x) => json!(x),
                params::ParamDefault::Text(s) => json!(s),
                params::ParamDefault::AtStartUp => continue,
            };
            if let Ok(v) = spec.validate(&v) {
                p.assign(spec.name, &v);
            }
        }
        p
    }

    /// The current value of a parameter.
    pub fn get(&self, name: &str) -> Option<Value> {
        let w = &self.mppi;
        Some(match name {
            "clearance_k" => json!(w.clearance_k),
            "w_mu" => json!(w.w_mu),
            "w_nu" => json!(w.w_nu),
            "q_pos" => json!(w.q_pos),
            "q_yaw" => json!(w.q_yaw),
            "r_v" => json!(w.r_v),
            "r_omega" => json!(w.r_omega),
            "qn_pos" => json!(w.qn_pos),
            "lambda" => json!(w.lambda),
            "max_speed_mps" => json!(w.max_speed_mps),
            "camera_quality" => json!(self.camera_quality),
            // Each connection answers with its own; this is what a new one starts with.
            "map_detail" => json!(protocol::map_detail::MapDetail::default().as_str()),
            "perception_mode" => json!(self.perception.as_str()),
            "bev_channel" => json!(self.bev_channel),
            "unseen_ground" => json!(match self.unseen {
                nav::memory::Unseen::Optimistic => "optimistic",
                nav::memory::Unseen::Cautious => "cautious",
            }),
            _ => return None,
        })
    }

    /// Stores a value that passed the table's check.
    fn assign(&mut self, name: &str, v: &ParamValue) {
        let w = &mut self.mppi;
        match (name, v) {
            ("clearance_k", ParamValue::Integer(k)) => w.clearance_k = *k as usize,
            ("camera_quality", ParamValue::Integer(q)) => self.camera_quality = *q as u8,
            ("w_mu", ParamValue::Float(x)) => w.w_mu = *x,
            ("w_nu", ParamValue::Float(x)) => w.w_nu = *x,
            ("q_pos", ParamValue::Float(x)) => w.q_pos = *x,
            ("q_yaw", ParamValue::Float(x)) => w.q_yaw = *x,
            ("r_v", ParamValue::Float(x)) => w.r_v = *x,
            ("r_omega", ParamValue::Float(x)) => w.r_omega = *x,
            ("qn_pos", ParamValue::Float(x)) => w.qn_pos = *x,
            ("lambda", ParamValue::Float(x)) => w.lambda = *x,
            ("max_speed_mps", ParamValue::Float(x)) => w.max_speed_mps = *x,
            ("perception_mode", ParamValue::Text(s)) => {
                if let Some(m) = PerceptionMode::parse(s) {
                    self.perception = m;
                }
            }
            ("bev_channel", ParamValue::Text(s)) => self.bev_channel = s,
            ("unseen_ground", ParamValue::Text(s)) => {
                self.unseen = if *s == "cautious" {
                    nav::memory::Unseen::Cautious
                } else {
                    nav::memory::Unseen::Optimistic
                };
            }
            _ => {}
        }
    }

    /// Validates and sets one parameter; on error nothing changes. `learned` says why the
    /// learned mode is unavailable, if it is.
    pub fn set(&mut self, name: &str, v: &Value, learned: Result<(), &str>) -> Result<(), String> {
        let spec = params::spec(name).map_err(|e| e.to_string())?;
        let value = spec.validate(v).map_err(|e| e.to_string())?;
        if value == ParamValue::Text("learned")
            && let Err(why) = learned
        {
            return Err(format!(
                "parameter perception_mode: learned perception is unavailable: {why}; keeping \
                 the current mode"
            ));
        }
        let mut next = self.clone();
        next.assign(name, &value);
        if name == "clearance_k" {
            Clearance::validate(next.mppi.clearance_k, &BevGrid::PAPER)
                .map_err(|e| format!("parameter clearance_k: {e}"))?;
        }
        next.mppi
            .validate(MppiConfig::default().speed_ceiling_mps)
            .map_err(|e| format!("parameter {name}: {e}"))?;
        *self = next;
        Ok(())
    }
}

impl Pipeline {
    /// `getParameters`: the named values (all when `names` is empty).
    pub(super) fn get_parameters(&self, names: Vec<String>) -> Reply {
        let names: Vec<String> = if names.is_empty() {
            PARAMETERS.iter().map(|p| p.name.to_owned()).collect()
        } else {
            names
        };
        Reply::Parameters(
            names
                .into_iter()
                .filter_map(|n| self.params.get(&n).map(|v| (n, v)))
                .collect(),
        )
    }

    /// `setParameters`: all values or none; the lease is needed unless every parameter's
    /// rule says otherwise.
    pub(super) fn set_parameters(&mut self, client: ClientId, list: Vec<(String, Value)>) -> Reply {
        let lease_free = |n: &str| params::spec(n).is_ok_and(|s| s.lease != LeaseRule::Required);
        if !list.iter().all(|(n, _)| lease_free(n))
            && let Err(e) = self.safety.need_lease(client)
        {
            return Reply::Error(e.to_string());
        }
        let mut next = self.params.clone();
        let learned = self.learned.as_ref().map(|_| ()).map_err(String::as_str);
        for (n, v) in &list {
            if let Err(e) = next.set(n, v, learned) {
                return Reply::Error(e);
            }
        }
        if next.perception == PerceptionMode::Learned
            && self.params.perception != PerceptionMode::Learned
            && let Ok(l) = self.learned.as_mut()
        {
            // Frames cached before the switch are old; start the history afresh.
            l.reset();
        }
        if let Err(e) = self.mppi.set_params(next.mppi) {
            return Reply::Error(format!("controller refused the parameters: {e}"));
        }
        self.params = next;
        let now = self.source.now_ns();
        let mut out = Vec::new();
        for (n, _) in list {
            if let Some(v) = self.params.get(&n) {
                self.note(&Note::Parameter {
                    t_ns: now,
                    name: n.clone(),
                    value: v.clone(),
                });
                out.push((n, v));
            }
        }
        Reply::Parameters(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_parameters_change_nothing() {
        let mut p = Params::initial(PerceptionMode::Oracle);
        for (n, v) in [
            ("clearance_k", json!(4)),
            ("clearance_k", json!(11)),
            ("w_mu", json!(f64::NAN)),
            ("w_mu", json!("x")),
            ("w_mu", json!(1e39)),
            ("lambda", json!(0.0)),
            ("max_speed_mps", json!(3.0)),
            ("perception_mode", json!("learned")),
            ("nope", json!(1)),
        ] {
            assert!(p.set(n, &v, Err("no model")).is_err(), "{n} = {v}");
        }
        assert_eq!(p.mppi.clearance_k, 3);
        assert!(p.set("clearance_k", &json!(5), Err("no model")).is_ok());
        let e = p.set("perception_mode", &json!("learned"), Err("no model"));
        assert!(e.is_err_and(|e| e.contains("no model")));
        assert!(p.set("perception_mode", &json!("learned"), Ok(())).is_ok());
        assert_eq!(p.get("clearance_k"), Some(json!(5)));
    }

    #[test]
    fn every_table_parameter_has_a_value_and_its_default() {
        // The drift this guards: defaults written in several places (the mock server had
        // other weights). The table's default is what a fresh pipeline holds.
        let p = Params::initial(PerceptionMode::Geometric);
        for spec in &PARAMETERS {
            let have = p.get(spec.name);
            assert!(have.is_some(), "{} has no value", spec.name);
            let want = match spec.default {
                params::ParamDefault::Integer(i) => json!(i),
                params::ParamDefault::Float(x) => json!(x),
                params::ParamDefault::Text(s) => json!(s),
                params::ParamDefault::AtStartUp => continue,
            };
            assert_eq!(have, Some(want), "{}", spec.name);
        }
        // nav's own defaults are the table's, except the speed limit, which the console starts
        // at the robots' cruise speed.
        let nav = MppiParams::default();
        let mut ours = p.mppi;
        ours.max_speed_mps = nav.max_speed_mps;
        assert_eq!(ours, nav);
    }
}
