//! The Foxglove WebSocket sink: one task per client, latest-value slots, the control lease.
