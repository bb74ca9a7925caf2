//! The server's layering, checked: `cargo test -p server layers`. It reads every source file
//! of the crate (test modules left out: a test may use what it likes), collects the modules
//! each one names through `crate::` and `super::` paths, and checks that
//! - every dependency between top-level modules points down the layer order of
//!   [`LAYERS`] (so no cycle can form among them), and
//! - inside each top-level module, the submodules depend on each other without a cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The top-level modules, lowest layer first; a module may use only modules of lower layers.
const LAYERS: [&[&str]; 8] = [
    &["inbox", "priority"],
    &["sinks"],
    &["schemas"],
    &["recording", "store"],
    &["sources", "perception", "review", "export"],
    &["pipeline"],
    &["http", "import"],
    &["cli"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module path of a file: `a/b.rs` and `a/b/mod.rs` are `["a", "b"]`.
fn module_path(root: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(root).unwrap_or(file).with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts
        .last()
        .is_some_and(|l| l == "mod" || l == "lib" || l == "main")
    {
        parts.pop();
    }
    parts
}

/// The text of a file without its test modules (from a `#[cfg(test)]` on, which in this
/// crate always closes a file) and without comment lines.
fn code_of(text: &str) -> String {
    let body = text.split("#[cfg(test)]").next().unwrap_or("");
    body.lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The module paths (two segments at most) a piece of code names after `prefix`.
fn named_after(code: &str, prefix: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find(prefix) {
        let before = rest[..i].chars().last();
        rest = &rest[i + prefix.len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            // `crate::{a, b::c}`: each entry at the group's top level.
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                out.push(segments(item.trim()));
            }
        } else {
            out.push(segments(rest));
        }
    }
    out.retain(|p| !p.is_empty());
    out
}

fn segments(s: &str) -> Vec<String> {
    s.split("::")
        .take(2)
        .map(|seg| {
            seg.chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect::<String>()
        })
        .take_while(|seg| !seg.is_empty() && seg != "self")
        .collect()
}

/// Module (two segments at most) → the paths it names (two segments at most).
fn edges() -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&root, &mut files);
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for f in files {
        let module = module_path(&root, &f);
        if module.first().is_none_or(|m| m == "layers")
            || module.last().is_some_and(|m| m == "tests")
        {
            continue;
        }
        let code = code_of(&std::fs::read_to_string(&f).unwrap_or_default());
        let mut named = named_after(&code, "crate::");
        // `super::x` in module `a::b` (file `a/b.rs` or `a/b/mod.rs`) names `a::x`.
        let parent = module[..module.len().saturating_sub(1)].to_vec();
        for s in named_after(&code, "super::") {
            let mut p = parent.clone();
            p.extend(s);
            named.push(p);
        }
        let entry = edges
            .entry(module.iter().take(2).cloned().collect())
            .or_default();
        for n in named {
            entry.insert(n.into_iter().take(2).collect());
        }
    }
    edges
}

#[test]
fn dependencies_point_down_the_layers() {
    let edges = edges();
    assert!(edges.len() > 20, "read only {} modules", edges.len());
    let mut wrong = Vec::new();
    for (from, tos) in &edges {
        let Some(a) = from.first() else { continue };
        let la = layer_of(a);
        assert!(la.is_some(), "module {a} is not in LAYERS");
        for to in tos {
            let Some(b) = to.first() else { continue };
            // A crate-root item (`crate::VERSION`) sits below every layer.
            if a == b || b.starts_with(|c: char| c.is_ascii_uppercase()) {
                continue;
            }
            match (la, layer_of(b)) {
                (Some(x), Some(y)) if y < x => {}
                _ => wrong.push(format!("{} → {}", from.join("::"), to.join("::"))),
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "dependencies against the layers:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn submodules_have_no_cycle() {
    let edges = edges();
    // The graph among the submodules of each top-level module.
    let mut graph: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (from, tos) in &edges {
        for to in tos {
            if from.len() == 2 && to.len() == 2 && from[0] == to[0] && from != to {
                graph.entry(from.clone()).or_default().insert(to.clone());
            }
        }
    }
    // Depth-first search; a node met again on the current path closes a cycle.
    fn visit(
        n: &Vec<String>,
        g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        path: &mut Vec<Vec<String>>,
        done: &mut BTreeSet<Vec<String>>,
    ) -> Option<String> {
        if let Some(i) = path.iter().position(|p| p == n) {
            let cycle: Vec<String> = path[i..].iter().map(|p| p.join("::")).collect();
            return Some(format!("{} → {}", cycle.join(" → "), n.join("::")));
        }
        if !done.insert(n.clone()) {
            return None;
        }
        path.push(n.clone());
        for m in g.get(n).into_iter().flatten() {
            if let Some(c) = visit(m, g, path, done) {
                return Some(c);
            }
        }
        path.pop();
        None
    }
    let mut done = BTreeSet::new();
    for n in graph.keys() {
        let mut path = Vec::new();
        if let Some(c) = visit(n, &graph, &mut path, &mut done) {
            panic!("a cycle among submodules: {c}");
        }
    }
}

#[test]
fn the_reader_sees_each_form_of_path() {
    let code = "use crate::{inbox::Handle, sinks};\nlet x = crate::pipeline::Params;\n";
    let got = named_after(code, "crate::");
    assert_eq!(
        got,
        vec![
            vec!["inbox".to_owned(), "Handle".to_owned()],
            vec!["sinks".to_owned()],
            vec!["pipeline".to_owned(), "Params".to_owned()],
        ]
    );
}
