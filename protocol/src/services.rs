//! The one table of services: their wire ids, who may call them, and their JSON request and
//! response shapes in words (docs/protocol.md's services table is made from it).

use crate::params::LeaseRule;

/// One service.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServiceSpec {
    /// Wire name, e.g. `/mission/start`; the advertised id is the position in [`SERVICES`] + 1.
    pub name: &'static str,
    /// Who may call it.
    pub lease: LeaseRule,
    /// The JSON request, in the docs' shorthand.
    pub request: &'static str,
    /// The JSON response, in the docs' shorthand.
    pub response: &'static str,
    /// What it does, and any exception to the lease rule.
    pub description: &'static str,
}

const fn mission(name: &'static str, description: &'static str) -> ServiceSpec {
    ServiceSpec {
        name,
        lease: LeaseRule::Required,
        request: "`{}`",
        response: "`{ok, state, message?}`",
        description,
    }
}

/// Every service, in wire-id order (id 1 first).
pub const SERVICES: [ServiceSpec; 9] = [
    ServiceSpec {
        name: "/mission/set_waypoints",
        lease: LeaseRule::Required,
        request: "`{waypoints: [{lat_deg, lon_deg}]}` or GeoJSON",
        response: "`{ok, count, message?}`",
        description: "sets the mission's waypoints (1–200, each within 5 km of the datum); from \
                      GeoJSON the Point and MultiPoint features are the waypoints, and only \
                      when there are none the vertices of the LineStrings",
    },
    mission(
        "/mission/start",
        "starts the mission; needs the e-stop released",
    ),
    mission(
        "/mission/pause",
        "pauses a running mission and stops the robot",
    ),
    mission("/mission/resume", "resumes a paused mission"),
    mission("/mission/abort", "ends the mission"),
    ServiceSpec {
        name: "/estop",
        lease: LeaseRule::None,
        request: "`{engaged: true|false}`",
        response: "`{ok, estop}`",
        description: "any authenticated client may engage the e-stop; releasing it needs the \
                      lease",
    },
    ServiceSpec {
        name: "/control/acquire",
        lease: LeaseRule::None,
        request: "`{name?, force?, confirm?}`",
        response: "`{ok, controller, lease_token, taken_from}`",
        description: "takes the control lease; `force` takes it from another client only when \
                      that client has been silent past the deadman, or with `confirm`, the \
                      takeover code the server printed on its terminal. A takeover pauses a \
                      running mission and tells the old holder who took it",
    },
    ServiceSpec {
        name: "/control/release",
        lease: LeaseRule::Required,
        request: "`{}`",
        response: "`{ok}`",
        description: "gives the lease back; a running mission pauses",
    },
    ServiceSpec {
        name: "/mission/use_scenario_waypoints",
        lease: LeaseRule::Required,
        request: "`{}`",
        response: "`{ok, count}`",
        description: "sets the scenario's own waypoints",
    },
];

/// The service of a wire id.
pub fn by_id(id: u32) -> Option<&'static ServiceSpec> {
    SERVICES.get((id as usize).checked_sub(1)?)
}

/// The service of a name.
pub fn by_name(name: &str) -> Option<&'static ServiceSpec> {
    SERVICES.iter().find(|s| s.name == name)
}

/// The wire id of a service.
pub fn id_of(spec: &ServiceSpec) -> u32 {
    SERVICES
        .iter()
        .position(|s| s.name == spec.name)
        .map_or(0, |i| i as u32 + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_names_agree() {
        for (i, s) in SERVICES.iter().enumerate() {
            let id = i as u32 + 1;
            assert_eq!(by_id(id).map(|s| s.name), Some(s.name));
            assert_eq!(by_name(s.name).map(id_of), Some(id));
        }
        assert!(by_id(0).is_none());
        assert!(by_id(SERVICES.len() as u32 + 1).is_none());
    }
}
