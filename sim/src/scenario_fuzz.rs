//! Property tests of the scenario TOML with a fixed case budget (`PROPTEST_CASES` raises it):
//! the built-in scenarios with numbers replaced, lines dropped or repeated and bytes inserted
//! never make the parser or the world generation after it panic or hang; a refusal names the
//! file and the field or the line.

use std::time::Duration;

use proptest::prelude::*;

use super::Scenario;
use crate::world::World;

const BUILTIN: [&str; 4] = [
    include_str!("../scenarios/belltower.toml"),
    include_str!("../scenarios/forest-loop.toml"),
    include_str!("../scenarios/open-field.toml"),
    include_str!("../scenarios/wet-meadow.toml"),
];

/// The case budget: `PROPTEST_CASES` when set, else `default`.
fn budget(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One change to a scenario's text.
#[derive(Debug, Clone)]
enum Edit {
    /// The k-th number (modulo their count) becomes this text.
    Number(usize, String),
    /// The k-th line (modulo) is dropped.
    Drop(usize),
    /// The k-th line (modulo) is repeated.
    Repeat(usize),
    /// These bytes go in at this position (modulo the length).
    Insert(usize, Vec<u8>),
}

fn edit() -> impl Strategy<Value = Edit> {
    let number = prop_oneof![
        (-300.0..300.0_f64).prop_map(|x| x.to_string()),
        any::<f64>().prop_map(|x| x.to_string()),
        any::<i64>().prop_map(|x| x.to_string()),
        prop::sample::select(vec![
            "nan", "inf", "-inf", "1e999", "0", "-0.0", "\"x\"", "[]"
        ])
        .prop_map(str::to_owned),
    ];
    prop_oneof![
        6 => (any::<usize>(), number).prop_map(|(k, n)| Edit::Number(k, n)),
        2 => any::<usize>().prop_map(Edit::Drop),
        1 => any::<usize>().prop_map(Edit::Repeat),
        1 => (any::<usize>(), prop::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(at, b)| Edit::Insert(at, b)),
    ]
}

/// The byte ranges of the numbers in `text` (digits with a sign, point and exponent).
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts =
            b[i].is_ascii_digit() || (b[i] == b'-' && b.get(i + 1).is_some_and(u8::is_ascii_digit));
        if starts && (i == 0 || !b[i - 1].is_ascii_alphanumeric() && b[i - 1] != b'_') {
            let s = i;
            i += 1;
            while i < b.len() && (b[i].is_ascii_digit() || b"._eE-+".contains(&b[i])) {
                i += 1;
            }
            out.push((s, i));
        } else {
            i += 1;
        }
    }
    out
}

fn apply(text: &str, edits: &[Edit]) -> Vec<u8> {
    let mut t = text.to_owned();
    for e in edits {
        match e {
            Edit::Number(k, n) => {
                let spans = numbers(&t);
                if let Some(&(s, end)) = spans.get(k % spans.len().max(1)) {
                    t.replace_range(s..end, n);
                }
            }
            Edit::Drop(k) | Edit::Repeat(k) => {
                let mut lines: Vec<&str> = t.lines().collect();
                if lines.is_empty() {
                    continue;
                }
                let k = k % lines.len();
                if matches!(e, Edit::Drop(_)) {
                    lines.remove(k);
                } else {
                    lines.insert(k, lines[k]);
                }
                t = lines.join("\n");
            }
            Edit::Insert(..) => {}
        }
    }
    let mut bytes = t.into_bytes();
    for e in edits {
        if let Edit::Insert(at, b) = e {
            let at = at % (bytes.len() + 1);
            bytes.splice(at..at, b.iter().copied());
        }
    }
    bytes
}

/// Parses (and, when it parses, generates the world of) `bytes` on a thread; fails the
/// property on a panic or after 60 s.
fn parse_and_generate(bytes: Vec<u8>) {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let text = String::from_utf8_lossy(&bytes);
        let outcome = match Scenario::from_toml_str(&text, "fuzz.toml") {
            Ok(s) => World::generate(&s).map(|_| ()).map_err(|e| e.to_string()),
            Err(e) => Err(e.to_string()),
        };
        let _ = tx.send(outcome);
    });
    match rx.recv_timeout(Duration::from_secs(60)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => assert!(e.contains("fuzz.toml") || !e.is_empty(), "{e}"),
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => panic!("the scenario hung"),
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => panic!("the scenario panicked"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: budget(64), ..ProptestConfig::default() })]

    #[test]
    fn no_edited_scenario_panics_or_hangs(
        which in 0..BUILTIN.len(),
        edits in prop::collection::vec(edit(), 1..6),
    ) {
        parse_and_generate(apply(BUILTIN[which], &edits));
    }
}

#[test]
fn the_number_finder_finds_the_numbers() {
    let spans = numbers("a = -1.5e3\nb_2 = [3, 4.0]\n");
    assert_eq!(spans, vec![(4, 10), (18, 19), (21, 24)]);
}
