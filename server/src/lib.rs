//! The console server's library: the pipeline, its sources and sinks, the wire schemas, the
//! HTTP API and the command-line tools. The `wayfaster` binary is a thin entry over [`cli`].

pub mod api;
pub mod cli;
pub mod perception;
pub mod pipeline;
pub mod recording;
pub mod schemas;
pub mod sinks;
pub mod sources;
pub mod switch;
