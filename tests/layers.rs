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

/// The names a `super::` (or `crate::<folder>::`) path at the start of `rest` leads to: one
/// name, or each item of a `{a::b, c}` group.
fn names_after(rest: &str) -> Vec<String> {
    let ident = |t: &str| -> String {
        t.trim_start()
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    if let Some(group) = rest.strip_prefix('{') {
        let (mut depth, mut items, mut start) = (0usize, vec![], 0usize);
        for (i, c) in group.char_indices() {
            match c {
                '{' => depth += 1,
                '}' if depth == 0 => {
                    items.push(&group[start..i]);
                    break;
                }
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    items.push(&group[start..i]);
                    start = i + 1;
                }
                _ => {}
            }
        }
        return items.into_iter().map(ident).collect();
    }
    vec![ident(rest)]
}

/// For each folder under `src` (a module with parts): its child modules -> the sibling
/// modules each names with `super::` (or the folder's own `crate::` path). A folder's own
/// `mod.rs` is its parent, not a sibling: children use what it declares.
fn folder_graphs(src: &Path) -> BTreeMap<String, BTreeMap<String, BTreeSet<String>>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .collect();
        let rel = dir
            .strip_prefix(src)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let own_path = format!("crate::{}::", rel.replace('/', "::"));
        let mut children: BTreeMap<String, Vec<std::path::PathBuf>> = BTreeMap::new();
        for p in &entries {
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                stack.push(p.clone());
                let mut files = vec![];
                let mut sub = vec![p.clone()];
                while let Some(d) = sub.pop() {
                    for e in std::fs::read_dir(&d).unwrap().flatten() {
                        match e.path() {
                            q if q.is_dir() => sub.push(q),
                            q => files.push(q),
                        }
                    }
                }
                children.entry(name).or_default().extend(files);
            } else if p.extension().is_some_and(|e| e == "rs")
                && !matches!(name.as_str(), "mod" | "lib" | "main" | "tests")
            {
                children.entry(name).or_default().push(p.clone());
            }
        }
        if rel.is_empty() {
            continue; // the crate's top level: `graph` reads it through `crate::` paths
        }
        let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (name, files) in &children {
            let deps = g.entry(name.clone()).or_default();
            for f in files
                .iter()
                .filter(|f| f.extension().is_some_and(|e| e == "rs"))
            {
                // A file of a sub-folder reaches its own siblings with `super::`, not these.
                let direct = f.parent() == Some(dir.as_path());
                let code = code_of(&std::fs::read_to_string(f).unwrap());
                let mut refs = vec![];
                if direct {
                    for (i, _) in code.match_indices("super::") {
                        if code[..i].ends_with("super::") {
                            continue; // super::super:: leaves the folder
                        }
                        refs.extend(names_after(&code[i + 7..]));
                    }
                }
                for (i, _) in code.match_indices(own_path.as_str()) {
                    refs.extend(names_after(&code[i + own_path.len()..]));
                }
                for r in refs {
                    if r != *name && children.contains_key(&r) {
                        deps.insert(r);
                    }
                }
            }
        }
        out.insert(rel, g);
    }
    out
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

/// The workspace's crates below the tools, and the tools (every crate on the runtime that
/// the binary enables), as folders.
const CRATES: &[&str] = &["runtime", "plant", "loops", "stack"];
const TOOLS: &[&str] = &[
    "plot",
    "bench",
    "tools/record",
    "tools/mavlink",
    "tools/watch",
    "tools/zenoh",
    "tools/campaign",
];

#[test]
fn no_module_of_any_crate_imports_one_that_imports_it_back() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for krate in CRATES.iter().chain(TOOLS).chain(["."].iter()) {
        let g = graph(&root.join(krate).join("src"));
        // (campaign is one file: nothing to read.)
        let one_file = *krate == "tools/campaign";
        assert!(one_file || !g.is_empty(), "{krate}: the graph was read");
        for m in g.keys() {
            if let Some(cycle) = path(&g, m, m) {
                panic!("{krate}: import circle: {}", cycle.join(" -> "));
            }
        }
    }
    // Inside folders too: the siblings of a folder import one way.
    for krate in CRATES.iter().chain(TOOLS).chain(["."].iter()) {
        for (folder, g) in folder_graphs(&root.join(krate).join("src")) {
            for m in g.keys() {
                if let Some(cycle) = path(&g, m, m) {
                    panic!(
                        "{krate}/src/{folder}: import circle: {}",
                        cycle.join(" -> ")
                    );
                }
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
    assert_eq!(
        names_after("{files::ledger_bin, NodeError}"),
        ["files", "NodeError"]
    );
    assert_eq!(names_after("context::Ports;"), ["context"]);
}

#[test]
fn the_folder_reader_sees_a_circle_through_super() {
    let dir = std::env::temp_dir().join(format!("fl-layers-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("node")).unwrap();
    std::fs::write(dir.join("node/mod.rs"), "mod a;\nmod b;\nmod c;\n").unwrap();
    std::fs::write(dir.join("node/a.rs"), "use super::{b::X, Thing};\n").unwrap();
    std::fs::write(dir.join("node/b.rs"), "use crate::node::c::Y;\n").unwrap();
    std::fs::write(dir.join("node/c.rs"), "fn f() { super::a::g() }\n").unwrap();
    let g = &folder_graphs(&dir)["node"];
    assert_eq!(path(g, "a", "a").unwrap(), ["a", "b", "c", "a"]);
    std::fs::write(dir.join("node/c.rs"), "fn f() {}\n").unwrap();
    assert!(path(&folder_graphs(&dir)["node"], "a", "a").is_none());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The flightloop crates crate `dir`'s manifest depends on (normal dependencies only).
fn ours_of(dir: &Path) -> BTreeSet<String> {
    let text = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    v.get("dependencies")
        .and_then(|d| d.as_table())
        .map(|t| {
            t.keys()
                .filter(|k| k.starts_with("flightloop-"))
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn the_crates_depend_the_way_the_layout_says() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let set = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<BTreeSet<_>>();
    // The generic machinery and the pure physics and laws depend on none of ours.
    for k in ["runtime", "plant", "loops"] {
        assert_eq!(ours_of(&root.join(k)), set(&[]), "{k}");
    }
    // The flight stack: the runtime, the physics and the laws; nothing of the tools.
    assert_eq!(
        ours_of(&root.join("stack")),
        set(&["flightloop-runtime", "flightloop-plant", "flightloop-loops"])
    );
    // A tool stands on the runtime, and on the stack only where it must know flight; none
    // on another tool or the binary.
    for k in TOOLS {
        let deps = ours_of(&root.join(k));
        assert!(deps.contains("flightloop-runtime"), "{k}: {deps:?}");
        let stray: Vec<_> = deps
            .iter()
            .filter(|d| {
                !matches!(
                    d.as_str(),
                    "flightloop-runtime"
                        | "flightloop-stack"
                        | "flightloop-plant"
                        | "flightloop-plot"
                )
            })
            .collect();
        assert!(stray.is_empty(), "{k} depends on {stray:?}");
    }
}
