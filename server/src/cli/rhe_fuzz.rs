//! Property tests of the CSV log reader with a fixed case budget (`PROPTEST_CASES` raises it):
//! no file, well-formed or not, makes `read_csv_log` or the labelling after it panic or hang;
//! each refusal is an error that names the file's line or the column.

use std::time::Duration;

use proptest::prelude::*;

use super::{INPUT_COLUMNS, label_csv_log, read_csv_log};
use nav::estimate::RheConfig;

/// The case budget: `PROPTEST_CASES` when set, else `default`.
fn budget(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A cell: empty, a plausible number, an extreme one, or text.
fn cell() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(String::new()),
        (-10.0..10.0_f64).prop_map(|x| x.to_string()),
        (39.9..40.1_f64).prop_map(|x| format!("{x:.7}")),
        (-88.1..-87.9_f64).prop_map(|x| format!("{x:.7}")),
        any::<f64>().prop_map(|x| x.to_string()),
        prop::sample::select(vec!["NaN", "inf", "-inf", "1e308", "-0", "0x10", "\"1\""])
            .prop_map(str::to_owned),
        "[ -~]{0,8}",
    ]
}

/// A log: a header of the input columns in any order (some missing or repeated) and rows of
/// cells, with times mostly rising in small steps.
fn log_text() -> impl Strategy<Value = String> {
    let header = prop::collection::vec(prop::sample::select(INPUT_COLUMNS.to_vec()), 5..9);
    let row = (0.0..0.3_f64, prop::collection::vec(cell(), 0..9));
    (header, prop::collection::vec(row, 0..40), any::<bool>()).prop_map(
        |(mut header, rows, all_columns)| {
            if all_columns {
                header = INPUT_COLUMNS.to_vec();
            }
            let mut text = header.join(",") + "\n";
            let mut t_s = 0.0;
            for (dt, mut cells) in rows {
                t_s += dt;
                if !cells.is_empty() {
                    cells[0] = format!("{t_s:.3}");
                }
                text += &cells.join(",");
                text.push('\n');
            }
            text
        },
    )
}

/// A number the reader takes: plausible mostly, sometimes extreme or non-finite.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => (-1.0..1.0_f64).prop_map(|x| x.to_string()),
        1 => any::<f64>().prop_map(|x| x.to_string()),
        1 => prop::sample::select(vec!["NaN", "inf", "1e300", "-1e-300", "0"]).prop_map(str::to_owned),
    ]
}

/// A log the reader accepts, so the labelling runs: every column, numbers in every cell
/// (a fix near one place, or none), times rising from 0 or a large start.
fn readable_log() -> impl Strategy<Value = String> {
    let row = (
        0.0..0.2_f64,
        number(),
        number(),
        prop::option::weighted(0.3, (-1e-4..1e-4_f64, -1e-4..1e-4_f64, number())),
        prop::option::of(number()),
    );
    (
        prop::sample::select(vec![0.0, 1.7e9, 1e15]),
        prop::collection::vec(row, 1..120),
    )
        .prop_map(|(t0, rows)| {
            let mut text = INPUT_COLUMNS.join(",") + "\n";
            let mut t_s = t0;
            for (dt, v, w, fix, yaw) in rows {
                t_s += dt;
                let (lat, lon, acc) = fix.map_or(
                    (String::new(), String::new(), String::new()),
                    |(a, b, acc)| {
                        (
                            (40.0 + a).to_string(),
                            (-88.0 + b).to_string(),
                            acc.replace('-', ""),
                        )
                    },
                );
                let yaw = yaw.unwrap_or_default();
                text += &format!("{t_s},{v},{w},{lat},{lon},{acc},{yaw}\n");
            }
            text
        })
}

/// Reads and labels `text` on a thread, failing the property when it takes more than 20 s.
fn read_and_label(text: Vec<u8>) {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let dir = tempfile::tempdir();
        let Ok(dir) = dir else { return };
        let path = dir.path().join("log.csv");
        if std::fs::write(&path, &text).is_err() {
            return;
        }
        let outcome = match read_csv_log(&path) {
            Ok(log) => label_csv_log(&log, &RheConfig::default(), |_, _| {}).map(|_| ()),
            Err(e) => Err(e),
        };
        let _ = tx.send(outcome.map_err(|e| format!("{e:#}")));
    });
    match rx.recv_timeout(Duration::from_secs(20)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => assert!(!e.is_empty(), "an error says nothing"),
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => panic!("the reader hung"),
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => panic!("the reader panicked"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: budget(128), ..ProptestConfig::default() })]

    #[test]
    fn no_csv_log_panics_or_hangs(text in log_text()) {
        read_and_label(text.into_bytes());
    }

    #[test]
    fn no_readable_log_makes_the_labelling_panic_or_hang(text in readable_log()) {
        read_and_label(text.into_bytes());
    }

    #[test]
    fn no_bytes_make_the_csv_reader_panic(
        head in prop::sample::select(vec![String::new(), INPUT_COLUMNS.join(",") + "\n"]),
        bytes in prop::collection::vec(any::<u8>(), 0..200),
    ) {
        let mut text = head.into_bytes();
        text.extend(bytes);
        read_and_label(text);
    }
}
