//! The robot's data as the controller needs it: when a GNSS fix, an IMU heading and any word
//! from the robot (its applied-command echo) were last accepted, and what follows from their
//! age. A kind counts only once it has been heard (a source without it is judged by the
//! estimator alone). Time is passed in (source ns), so the rules are tested without waiting.
//! The ROS 2 source makes its applied-command readings itself (they are always fresh), so for
//! a live robot its `ready` check watches the link instead.
//!
//! - The robot link silent for more than [`LINK_SILENT_NS`]: stop until it is heard again.
//! - GNSS or heading older than [`DEGRADED_NS`]: dead reckoning, the command at
//!   [`DEGRADED_SCALE`]; older than [`DEAD_RECKONING_LIMIT_NS`]: stop until it comes back.

/// A robot silent this long stops (its echo comes at 50 Hz).
pub const LINK_SILENT_NS: u64 = 500_000_000;
/// GNSS (10 Hz) or heading (100 Hz) older than this: dead reckoning at reduced speed.
pub const DEGRADED_NS: u64 = 1_000_000_000;
/// The longest the robot drives on dead reckoning before it stops.
pub const DEAD_RECKONING_LIMIT_NS: u64 = 5_000_000_000;
/// The command's factor while dead reckoning.
pub const DEGRADED_SCALE: f64 = 0.5;

/// When each kind of data was last accepted (source ns).
#[derive(Debug, Clone, Default)]
pub struct Health {
    /// The newest accepted GNSS fix.
    pub gnss_ns: Option<u64>,
    /// The newest accepted heading.
    pub yaw_ns: Option<u64>,
    /// The newest word from the robot (its applied-command echo).
    pub link_ns: Option<u64>,
}

/// What the data's age allows.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// The factor on the command (1 when all is fresh).
    pub scale: f64,
    /// Why the robot must stop, if it must.
    pub stop: Option<String>,
    /// Why it drives slower, if it does.
    pub degraded: Option<String>,
}

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl Health {
    /// The verdict at source time `now_ns`.
    pub fn verdict(&self, now_ns: u64) -> Verdict {
        let age = |t: Option<u64>| t.map(|t| now_ns.saturating_sub(t));
        if let Some(a) = age(self.link_ns)
            && a > LINK_SILENT_NS
        {
            return Verdict {
                scale: 0.0,
                stop: Some(format!(
                    "robot link silent for {:.1} s (limit {:.1} s): robot stopped until it is \
                     heard again",
                    secs(a),
                    secs(LINK_SILENT_NS)
                )),
                degraded: None,
            };
        }
        let mut stale = Vec::new();
        let mut oldest = 0;
        for (what, t) in [("GNSS", self.gnss_ns), ("IMU heading", self.yaw_ns)] {
            if let Some(a) = age(t)
                && a > DEGRADED_NS
            {
                stale.push(format!("{what} {:.1} s old", secs(a)));
                oldest = oldest.max(a);
            }
        }
        if stale.is_empty() {
            return Verdict {
                scale: 1.0,
                stop: None,
                degraded: None,
            };
        }
        let list = stale.join(", ");
        if oldest > DEAD_RECKONING_LIMIT_NS {
            return Verdict {
                scale: 0.0,
                stop: Some(format!(
                    "{list}: past the dead-reckoning limit ({:.0} s), robot stopped until it \
                     comes back",
                    secs(DEAD_RECKONING_LIMIT_NS)
                )),
                degraded: None,
            };
        }
        Verdict {
            scale: DEGRADED_SCALE,
            stop: None,
            degraded: Some(format!(
                "{list}: dead reckoning at {:.0} % speed, stop at {:.0} s",
                DEGRADED_SCALE * 100.0,
                secs(DEAD_RECKONING_LIMIT_NS)
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    #[allow(clippy::float_cmp)]
    fn fresh_data_drives_stale_data_slows_then_stops() {
        let h = Health {
            gnss_ns: Some(10 * S),
            yaw_ns: Some(10 * S),
            link_ns: Some(10 * S),
        };
        let v = h.verdict(10 * S + S / 10);
        assert_eq!((v.scale, v.stop, v.degraded), (1.0, None, None));
        // GNSS stops; the robot still talks.
        let h = Health {
            link_ns: Some(13 * S),
            yaw_ns: Some(13 * S),
            ..h
        };
        let v = h.verdict(13 * S);
        assert_eq!(v.scale, DEGRADED_SCALE);
        assert!(v.degraded.is_some_and(|d| d.contains("GNSS 3.0 s old")));
        let h = Health {
            link_ns: Some(16 * S),
            yaw_ns: Some(16 * S),
            ..h
        };
        let v = h.verdict(16 * S);
        assert_eq!(v.scale, 0.0);
        assert!(v.stop.is_some_and(|s| s.contains("dead-reckoning limit")));
        // The link silent stops at once, whatever else.
        let v = h.verdict(16 * S + S);
        assert!(v.stop.is_some_and(|s| s.starts_with("robot link silent")));
    }

    #[test]
    #[allow(clippy::float_cmp)]
    fn a_kind_never_heard_is_not_judged() {
        let v = Health::default().verdict(100 * S);
        assert_eq!(v.scale, 1.0);
        assert!(v.stop.is_none());
    }
}
