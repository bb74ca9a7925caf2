//! `wayfaster run`: the main job, the console on the simulator.

use std::net::SocketAddr;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address and port to serve the console on.
    #[arg(long, default_value = "0.0.0.0:8080")]
    pub bind: SocketAddr,
    /// Scenario to simulate.
    #[arg(long, default_value = "belltower")]
    pub scenario: String,
    /// Robot profile.
    #[arg(long, default_value = "terrasentia")]
    pub robot: String,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    println!("wayfaster {}", env!("CARGO_PKG_VERSION"));
    println!(
        "will serve the console at http://{} (WebSocket /ws) on scenario {} with robot {}",
        args.bind, args.scenario, args.robot
    );
    Ok(())
}
