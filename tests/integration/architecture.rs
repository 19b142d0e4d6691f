//! The layering of `docs/architecture.md`, checked: no import cycle between the files of a
//! crate. Every `crate::`, `super::` and `self::` path a file names (in `use` declarations,
//! braces expanded, and inline in code) is an edge to the file that holds the module it
//! reaches; a module naming its own children (`pub use child::X`, `child::f()`) is not one (they
//! are its parts). The
//! graph's strongly connected components of more than one file are the cycles, each printed.
//! The test modules at the foot of a file (`#[cfg(test)] mod tests`) are left out: their
//! `super` is the file itself.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Text without comments (line and block), strings and char literals blanked: what is left
/// names only code.
fn code_only(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                i += 2;
                while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                    i += 1;
                }
                i += 2;
            }
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
                out.push_str("\"\"");
            }
            c => {
                out.push(c as char);
                i += 1;
            }
        }
    }
    out
}

/// `a::{b, c::{d, e as f}, g}` → `a::b`, `a::c::d`, `a::c::e`, `a::g`.
fn expand(tree: &str) -> Vec<String> {
    let words: Vec<&str> = tree.split_whitespace().collect();
    let mut tree = words.join(" ");
    for sep in ["::", "{", "}", ","] {
        tree = tree
            .replace(&format!(" {sep}"), sep)
            .replace(&format!("{sep} "), sep);
    }
    expand_tight(&tree)
}

fn expand_tight(tree: &str) -> Vec<String> {
    let Some(open) = tree.find('{') else {
        let path = tree.split(" as ").next().unwrap_or(tree);
        return vec![path.trim_end_matches("::").to_string()];
    };
    let prefix = &tree[..open];
    let inner = &tree[open + 1..tree.len().saturating_sub(1)];
    let mut parts = Vec::new();
    let (mut depth, mut start) = (0, 0);
    for (i, c) in inner.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&inner[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&inner[start..]);
    parts
        .into_iter()
        .filter(|p| !p.is_empty())
        .flat_map(|p| expand_tight(p).into_iter().map(|s| format!("{prefix}{s}")))
        .collect()
}

/// The module path of a file (`src/tui/app.rs` → `["tui", "app"]`).
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut m: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(m.last().map(String::as_str), Some("mod" | "lib" | "main")) {
        m.pop();
    }
    m
}

/// The file that holds the deepest module of `path` (absolute segments from the crate root).
fn file_of(src: &Path, path: &[String]) -> Option<PathBuf> {
    let mut dir = src.to_path_buf();
    let mut found = src.join("lib.rs").exists().then(|| src.join("lib.rs"));
    for seg in path {
        let (file, modrs) = (dir.join(format!("{seg}.rs")), dir.join(seg).join("mod.rs"));
        if file.exists() {
            found = Some(file);
        } else if modrs.exists() {
            found = Some(modrs);
        } else {
            break;
        }
        dir = dir.join(seg);
    }
    found
}

/// Whether `file` is a module with children: `lib.rs`, a `mod.rs`, or `x.rs` beside `x/`.
fn owns(file: &Path) -> bool {
    matches!(
        file.file_name().and_then(|n| n.to_str()),
        Some("mod.rs" | "lib.rs" | "main.rs")
    ) || file.with_extension("").is_dir()
}

/// The files of `src` each file names.
fn edges(src: &Path) -> BTreeMap<PathBuf, BTreeSet<PathBuf>> {
    let mut files = Vec::new();
    let mut dirs = vec![src.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                files.push(p);
            }
        }
    }
    let mut graph = BTreeMap::new();
    for file in files {
        let text = std::fs::read_to_string(&file).unwrap();
        let text = match text.find("#[cfg(test)]\nmod tests") {
            Some(at) => &text[..at],
            None => &text[..],
        };
        let code = code_only(text);
        let here = module_of(src, &file);
        let mut paths = Vec::new();
        // `use` declarations, braces expanded.
        let mut rest = code.as_str();
        while let Some(at) = rest.find("use ") {
            let before = rest[..at].chars().last();
            let after = &rest[at + 4..];
            rest = after;
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            let Some(end) = after.find(';') else { break };
            paths.extend(expand(&after[..end]));
        }
        // Paths in code.
        for (i, _) in code.match_indices("::") {
            let start = code[..i]
                .rfind(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .map_or(0, |s| s + 1);
            let end = code[i..]
                .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .map_or(code.len(), |e| i + e);
            let p = &code[start..end];
            if p.starts_with("crate::") || p.starts_with("super::") || p.starts_with("self::") {
                paths.push(p.to_string());
            }
        }
        let mut to = BTreeSet::new();
        for p in paths {
            let mut segs: Vec<String> = p.split("::").map(str::to_string).collect();
            let mut base = match segs.first().map(String::as_str) {
                Some("crate") => Vec::new(),
                Some("super") => {
                    let mut b = here.clone();
                    while segs.first().is_some_and(|s| s == "super") {
                        b.pop();
                        segs.remove(0);
                    }
                    segs.insert(0, String::new());
                    b
                }
                Some("self") => here.clone(),
                _ => continue,
            };
            base.extend(segs.into_iter().skip(1).filter(|s| !s.is_empty()));
            // A module's own children (and theirs) are its parts, not its dependencies.
            let own_part = base.len() > here.len() && base.starts_with(&here) && owns(&file);
            if let Some(target) = file_of(src, &base).filter(|_| !own_part) {
                if target != file {
                    to.insert(target);
                }
            }
        }
        graph.insert(file, to);
    }
    graph
}

/// Strongly connected components of more than one node (Tarjan).
fn cycles(graph: &BTreeMap<PathBuf, BTreeSet<PathBuf>>) -> Vec<Vec<PathBuf>> {
    struct T<'a> {
        g: &'a BTreeMap<PathBuf, BTreeSet<PathBuf>>,
        index: BTreeMap<&'a PathBuf, usize>,
        low: BTreeMap<&'a PathBuf, usize>,
        stack: Vec<&'a PathBuf>,
        on: BTreeSet<&'a PathBuf>,
        out: Vec<Vec<PathBuf>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a PathBuf) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        for w in t.g.get(v).into_iter().flatten() {
            let Some((w, _)) = t.g.get_key_value(w) else {
                continue;
            };
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                comp.push(w.clone());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t = T {
        g: graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in graph.keys() {
        if !t.index.contains_key(v) {
            visit(&mut t, v);
        }
    }
    t.out
}

fn check_crate(src: &Path) -> Vec<String> {
    let root = src.parent().unwrap();
    cycles(&edges(src))
        .into_iter()
        .map(|c| {
            c.iter()
                .map(|p| p.strip_prefix(root).unwrap().display().to_string())
                .collect::<Vec<_>>()
                .join(" ↔ ")
        })
        .collect()
}

#[test]
fn no_file_imports_a_file_that_imports_it_back() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut found = check_crate(&root.join("src"));
    found.extend(check_crate(&root.join("crates/ppybench-core/src")));
    assert!(
        found.is_empty(),
        "import cycles between files (docs/architecture.md, Layers):\n  {}",
        found.join("\n  ")
    );
}

#[test]
fn the_checker_sees_a_cycle_and_expands_use_trees() {
    assert_eq!(
        expand("crate::a::{b, c::{d, e as f}, g}"),
        [
            "crate::a::b",
            "crate::a::c::d",
            "crate::a::c::e",
            "crate::a::g"
        ]
    );
    let dir = std::env::temp_dir().join(format!("ppybench-arch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("src/m")).unwrap();
    std::fs::write(dir.join("src/lib.rs"), "pub mod m;\n").unwrap();
    std::fs::write(
        dir.join("src/m/mod.rs"),
        "pub mod a;\npub mod b;\npub use a::X;\n",
    )
    .unwrap();
    std::fs::write(dir.join("src/m/a.rs"), "use super::b::Y;\npub struct X;\n").unwrap();
    std::fs::write(
        dir.join("src/m/b.rs"),
        "pub struct Y;\nfn f() { let _ = crate::m::a::X; }\n",
    )
    .unwrap();
    let found = check_crate(&dir.join("src"));
    assert_eq!(found, ["src/m/a.rs ↔ src/m/b.rs"], "{found:?}");
    std::fs::write(dir.join("src/m/b.rs"), "pub struct Y;\n").unwrap();
    assert!(check_crate(&dir.join("src")).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
