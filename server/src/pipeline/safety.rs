//! Safety: the control lease, the deadman and the e-stop, in one place so that every command
//! path obeys them. Time is passed in (a wall-clock `Instant` and the source's clock), so the
//! rules are tested here without waiting.
//!
//! - Exactly one client holds the lease; a viewer's command fails with a message that starts
//!   with `not the controller:`.
//! - The controller's silence counts on both clocks, whichever is longer: wall time for a
//!   stalled link, and source time over the speed, so that a sim catching up after a slow step
//!   still stops the robot in time.
//! - End to end: a console echoes the newest server stamp it has shown (`Op::Seen`); once it
//!   has, the age of that stamp on the source clock counts as silence too, so a stalled
//!   downlink (frozen video and state) stops the robot although heartbeats still arrive.
//! - Past half the deadman the command is scaled down linearly, to zero at the deadman.
//! - The e-stop holds the command at zero until the controller releases it.
//! - A forced takeover is allowed only when the holder has been silent past the deadman, or
//!   with the confirm code the server printed on its terminal (presence at the robot); the
//!   caller pauses a running mission and tells the old holder who took the lease.

use std::time::{Duration, Instant};

use protocol::ClientId;

use crate::inbox::{Lease, secrets_equal};

/// Why a client may not do what it asked; each message says what to do instead.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SafetyError {
    /// The request needs the lease and nobody holds it.
    #[error("not the controller: nobody holds control; call /control/acquire first")]
    Nobody,
    /// The request needs the lease and another client holds it.
    #[error("not the controller: {holder} holds control; call /control/acquire (with force) first")]
    HeldBy {
        /// The controller's name.
        holder: String,
    },
    /// An acquire without `force` while another client holds the lease.
    #[error("control is held by {holder}; pass force: true to take it over")]
    TakeoverNeedsForce {
        /// The controller's name.
        holder: String,
    },
    /// A forced acquire while the holder is still heard from, without the right confirm code.
    #[error(
        "control is held by {holder}, who was heard {silent_s} s ago: a forced takeover needs \
         the holder silent for more than the deadman ({deadman_s} s), or the confirm code \
         printed on the server's terminal (\"confirm\": \"CODE\")"
    )]
    TakeoverNeedsConfirm {
        /// The controller's name.
        holder: String,
        /// How long the holder has been silent, in seconds (one decimal).
        silent_s: String,
        /// The deadman time, in seconds (one decimal).
        deadman_s: String,
    },
}

/// What an acquire did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Acquired {
    /// The new lease token.
    pub lease_token: String,
    /// The client the lease was taken from, with its name (a forced takeover).
    pub taken_from: Option<(ClientId, String)>,
}

/// The client that holds the lease.
#[derive(Debug, Clone)]
pub struct Controller {
    /// Its connection.
    pub id: ClientId,
    /// Its display name.
    pub name: String,
    /// When it was last heard from, on the wall clock.
    pub last_seen: Instant,
    /// Source time of the last frame heard from it.
    pub last_seen_ns: u64,
    /// The secret that lets its HTTP requests act with the lease (deleting recordings).
    pub lease_token: String,
    /// The newest server stamp (source ns) it says it has shown, once it has said so.
    pub seen_ns: Option<u64>,
}

/// The lease, the deadman and the e-stop.
#[derive(Debug, Clone)]
pub struct Safety {
    /// Who controls, if anyone.
    pub controller: Option<Controller>,
    /// Whether the e-stop is engaged.
    pub estop: bool,
    /// Controller silence that stops a running mission.
    pub deadman: Duration,
    /// Source seconds per wall second (0: as fast as possible).
    speed: f64,
    /// The code that proves presence at the server's terminal for a forced takeover.
    takeover_code: String,
}

/// The longest display name a client may give itself; longer names are cut.
pub const MAX_NAME_CHARS: usize = protocol::limits::MAX_NAME_CHARS;

impl Safety {
    /// Nobody in control, e-stop released; `takeover_code` is the confirm code of a forced
    /// takeover (the server prints it on its terminal).
    pub fn new(deadman: Duration, speed: f64, takeover_code: &str) -> Self {
        Self {
            controller: None,
            estop: false,
            deadman,
            speed,
            takeover_code: takeover_code.to_owned(),
        }
    }

    /// A frame came from `client`: if it controls, its link is alive.
    pub fn heard(&mut self, client: ClientId, now: Instant, now_ns: u64) {
        if let Some(c) = self.controller.as_mut()
            && c.id == client
        {
            c.last_seen = now;
            c.last_seen_ns = now_ns;
        }
    }

    /// The controller echoed `t_ns`, the newest server stamp it has shown. The latest echo
    /// counts, not the largest: after a switch from a replay the stamps start over.
    pub fn seen(&mut self, client: ClientId, t_ns: u64) {
        if let Some(c) = self.controller.as_mut()
            && c.id == client
        {
            c.seen_ns = Some(t_ns);
        }
    }

    /// Forgets the controller's echo (the stamps changed clock: back from a replay).
    pub fn forget_echo(&mut self) {
        if let Some(c) = self.controller.as_mut() {
            c.seen_ns = None;
        }
    }

    /// How old the newest stamp the controller has shown is, in wall time (`None` without a
    /// controller, an echo, or a paced clock).
    pub fn echo_lag(&self, now_ns: u64) -> Option<Duration> {
        let seen = self.controller.as_ref()?.seen_ns?;
        (self.speed > 0.0).then(|| {
            Duration::from_secs_f64(now_ns.saturating_sub(seen) as f64 * 1e-9 / self.speed)
        })
    }

    /// How long the controller has been silent, or has shown nothing new, whichever is longer
    /// (`None` without a controller).
    pub fn silence(&self, now: Instant, now_ns: u64) -> Option<Duration> {
        let link = self.link_silence(now, now_ns)?;
        Some(self.echo_lag(now_ns).map_or(link, |lag| link.max(lag)))
    }

    /// How long the controller's uplink has been silent (`None` without a controller).
    fn link_silence(&self, now: Instant, now_ns: u64) -> Option<Duration> {
        self.controller.as_ref().map(|c| {
            let wall = now.saturating_duration_since(c.last_seen);
            if self.speed > 0.0 {
                let source_s = now_ns.saturating_sub(c.last_seen_ns) as f64 * 1e-9;
                wall.max(Duration::from_secs_f64(source_s / self.speed))
            } else {
                wall
            }
        })
    }

    /// The factor on the command: 1 while the link is fresh, falling linearly from half the
    /// deadman to 0 at the deadman, so the robot is braking already when the deadman fires.
    pub fn command_scale(&self, now: Instant, now_ns: u64) -> f64 {
        self.silence(now, now_ns).map_or(1.0, |s| {
            let d = self.deadman.as_secs_f64();
            (2.0 * (1.0 - s.as_secs_f64() / d)).clamp(0.0, 1.0)
        })
    }

    /// Why a running mission must pause now, if it must: nobody controls, or the controller
    /// has been silent past the deadman.
    pub fn deadman_reason(&self, now: Instant, now_ns: u64) -> Option<String> {
        if let Some(lag) = self.echo_lag(now_ns)
            && lag > self.deadman
            && self
                .link_silence(now, now_ns)
                .is_some_and(|s| s <= self.deadman)
        {
            return Some(format!(
                "deadman: the controller's console has shown nothing newer than {:.1} s ago \
                 (limit {:.1} s), its downlink stalled: robot stopped, mission paused",
                lag.as_secs_f64(),
                self.deadman.as_secs_f64()
            ));
        }
        match self.silence(now, now_ns) {
            None => Some("no controller holds the lease".to_owned()),
            Some(s) if s > self.deadman => Some(format!(
                "deadman: the controller's link was silent for {:.1} s (limit {:.1} s): robot \
                 stopped, mission paused",
                s.as_secs_f64(),
                self.deadman.as_secs_f64()
            )),
            Some(_) => None,
        }
    }

    /// Whether `client` holds the lease; the error says who does.
    pub fn need_lease(&self, client: ClientId) -> Result<(), SafetyError> {
        match &self.controller {
            Some(c) if c.id == client => Ok(()),
            Some(c) => Err(SafetyError::HeldBy {
                holder: c.name.clone(),
            }),
            None => Err(SafetyError::Nobody),
        }
    }

    /// Gives the lease to `client` under `name` (cut to [`MAX_NAME_CHARS`]). Another client's
    /// lease is taken only with `force`, and then only when that client has been silent past
    /// the deadman or `confirm` is the takeover code.
    pub fn acquire(
        &mut self,
        client: ClientId,
        name: &str,
        force: bool,
        confirm: Option<&str>,
        now: Instant,
        now_ns: u64,
    ) -> Result<Acquired, SafetyError> {
        let mut taken_from = None;
        if let Some(c) = &self.controller
            && c.id != client
        {
            if !force {
                return Err(SafetyError::TakeoverNeedsForce {
                    holder: c.name.clone(),
                });
            }
            let silent = self.silence(now, now_ns).unwrap_or_default();
            let confirmed = !self.takeover_code.is_empty()
                && confirm.is_some_and(|code| secrets_equal(code.trim(), &self.takeover_code));
            if silent <= self.deadman && !confirmed {
                return Err(SafetyError::TakeoverNeedsConfirm {
                    holder: c.name.clone(),
                    silent_s: format!("{:.1}", silent.as_secs_f64()),
                    deadman_s: format!("{:.1}", self.deadman.as_secs_f64()),
                });
            }
            taken_from = Some((c.id, c.name.clone()));
        }
        let lease_token = format!("{:032x}", rand::random::<u128>());
        self.controller = Some(Controller {
            id: client,
            name: name.chars().take(MAX_NAME_CHARS).collect(),
            last_seen: now,
            last_seen_ns: now_ns,
            lease_token: lease_token.clone(),
            seen_ns: None,
        });
        Ok(Acquired {
            lease_token,
            taken_from,
        })
    }

    /// Whether `client` may do a global action (a replay, back to live, playback): it holds
    /// the lease, or nobody does (then no controller's view is taken away).
    pub fn need_lease_if_held(&self, client: ClientId) -> Result<(), SafetyError> {
        match &self.controller {
            None => Ok(()),
            Some(_) => self.need_lease(client),
        }
    }

    /// Gives a headless run a controller that never goes silent.
    pub fn headless(&mut self, now: Instant, now_ns: u64) {
        self.deadman = Duration::MAX;
        self.controller = Some(Controller {
            id: 0,
            name: "headless".into(),
            last_seen: now,
            last_seen_ns: now_ns,
            lease_token: String::new(),
            seen_ns: None,
        });
    }

    /// Drops the lease of `client`, if it holds it; returns its name.
    pub fn drop_lease_of(&mut self, client: ClientId) -> Option<String> {
        if self.controller.as_ref().is_some_and(|c| c.id == client) {
            self.controller.take().map(|c| c.name)
        } else {
            None
        }
    }

    /// The controller's name, if any.
    pub fn controller_name(&self) -> Option<String> {
        self.controller.as_ref().map(|c| c.name.clone())
    }

    /// The lease as the HTTP side checks it.
    pub fn lease(&self) -> Option<Lease> {
        self.controller.as_ref().map(|c| Lease {
            name: c.name.clone(),
            token: c.lease_token.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Duration = Duration::from_secs(1);
    const CODE: &str = "123456";

    fn check_scale(safety: &Safety, t0: Instant, wall_s: f64, source_s: f64, want: f64) {
        let now = t0 + Duration::from_secs_f64(wall_s);
        let got = safety.command_scale(now, (source_s * 1e9) as u64);
        assert!((got - want).abs() < 1e-9, "{wall_s} s: {got} ≠ {want}");
    }

    #[test]
    fn silence_slows_then_stops_the_robot() {
        let t0 = Instant::now();
        let mut s = Safety::new(S, 1.0, CODE);
        check_scale(&s, t0, 0.0, 0.0, 1.0);
        assert_eq!(
            s.deadman_reason(t0, 0).as_deref(),
            Some("no controller holds the lease")
        );
        assert!(s.acquire(1, "ann", false, None, t0, 0).is_ok());
        check_scale(&s, t0, 0.25, 0.25, 1.0);
        check_scale(&s, t0, 0.75, 0.75, 0.5);
        check_scale(&s, t0, 1.5, 1.5, 0.0);
        // Either clock's silence counts: a sim that races ahead of the wall clock.
        check_scale(&s, t0, 0.1, 0.75, 0.5);
        assert!(s.deadman_reason(t0 + S / 2, 500_000_000).is_none());
        let why = s.deadman_reason(t0 + 2 * S, 2_000_000_000);
        assert!(why.is_some_and(|w| w.starts_with("deadman:")));
        // A frame from a viewer keeps nothing alive; one from the controller does.
        s.heard(2, t0 + 2 * S, 2_000_000_000);
        assert!(s.deadman_reason(t0 + 2 * S, 2_000_000_000).is_some());
        s.heard(1, t0 + 2 * S, 2_000_000_000);
        assert!(s.deadman_reason(t0 + 2 * S, 2_000_000_000).is_none());
    }

    #[test]
    fn the_lease_has_one_holder() {
        let t0 = Instant::now();
        let mut s = Safety::new(S, 1.0, CODE);
        assert!(
            s.need_lease(1)
                .is_err_and(|e| e.to_string().starts_with("not the controller:"))
        );
        let token = s.acquire(1, "ann", false, None, t0, 0);
        assert!(token.as_ref().is_ok_and(|a| a.lease_token.len() == 32));
        assert!(s.need_lease(1).is_ok());
        let refused = s.acquire(2, "bob", false, None, t0, 0);
        assert!(refused.is_err_and(|e| e.to_string().contains("held by ann")));
        assert!(
            s.need_lease(2)
                .is_err_and(|e| e.to_string().contains("ann holds control"))
        );
        // Ann was just heard from: force alone does not take her lease, the terminal's code does.
        let forced = s.acquire(2, "bob", true, None, t0, 0);
        assert!(forced.is_err_and(|e| e.to_string().contains("confirm code")));
        let wrong = s.acquire(2, "bob", true, Some("654321"), t0, 0);
        assert!(matches!(
            wrong,
            Err(SafetyError::TakeoverNeedsConfirm { .. })
        ));
        assert_eq!(s.controller_name().as_deref(), Some("ann"));
        let confirmed = s.acquire(2, "bob", true, Some(CODE), t0, 0);
        assert_eq!(
            confirmed.map(|a| a.taken_from),
            Ok(Some((1, "ann".to_owned())))
        );
        assert_eq!(s.controller_name().as_deref(), Some("bob"));
        assert_eq!(s.drop_lease_of(1), None);
        assert_eq!(s.drop_lease_of(2).as_deref(), Some("bob"));
        assert!(s.lease().is_none());
    }

    #[test]
    fn a_silent_holder_loses_the_lease_to_force_alone() {
        let t0 = Instant::now();
        let mut s = Safety::new(S, 1.0, CODE);
        assert!(s.acquire(1, "ann", false, None, t0, 0).is_ok());
        // Silent for half the deadman: still hers.
        let early = s.acquire(2, "bob", true, None, t0 + S / 2, 500_000_000);
        assert!(early.is_err());
        // Silent past the deadman: force suffices, and the old holder is named.
        let late = s.acquire(2, "bob", true, None, t0 + 2 * S, 2_000_000_000);
        assert_eq!(late.map(|a| a.taken_from), Ok(Some((1, "ann".to_owned()))));
        // Global actions: anyone while nobody holds the lease, else only the holder.
        assert!(s.need_lease_if_held(1).is_err());
        assert!(s.need_lease_if_held(2).is_ok());
        let _ = s.drop_lease_of(2);
        assert!(s.need_lease_if_held(1).is_ok());
    }

    #[test]
    fn an_empty_code_confirms_nothing() {
        let t0 = Instant::now();
        let mut s = Safety::new(S, 1.0, "");
        assert!(s.acquire(1, "ann", false, None, t0, 0).is_ok());
        assert!(s.acquire(2, "bob", true, Some(""), t0, 0).is_err());
    }

    #[test]
    fn long_names_are_cut() {
        let mut s = Safety::new(S, 1.0, CODE);
        let long = "x".repeat(10_000);
        assert!(s.acquire(1, &long, false, None, Instant::now(), 0).is_ok());
        assert_eq!(
            s.controller_name().map(|n| n.chars().count()),
            Some(MAX_NAME_CHARS)
        );
    }

    #[test]
    fn a_stalled_downlink_stops_the_robot_while_heartbeats_arrive() {
        let t0 = Instant::now();
        let mut s = Safety::new(S, 1.0, CODE);
        assert!(s.acquire(1, "ann", false, None, t0, 0).is_ok());
        // Heartbeats keep coming (the uplink is fresh) but the console shows only t = 0.5 s.
        s.seen(1, 500_000_000);
        s.heard(1, t0 + 2 * S, 2_000_000_000);
        let why = s.deadman_reason(t0 + 2 * S, 2_000_000_000);
        assert!(why.is_some_and(|w| w.contains("downlink stalled")));
        check_scale(&s, t0, 2.0, 2.0, 0.0);
        // A fresh echo brings the robot back; a viewer's echo counts for nothing.
        s.seen(2, 2_000_000_000);
        assert!(s.deadman_reason(t0 + 2 * S, 2_000_000_000).is_some());
        s.seen(1, 1_900_000_000);
        assert!(s.deadman_reason(t0 + 2 * S, 2_000_000_000).is_none());
        check_scale(&s, t0, 2.0, 2.0, 1.0);
        // Back from a replay the echo is forgotten until the next one.
        s.forget_echo();
        assert_eq!(s.echo_lag(10_000_000_000), None);
    }

    #[test]
    fn a_headless_run_never_times_out() {
        let t0 = Instant::now();
        let mut s = Safety::new(S, 1.0, CODE);
        s.headless(t0, 0);
        assert!(s.deadman_reason(t0 + 1000 * S, 10u64.pow(12)).is_none());
    }
}
