//! The bounds on what one request or one connection may cost the server: every number here is
//! enforced by the server and listed in docs/protocol.md's limits table.

/// One bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limit {
    /// What is bounded.
    pub name: &'static str,
    /// The bound.
    pub value: u64,
    /// Its unit.
    pub unit: &'static str,
    /// What happens at the bound.
    pub meaning: &'static str,
}

/// Connected WebSocket clients; the next upgrade is refused with 503.
pub const MAX_CLIENTS: usize = 32;
/// Characters of a client's display name (`?name=` or `/control/acquire`'s `name`); longer
/// names are cut.
pub const MAX_NAME_CHARS: usize = 64;
/// Bytes of one client frame; a larger one closes the connection with 1009.
pub const MAX_CLIENT_FRAME_BYTES: usize = 1 << 20;
/// Channels one client may advertise (`advertise`); more are refused with an error status.
pub const MAX_CLIENT_CHANNELS: usize = 64;
/// Subscriptions one client may hold; one per server channel, so the registry bounds them too.
pub const MAX_SUBSCRIPTIONS: usize = 256;
/// Frames (replies, statuses) queued for one client ahead of its data.
pub const CONTROL_QUEUE_FRAMES: usize = 256;
/// Milliseconds a service reply or parameter answer waits for room in a full control queue;
/// past that the connection is closed, so no reply is dropped silently.
pub const REPLY_WAIT_MS: u64 = 2000;
/// Milliseconds without any frame from a client (the console's heartbeat is 4 Hz) after which
/// the server closes its connection; it pings every third of that.
pub const READ_TIMEOUT_MS: u64 = 10_000;
/// The least number of bytes sent to one client that its pongs have not yet acknowledged, past
/// which nothing more goes to it until they are: each channel's slot keeps its newest value,
/// and state goes first when room opens. The server pings after each data message, and a
/// client's pong comes after it has read all that went before, so this bounds what queues
/// ahead of a state message however large the link's buffers are. The bound itself is what
/// the client acknowledged in the last second times [`IN_FLIGHT_DELAY_MS`], never below this
/// (so a fast link is not held back, and a slow one queues about that long).
pub const IN_FLIGHT_BYTES: usize = 16 << 10;
/// The queueing delay the in-flight bound aims at on a link that is full, ms.
pub const IN_FLIGHT_DELAY_MS: u64 = 150;

/// Every bound, in docs/protocol.md order.
pub const LIMITS: [Limit; 9] = [
    Limit {
        name: "clients",
        value: MAX_CLIENTS as u64,
        unit: "connections",
        meaning: "the next WebSocket upgrade is refused with 503",
    },
    Limit {
        name: "name",
        value: MAX_NAME_CHARS as u64,
        unit: "characters",
        meaning: "a longer display name (`?name=`, `/control/acquire` `name`) is cut",
    },
    Limit {
        name: "client frame",
        value: MAX_CLIENT_FRAME_BYTES as u64,
        unit: "bytes",
        meaning: "a larger frame closes the connection (1009)",
    },
    Limit {
        name: "client channels",
        value: MAX_CLIENT_CHANNELS as u64,
        unit: "per connection",
        meaning: "a further `advertise` is refused with an error status",
    },
    Limit {
        name: "subscriptions",
        value: MAX_SUBSCRIPTIONS as u64,
        unit: "per connection",
        meaning: "a further `subscribe` is refused with an error status; parameter \
                  subscriptions take only the table's names",
    },
    Limit {
        name: "control queue",
        value: CONTROL_QUEUE_FRAMES as u64,
        unit: "frames per connection",
        meaning: "statuses past it are dropped; replies wait (below)",
    },
    Limit {
        name: "reply wait",
        value: REPLY_WAIT_MS,
        unit: "ms",
        meaning: "a reply that finds the control queue full this long closes the connection: \
                  a reply is never dropped silently",
    },
    Limit {
        name: "in flight",
        value: IN_FLIGHT_BYTES as u64,
        unit: "bytes per connection, at least",
        meaning: "past the bound (the bytes the client acknowledged in the last second × \
                  `IN_FLIGHT_DELAY_MS` = 150 ms, at least this) nothing more goes to it until \
                  its pongs acknowledge what it was sent; each channel keeps its newest value, \
                  and state goes first",
    },
    Limit {
        name: "read timeout",
        value: READ_TIMEOUT_MS,
        unit: "ms",
        meaning: "a client silent this long while its link also takes none of our frames (a \
                  half-open link) is closed, which drops its lease; the server pings every third \
                  of it, and data unacknowledged this long closes the socket (TCP user timeout)",
    },
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_limit_is_positive_and_named_once() {
        let mut names: Vec<_> = LIMITS.iter().map(|l| l.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), LIMITS.len());
        assert!(LIMITS.iter().all(|l| l.value > 0));
    }
}
