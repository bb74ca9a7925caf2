//! Exports of recordings (and of live runs) to other tools' formats: [`rerun`] writes Rerun's
//! `.rrd` for the deep review the browser console is not built for.

pub mod rerun;
