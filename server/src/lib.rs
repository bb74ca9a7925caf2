//! The console server's library: the pipeline, its sources and sinks, the recorder, the HTTP
//! app and the command-line tools. The `wayfaster` binary is a thin entry over [`cli`].
//!
//! Dependencies point one way (checked by the `layers` test): `protocol` (the wire contract,
//! a crate of its own) ← `inbox` ← `sinks` ← `schemas` ← `recording`, `store` ← `sources`,
//! `perception`, `review`, `export` ← `pipeline` ← `http`, `import` ← `cli`.

/// The software's version and the commit it was built from: `0.1.0 (1a2b3c4d5e6f)`.
pub const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("WAYFASTER_COMMIT"),
    ")"
);

pub mod cli;
pub mod export;
pub mod http;
pub mod import;
pub mod inbox;
pub mod perception;
pub mod pipeline;
pub mod priority;
pub mod recording;
pub mod review;
pub mod schemas;
pub mod sinks;
pub mod sources;
pub mod store;

#[cfg(test)]
mod layers;
