//! The per-client forms of the maps (parameter `map_detail`): what a client on a weak link gets
//! instead of the published `foxglove.Grid`s and plan. The recording, the replay and a client
//! that asks for nothing keep the published form; the console asks for `compact`, and for
//! `low` in its low-bandwidth mode.

/// The level of detail a client asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MapDetail {
    /// As published: float32 fields at the map's resolution, the plan at control rate.
    #[default]
    Full,
    /// The grids' float32 fields as uint8 fractions ([`U8_FULL_SCALE`]), the plan at most every
    /// [`PLAN_MIN_INTERVAL_MS`].
    Compact,
    /// As [`MapDetail::Compact`], with `/bev/grid`'s cells [`LOW_CELL_FACTOR`] times as large
    /// on each side, each the least value of its block (so an obstacle never disappears).
    Low,
}

impl MapDetail {
    /// The parameter's value (one of `full`, `compact`, `low`; anything else is `full`).
    pub fn parse(s: &str) -> Self {
        match s {
            "compact" => Self::Compact,
            "low" => Self::Low,
            _ => Self::Full,
        }
    }

    /// The parameter's value for this level.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Compact => "compact",
            Self::Low => "low",
        }
    }
}

/// A uint8 field of a compact grid holds round(value × this), for a value in [0, 1] (μ, ν and
/// the world memory's confidence); a value outside is clamped to it and a NaN is 0.
pub const U8_FULL_SCALE: f32 = 255.0;

/// The least time between two `/mppi/plan` messages to a `compact` or `low` client, ms: the
/// console draws the rollouts at the camera's rate, not the controller's.
pub const PLAN_MIN_INTERVAL_MS: u64 = 200;

/// How many of `/bev/grid`'s cells, on each side, make one cell for a `low` client.
pub const LOW_CELL_FACTOR: u32 = 2;
