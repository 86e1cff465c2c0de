//! The crate's module graph has no cycles (STYLE.md: arrows point one way): every
//! `crate::…` and `super::…` path outside test code is an edge from its module to the module
//! it names; a depth-first search finds any cycle and names it. The command layer
//! (`src/commands`, `cli.rs`, `main.rs`) sits on top of the library and is left out.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Module path of a source file (`src/eval/run.rs` → `eval::run`, `src/eval/mod.rs` → `eval`).
fn module_of(rel: &str) -> String {
    rel.trim_end_matches(".rs")
        .trim_end_matches("/mod")
        .replace('/', "::")
}

fn sources(dir: &Path, root: &Path, out: &mut BTreeMap<String, String>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        let rel = p.strip_prefix(root).unwrap().to_string_lossy().to_string();
        if p.is_dir() {
            if rel != "commands" {
                sources(&p, root, out);
            }
        } else if rel.ends_with(".rs") && !["main.rs", "cli.rs", "lib.rs"].contains(&rel.as_str()) {
            let text = std::fs::read_to_string(&p).unwrap();
            // Test modules may reach anywhere.
            let code = text.split("#[cfg(test)]").next().unwrap().to_string();
            out.insert(module_of(&rel), code);
        }
    }
}

/// The module paths named in `code` (`crate::a::b`, `super::c`), resolved from `module`.
fn targets(module: &str, code: &str) -> Vec<String> {
    let mut out = Vec::new();
    for prefix in ["crate::", "super::"] {
        for (at, _) in code.match_indices(prefix) {
            // A path starts at a word boundary.
            if at > 0 {
                let before = code.as_bytes()[at - 1];
                if before.is_ascii_alphanumeric() || before == b'_' || before == b':' {
                    continue;
                }
            }
            let rest: String = code[at + prefix.len()..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            let path = if prefix == "crate::" {
                rest
            } else {
                let mut parts: Vec<&str> = module.split("::").collect();
                parts.pop();
                if parts.is_empty() {
                    rest
                } else {
                    format!("{}::{rest}", parts.join("::"))
                }
            };
            out.push(path);
        }
    }
    out
}

#[test]
fn the_module_graph_has_no_cycles() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut modules = BTreeMap::new();
    sources(&root, &root, &mut modules);
    assert!(modules.len() > 30, "found {} modules", modules.len());
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, code) in &modules {
        for path in targets(m, code) {
            let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
            // The longest prefix that is a module of the crate.
            if let Some(target) = (1..=segs.len())
                .rev()
                .map(|k| segs[..k].join("::"))
                .find(|c| modules.contains_key(c))
                && &target != m
                && !m.starts_with(&format!("{target}::"))
            {
                edges.entry(m.clone()).or_default().insert(target);
            }
        }
    }
    if let Some(cycle) = find_cycle(&edges) {
        panic!("module cycle: {}", cycle.join(" → "));
    }
}

type Graph = BTreeMap<String, BTreeSet<String>>;

/// A cycle of the graph, if it has one: depth-first search with colours, a grey node reached
/// again closes the cycle.
fn find_cycle(edges: &Graph) -> Option<Vec<String>> {
    fn visit(
        m: &str,
        edges: &Graph,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(m.to_string(), 1);
        stack.push(m.to_string());
        for t in edges.get(m).into_iter().flatten() {
            match state.get(t).copied().unwrap_or(0) {
                1 => {
                    let from = stack.iter().position(|s| s == t).unwrap();
                    let mut cycle = stack[from..].to_vec();
                    cycle.push(t.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(t, edges, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in edges.keys() {
        if state.get(m).copied().unwrap_or(0) == 0
            && let Some(c) = visit(m, edges, &mut state, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

/// The search finds a cycle when there is one (a made-up graph: a → b → c → a, d → a), none
/// in a chain, and the path reader resolves `super::` and skips other crates' paths.
#[test]
fn a_cycle_is_found_when_there_is_one() {
    let graph = |pairs: &[(&str, &str)]| -> Graph {
        let mut g = Graph::new();
        for (a, b) in pairs {
            g.entry(a.to_string()).or_default().insert(b.to_string());
        }
        g
    };
    let cycle = find_cycle(&graph(&[("a", "b"), ("b", "c"), ("c", "a"), ("d", "a")])).unwrap();
    assert_eq!(cycle.first(), cycle.last());
    assert_eq!(cycle.len(), 4, "{cycle:?}");
    assert!(find_cycle(&graph(&[("a", "b"), ("b", "c"), ("d", "c")])).is_none());
    assert_eq!(
        targets("eval::run", "use super::report::EvalResult;"),
        vec!["eval::report::EvalResult"]
    );
    assert_eq!(
        targets("sim", "x = crate::vehicle::plant::Plant;"),
        vec!["vehicle::plant::Plant"]
    );
    assert!(targets("sim", "my_crate::x").is_empty());
}
