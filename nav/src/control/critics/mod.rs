//! The cost terms of the MPPI controller (eq. 3 of the paper), one per file behind one trait.
//!
//! A critic sees a chunk of [`LANES`] rollouts at once, laid out time-major (`t · LANES + lane`),
//! and adds its unweighted cost for each lane. The optimizer multiplies by the critic's weight
//! and skips disabled critics. Loops run over lanes innermost, so they vectorize.

mod collision;
mod path_heading;
mod path_position;
mod speed;
mod terminal;
mod traction_mu;
mod traction_nu;
mod turn_rate;

pub use collision::Collision;
pub use path_heading::PathHeading;
pub use path_position::PathPosition;
pub use speed::Speed;
pub use terminal::Terminal;
pub use traction_mu::TractionMu;
pub use traction_nu::TractionNu;
pub use turn_rate::TurnRate;

/// The number of rollouts a critic sees at once (one SIMD-friendly chunk).
pub const LANES: usize = 8;

/// A chunk of [`LANES`] rollouts over `steps` steps, time-major: element `t · LANES + lane`.
///
/// `v`, `omega` are the controls `u_t`; `x`, `y`, `yaw` are the states `x_{t+1}` they lead to;
/// `mu`, `nu` are the map's traction at those states. All in the map's ego frame.
#[derive(Debug, Clone, Copy)]
pub struct Lanes<'a> {
    pub steps: usize,
    pub x: &'a [f32],
    pub y: &'a [f32],
    pub yaw: &'a [f32],
    pub v: &'a [f32],
    pub omega: &'a [f32],
    pub mu: &'a [f32],
    pub nu: &'a [f32],
    /// 1 from the step whose move the footprint check refused on (the rollout ended there).
    pub hit: &'a [f32],
}

/// The reference over the horizon, one entry per step, in the map's ego frame.
///
/// Entry `t` is the desired state `x^r_{t+1}` and the desired control `u^r_t`.
#[derive(Debug, Clone, Copy)]
pub struct RefView<'a> {
    pub x: &'a [f32],
    pub y: &'a [f32],
    pub yaw: &'a [f32],
    pub v: &'a [f32],
    pub omega: &'a [f32],
}

/// One cost term. It returns unweighted costs; the optimizer applies weight and enabled flag.
pub trait Critic: Send + Sync + std::fmt::Debug {
    /// A short stable name, shown in the console.
    fn name(&self) -> &'static str;

    /// Adds this term's cost of each lane's rollout to `out[lane]`.
    fn add_cost(&self, lanes: &Lanes<'_>, reference: &RefView<'_>, out: &mut [f32; LANES]);
}

/// A critic with its weight and enabled flag.
#[derive(Debug)]
pub struct CriticSlot {
    pub critic: Box<dyn Critic>,
    pub weight: f32,
    pub enabled: bool,
}

/// The per-critic cost of the chosen trajectory, for the console.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CriticCost {
    pub name: String,
    pub enabled: bool,
    pub weight: f64,
    /// The weighted cost along the chosen trajectory (0 when disabled).
    pub cost: f64,
}

/// The squared wrapped angle difference, for f32 lanes.
///
/// The nearest whole turn is rounded with float operations only (adding and taking away 1.5·2²³
/// rounds to an integer), not `round` (a libm call on the baseline x86-64 target) or a cast to
/// an integer (scalar there), so the loop over lanes vectorizes. It is exact for
/// |d| < 2²² turns, far beyond a horizon's heading change.
#[inline]
pub(crate) fn wrapped_sq(d: f32) -> f32 {
    use std::f32::consts::TAU;
    const ROUND: f32 = 12_582_912.0;
    let x = d * (1.0 / TAU);
    let turns = if x.abs() < 4_194_304.0 {
        (x + ROUND) - ROUND
    } else {
        0.0
    };
    let w = d - TAU * turns;
    w * w
}

/// Iterates the time steps of a chunk: per step, one `[f32; LANES]` row of each named channel.
#[inline]
pub(crate) fn rows(c: &[f32]) -> impl Iterator<Item = &[f32]> {
    c.chunks_exact(LANES)
}

#[cfg(test)]
pub(crate) mod test_support {
    //! A hand-built chunk for the critics' own tests.

    use super::*;

    /// Owned data behind a [`Lanes`] and a [`RefView`].
    #[derive(Debug, Clone)]
    pub struct Chunk {
        pub steps: usize,
        pub x: Vec<f32>,
        pub y: Vec<f32>,
        pub yaw: Vec<f32>,
        pub v: Vec<f32>,
        pub omega: Vec<f32>,
        pub mu: Vec<f32>,
        pub nu: Vec<f32>,
        pub hit: Vec<f32>,
        pub rx: Vec<f32>,
        pub ry: Vec<f32>,
        pub ryaw: Vec<f32>,
        pub rv: Vec<f32>,
        pub romega: Vec<f32>,
    }

    impl Chunk {
        /// Every lane's rollout and the reference at zero, with full traction.
        pub fn zeros(steps: usize) -> Self {
            let n = steps * LANES;
            Self {
                steps,
                x: vec![0.0; n],
                y: vec![0.0; n],
                yaw: vec![0.0; n],
                v: vec![0.0; n],
                omega: vec![0.0; n],
                mu: vec![1.0; n],
                nu: vec![1.0; n],
                hit: vec![0.0; n],
                rx: vec![0.0; steps],
                ry: vec![0.0; steps],
                ryaw: vec![0.0; steps],
                rv: vec![0.0; steps],
                romega: vec![0.0; steps],
            }
        }

        /// Sets one lane's value at step `t` in a channel.
        pub fn put(channel: &mut [f32], t: usize, lane: usize, value: f32) {
            channel[t * LANES + lane] = value;
        }
    }

    /// Runs a critic on a chunk and checks each lane's cost against `want` (1e-5 relative).
    pub fn check(critic: &dyn Critic, chunk: &Chunk, want: [f32; LANES]) {
        let lanes = Lanes {
            steps: chunk.steps,
            x: &chunk.x,
            y: &chunk.y,
            yaw: &chunk.yaw,
            v: &chunk.v,
            omega: &chunk.omega,
            mu: &chunk.mu,
            nu: &chunk.nu,
            hit: &chunk.hit,
        };
        let reference = RefView {
            x: &chunk.rx,
            y: &chunk.ry,
            yaw: &chunk.ryaw,
            v: &chunk.rv,
            omega: &chunk.romega,
        };
        let mut out = [1.0; LANES];
        critic.add_cost(&lanes, &reference, &mut out);
        for (lane, (&got, &w)) in out.iter().zip(&want).enumerate() {
            // The critic adds to what is there (1.0 here).
            let got = got - 1.0;
            assert!(
                (got - w).abs() <= 1e-5 * w.abs().max(1.0),
                "{}: lane {lane}: got {got}, want {w}",
                critic.name()
            );
        }
    }
}
