//! The writer's pacing of one client: the in-flight bound its pongs acknowledge, and the plan
//! held for a light client (decision 0029).

use std::time::{Duration, Instant};

use crate::sinks::Message;

/// What a client was sent that its pongs have not acknowledged
/// ([`protocol::limits::IN_FLIGHT_BYTES`]): each data frame is followed by a ping carrying a
/// sequence number, and a pong with number k acknowledges everything sent before ping k.
pub(super) struct InFlight {
    /// Bytes of data frames sent in all.
    sent: u64,
    /// Bytes sent before the newest acknowledged ping.
    acked: u64,
    /// The last ping's sequence number (the first is 1).
    seq: u64,
    /// The pings not yet acknowledged: (sequence number, bytes sent before it, when it was
    /// sent), oldest first.
    marks: std::collections::VecDeque<(u64, u64, Instant)>,
    /// The least round trip of a ping lately (the link's own delay, without a queue): it
    /// drifts up by 1 % of the time that passes, so a route that got longer is learnt.
    min_rtt: Option<(Duration, Instant)>,
    /// The bound now, bytes.
    bound: u64,
    /// (when, `acked` then) over the last [`Self::RATE_WINDOW`], oldest first.
    samples: std::collections::VecDeque<(Instant, u64)>,
}

impl Default for InFlight {
    fn default() -> Self {
        Self {
            sent: 0,
            acked: 0,
            seq: 0,
            marks: std::collections::VecDeque::new(),
            bound: Self::FLOOR,
            samples: std::collections::VecDeque::new(),
            min_rtt: None,
        }
    }
}

impl InFlight {
    const FLOOR: u64 = protocol::limits::IN_FLIGHT_BYTES as u64;

    /// The span over which the acknowledged rate is measured: short, so that a link that slows
    /// down shrinks the bound within half a second.
    const RATE_WINDOW: Duration = Duration::from_millis(500);

    /// Sets the bound: the rate the client acknowledged over the last [`Self::RATE_WINDOW`]
    /// times the link's own round trip plus the target delay (what the link holds, and the
    /// target's worth queued), at least the floor. (A bound that also grew while pongs came
    /// back quickly served fast clients better, but left a backlog of a second when the link
    /// then fell to 1 Mbit/s: the pongs that would say so wait behind it.)
    fn retune(&mut self) {
        let base = self.min_rtt.map_or(Duration::ZERO, |(d, _)| d);
        let target = base + Duration::from_millis(protocol::limits::IN_FLIGHT_DELAY_MS);
        let now = Instant::now();
        let Some(&(t0, acked0)) = self.samples.front() else {
            return;
        };
        // Too short a span says nothing yet; the bound stays.
        let secs = now.duration_since(t0).as_secs_f64();
        if secs < 0.1 {
            return;
        }
        let rate = (self.acked - acked0) as f64 / secs;
        self.bound = ((rate * target.as_secs_f64()) as u64).max(Self::FLOOR);
    }

    /// Notes what is acknowledged now, for the rate over the last [`Self::RATE_WINDOW`].
    fn sample(&mut self) {
        let now = Instant::now();
        self.samples.push_back((now, self.acked));
        while self
            .samples
            .front()
            .is_some_and(|(t, _)| now.duration_since(*t) > Self::RATE_WINDOW)
        {
            self.samples.pop_front();
        }
    }

    /// Pings not yet acknowledged are kept up to this many; past it (a client that never
    /// answers) no more are sent, and it gets only state.
    const MAX_MARKS: usize = 1024;

    /// Counts a data frame of `len` bytes; the payload of the ping to send after it, if any.
    pub(super) fn sent(&mut self, len: usize) -> Option<bytes::Bytes> {
        self.sent += len as u64;
        if self.marks.len() >= Self::MAX_MARKS {
            return None;
        }
        self.seq += 1;
        self.marks.push_back((self.seq, self.sent, Instant::now()));
        Some(bytes::Bytes::copy_from_slice(&self.seq.to_le_bytes()))
    }

    /// Whether the unacknowledged bytes reach the bound, given the highest ping ponged.
    pub(super) fn full(&mut self, ponged: u64) -> bool {
        let before = self.acked;
        while let Some(&(seq, at, sent_at)) = self.marks.front() {
            if seq > ponged {
                break;
            }
            self.acked = at;
            self.marks.pop_front();
            let now = Instant::now();
            let rtt = now.duration_since(sent_at);
            let drifted = self
                .min_rtt
                .map_or(rtt, |(d, t)| d + now.duration_since(t) / 100);
            self.min_rtt = Some((rtt.min(drifted), now));
        }
        if self.acked != before {
            self.sample();
        }
        self.retune();
        self.sent - self.acked >= self.bound
    }
}

/// The plan held for a light client until its interval has passed.
#[derive(Default)]
pub(super) struct PlanPacer {
    pub(super) held: Option<(u32, Message)>,
    last_sent: Option<tokio::time::Instant>,
}

impl PlanPacer {
    const INTERVAL: Duration = Duration::from_millis(protocol::map_detail::PLAN_MIN_INTERVAL_MS);

    /// When the held plan may go (None when none is held; `now` when the first one is).
    pub(super) fn due_at(&self, now: tokio::time::Instant) -> Option<tokio::time::Instant> {
        self.held.as_ref()?;
        Some(self.last_sent.map_or(now, |t| t + Self::INTERVAL))
    }

    /// The held plan, if its time has come.
    pub(super) fn take_due(&mut self) -> Option<(u32, Message)> {
        let now = tokio::time::Instant::now();
        if self.due_at(now).is_some_and(|t| t <= now) {
            self.last_sent = Some(now);
            return self.held.take();
        }
        None
    }
}
