//! The library's layering (ARCHITECTURE.md): no import cycle between its top-level modules, nor
//! among the modules inside `data/` and `train/`, counted from `crate::…` / `super::…` paths
//! outside `#[cfg(test)]` modules and comments.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(rust_files(&p));
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
    out
}

/// The file's text without its test module and `//` comments.
fn code(p: &Path) -> String {
    let t = std::fs::read_to_string(p).unwrap();
    let t = match t.find("#[cfg(test)]\nmod ") {
        Some(i) => &t[..i],
        None => &t[..],
    };
    t.lines().map(|l| l.split("//").next().unwrap_or("")).collect::<Vec<_>>().join("\n")
}

/// Names following `prefix` in `text`, also inside `prefix{a, b::c}` groups.
fn targets(text: &str, prefix: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let word = |s: &str| s.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect::<String>();
    for (i, _) in text.match_indices(prefix) {
        let rest = &text[i + prefix.len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let inner = &group[..group.find('}').unwrap_or(group.len())];
            for part in inner.split(',') {
                out.insert(word(part.trim()));
            }
        } else {
            out.insert(word(rest));
        }
    }
    out
}

/// Module (first path component under `root`) → modules it uses, for paths starting with
/// `prefix` (`crate::` for the top level, `super::` for the files of one folder).
fn graph(root: &Path, prefix: &str, also: Option<&str>) -> BTreeMap<String, BTreeSet<String>> {
    let module = |p: &Path| {
        let rel = p.strip_prefix(root).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_string_lossy().to_string();
        first.trim_end_matches(".rs").to_string()
    };
    let files = rust_files(root);
    let names: BTreeSet<String> = files.iter().map(|p| module(p)).filter(|m| m != "lib" && m != "mod").collect();
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in &files {
        let m = module(f);
        if !names.contains(&m) {
            continue;
        }
        let text = code(f);
        let mut t = targets(&text, prefix);
        if let Some(a) = also {
            t.extend(targets(&text, a));
        }
        let uses: BTreeSet<String> = t.into_iter().filter(|x| names.contains(x) && *x != m).collect();
        g.entry(m).or_default().extend(uses);
    }
    g
}

/// The modules on some cycle of `g` (empty when it has none).
fn on_cycles(g: &BTreeMap<String, BTreeSet<String>>) -> Vec<(String, String)> {
    let reaches = |from: &str, to: &str| {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.to_string()];
        while let Some(n) = stack.pop() {
            if n == to {
                return true;
            }
            if seen.insert(n.clone()) {
                stack.extend(g.get(&n).into_iter().flatten().cloned());
            }
        }
        false
    };
    let mut bad = Vec::new();
    for (a, uses) in g {
        for b in uses {
            if reaches(b, a) {
                bad.push((a.clone(), b.clone()));
            }
        }
    }
    bad
}

#[test]
fn no_import_cycle_between_the_librarys_modules() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let top = graph(&src, "crate::", None);
    assert!(top.len() >= 15, "{} top-level modules found", top.len());
    assert!(top["train"].contains("continual") && top["report"].contains("eval"), "the scan must see imports: {top:?}");
    assert_eq!(on_cycles(&top), Vec::<(String, String)>::new(), "top-level modules on an import cycle (a uses b)");
    for folder in ["data", "train", "eval", "continual", "deploy"] {
        let g = graph(&src.join(folder), "super::", Some(&format!("crate::{folder}::")));
        assert_eq!(on_cycles(&g), Vec::<(String, String)>::new(), "modules of {folder}/ on an import cycle");
    }
}

#[test]
fn the_scan_finds_a_cycle_when_there_is_one() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("a.rs"), "use crate::b::X;\n").unwrap();
    std::fs::create_dir(d.path().join("b")).unwrap();
    std::fs::write(d.path().join("b/mod.rs"), "use crate::{c, d};\n// crate::a in a comment\n").unwrap();
    std::fs::write(d.path().join("c.rs"), "fn f() { crate::a::g() }\n#[cfg(test)]\nmod tests { use crate::d; }\n").unwrap();
    std::fs::write(d.path().join("d.rs"), "\n").unwrap();
    let g = graph(d.path(), "crate::", None);
    let bad = on_cycles(&g);
    assert!(bad.contains(&("a".into(), "b".into())) && bad.contains(&("c".into(), "a".into())), "{bad:?}");
    assert!(!bad.iter().any(|(x, y)| x == "d" || y == "d"), "d is used, not on a cycle: {bad:?}");
}
