//! Every crate's modules import one way: no module reaches, through `crate::` paths, a
//! module that reaches it back. Test modules are left out (a test may build a report to
//! feed the analysis it tests). The crate graph itself is one way by Cargo's rules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// `text` without `#[cfg(test)] mod x { ... }` blocks, `mod x;` test declarations and
/// line comments.
fn code_of(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(k) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..k]);
        let after = rest[k + "#[cfg(test)]".len()..].trim_start();
        if let Some(m) = after.strip_prefix("mod ") {
            let end = m.find(['{', ';']).unwrap_or(m.len());
            if m[end..].starts_with(';') {
                rest = &m[end + 1..];
                continue;
            }
            let mut depth = 0usize;
            let mut stop = m.len();
            for (i, c) in m[end..].char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' => {
                        depth -= 1;
                        if depth == 0 {
                            stop = end + i + 1;
                            break;
                        }
                    }
                    _ => {}
                }
            }
            rest = &m[stop..];
        } else {
            rest = after;
        }
    }
    out.push_str(rest);
    out.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Top-level module -> the top-level modules its code names with `crate::`.
fn graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let rel = p.strip_prefix(src).unwrap().to_string_lossy().into_owned();
            let root_file = rel == "lib.rs" || rel == "main.rs" || rel.starts_with("bin/");
            if !rel.ends_with(".rs") || root_file || rel.ends_with("/tests.rs") {
                continue;
            }
            let top = rel.split('/').next().unwrap().trim_end_matches(".rs");
            let code = code_of(&std::fs::read_to_string(&p).unwrap());
            let deps = g.entry(top.to_string()).or_default();
            for (i, _) in code.match_indices("crate::") {
                let name: String = code[i + 7..]
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if name != top && !name.is_empty() {
                    deps.insert(name);
                }
            }
        }
    }
    g
}

/// A path from `from` to `to` in `g`, if any.
fn path(g: &BTreeMap<String, BTreeSet<String>>, from: &str, to: &str) -> Option<Vec<String>> {
    let mut seen = BTreeSet::new();
    let mut stack = vec![vec![from.to_string()]];
    while let Some(p) = stack.pop() {
        let last = p.last().unwrap().clone();
        if last == to && p.len() > 1 {
            return Some(p);
        }
        if !seen.insert(last.clone()) {
            continue;
        }
        for d in g.get(&last).into_iter().flatten() {
            let mut q = p.clone();
            q.push(d.clone());
            stack.push(q);
        }
    }
    None
}

#[test]
fn no_module_of_any_crate_imports_one_that_imports_it_back() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for krate in ["runtime", "plant", "loops", "stack", "plot", "bench", "."] {
        let g = graph(&root.join(krate).join("src"));
        // (plot and bench are one file each: nothing to read.)
        let one_file = matches!(krate, "plot" | "bench");
        assert!(one_file || !g.is_empty(), "{krate}: the graph was read");
        for m in g.keys() {
            if let Some(cycle) = path(&g, m, m) {
                panic!("{krate}: import circle: {}", cycle.join(" -> "));
            }
        }
    }
    // The runtime's layers as the design names them, bottom to top.
    let g = graph(&root.join("runtime/src"));
    assert!(g.len() > 15, "{g:?}");
    for (low, high) in [
        ("msg", "bus"),
        ("bus", "port"),
        ("fault", "port"),
        ("port", "node"),
    ] {
        assert!(g[high].contains(low), "{high} uses {low}");
    }
}

#[test]
fn the_cycle_finder_finds_a_cycle() {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    g.entry("a".into()).or_default().insert("b".into());
    g.entry("b".into()).or_default().insert("c".into());
    g.entry("c".into()).or_default().insert("a".into());
    assert_eq!(path(&g, "a", "a").unwrap(), ["a", "b", "c", "a"]);
    g.get_mut("c").unwrap().clear();
    assert!(path(&g, "a", "a").is_none());
    let code = code_of(
        "use crate::x;\n#[cfg(test)]\nmod tests {\n use crate::y;\n}\nfn f() {} // crate::z\n",
    );
    assert!(code.contains("crate::x") && !code.contains("crate::y") && !code.contains("crate::z"));
}
