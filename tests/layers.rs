//! The source tree's rules, checked on the files themselves (`docs/architecture.md`):
//! each layer imports only from itself and the layers below it, no two modules import
//! each other (directly or round a cycle), clap stays in the application layer, and no
//! file holds more than 800 lines of non-test code.
//!
//! A reference is any `crate::a::b` path in code (comments and `#[cfg(test)]` modules
//! are left out: tests may build a fixture from a higher layer).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Each layer and the layers it may import from (besides itself).
const LAYERS: [(&str, &[&str]); 8] = [
    ("msg", &[]),
    ("platform", &[]),
    ("algo", &["msg"]),
    ("rt", &["msg", "algo", "platform"]),
    ("io", &["msg", "algo", "platform", "rt"]),
    ("sim", &["msg", "algo", "platform", "rt", "io"]),
    ("train", &["msg", "algo", "platform", "rt", "io", "sim"]),
    (
        "app",
        &["msg", "algo", "platform", "rt", "io", "sim", "train"],
    ),
];

const MAX_CODE_LINES: usize = 800;

/// A source file: its module path (`["rt", "control_loop"]`) and its non-test code with
/// comments removed.
struct Source {
    file: PathBuf,
    module: Vec<String>,
    code: String,
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code before the file's `#[cfg(test)]` module, without comments.
fn code_of(text: &str) -> String {
    let mut out = String::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let t = line.trim_start();
        if t.starts_with("#[cfg(test)]")
            && lines
                .peek()
                .is_some_and(|n| n.trim_start().starts_with("mod "))
        {
            break;
        }
        let code = match t.find("//") {
            Some(k) => &t[..k],
            None => t,
        };
        out.push_str(code);
        out.push('\n');
    }
    out
}

fn sources(src: &Path) -> Vec<Source> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    files
        .into_iter()
        .filter_map(|file| {
            let rel = file.strip_prefix(src).unwrap();
            let mut module: Vec<String> = rel
                .iter()
                .map(|c| c.to_string_lossy().trim_end_matches(".rs").to_string())
                .collect();
            if module.last().is_some_and(|m| m == "mod") {
                module.pop();
            }
            if module == ["lib"] || module == ["main"] {
                return None;
            }
            let code = code_of(&std::fs::read_to_string(&file).unwrap());
            Some(Source { file, module, code })
        })
        .collect()
}

/// Every `crate::a::b::...` path in `code`, as its segments.
fn crate_paths(code: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for (k, _) in code.match_indices("crate::") {
        if code[..k]
            .chars()
            .next_back()
            .is_some_and(|c| c.is_alphanumeric() || c == '_')
        {
            continue; // e.g. `other_crate::`
        }
        let rest = &code[k + "crate::".len()..];
        let mut segs = Vec::new();
        let mut s = rest;
        loop {
            let end = s
                .find(|c: char| !(c.is_alphanumeric() || c == '_'))
                .unwrap_or(s.len());
            if end == 0 {
                break;
            }
            segs.push(s[..end].to_string());
            match s[end..].strip_prefix("::") {
                Some(more) => s = more,
                None => break,
            }
        }
        if !segs.is_empty() {
            out.push(segs);
        }
    }
    out
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn every_layer_imports_only_from_the_layers_below_it() {
    let allowed: BTreeMap<&str, &[&str]> = LAYERS.into_iter().collect();
    let mut wrong = Vec::new();
    for s in sources(&repo().join("src")) {
        let layer = s.module[0].as_str();
        let below = allowed
            .get(layer)
            .unwrap_or_else(|| panic!("{}: not in a layer folder", s.file.display()));
        for path in crate_paths(&s.code) {
            let to = path[0].as_str();
            if to != layer && !below.contains(&to) {
                wrong.push(format!(
                    "{} ({layer}) uses crate::{}",
                    s.file.display(),
                    path.join("::")
                ));
            }
        }
    }
    wrong.dedup();
    assert!(wrong.is_empty(), "upward imports:\n{}", wrong.join("\n"));
}

#[test]
fn no_two_modules_import_each_other() {
    let srcs = sources(&repo().join("src"));
    let modules: BTreeSet<Vec<String>> = srcs.iter().map(|s| s.module.clone()).collect();
    // The module a path names: its longest prefix that is a source file.
    let module_of = |path: &[String]| -> Option<Vec<String>> {
        (1..=path.len())
            .rev()
            .map(|n| path[..n].to_vec())
            .find(|m| modules.contains(m))
    };
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for s in &srcs {
        for path in crate_paths(&s.code) {
            if let Some(to) = module_of(&path) {
                // A module and its own parent or child are one unit (re-exports).
                let nested = to.starts_with(&s.module) || s.module.starts_with(&to);
                if !nested {
                    edges.entry(s.module.clone()).or_default().insert(to);
                }
            }
        }
    }
    // Depth-first search for a back edge.
    fn visit(
        m: &Vec<String>,
        edges: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        state: &mut BTreeMap<Vec<String>, bool>,
        stack: &mut Vec<Vec<String>>,
        cycles: &mut Vec<String>,
    ) {
        state.insert(m.clone(), false);
        stack.push(m.clone());
        for to in edges.get(m).into_iter().flatten() {
            match state.get(to) {
                None => visit(to, edges, state, stack, cycles),
                Some(false) => {
                    let from = stack.iter().position(|x| x == to).unwrap();
                    let names: Vec<String> = stack[from..]
                        .iter()
                        .chain([to])
                        .map(|x| x.join("::"))
                        .collect();
                    cycles.push(names.join(" -> "));
                }
                Some(true) => {}
            }
        }
        stack.pop();
        state.insert(m.clone(), true);
    }
    let (mut state, mut cycles) = (BTreeMap::new(), Vec::new());
    for m in edges.keys() {
        if !state.contains_key(m) {
            visit(m, &edges, &mut state, &mut Vec::new(), &mut cycles);
        }
    }
    assert!(cycles.is_empty(), "import cycles:\n{}", cycles.join("\n"));
}

#[test]
fn clap_is_used_only_by_the_application_layer() {
    let mut wrong = Vec::new();
    for s in sources(&repo().join("src")) {
        if s.module[0] != "app" && s.code.contains("clap::") {
            wrong.push(s.file.display().to_string());
        }
    }
    assert!(wrong.is_empty(), "clap outside src/app/: {wrong:?}");
}

#[test]
fn no_source_file_holds_more_than_800_lines_of_code() {
    let mut files = Vec::new();
    for dir in ["src", "firmware-sim/src"] {
        rust_files(&repo().join(dir), &mut files);
    }
    let mut long = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let lines = code_of(&text).lines().count();
        if lines > MAX_CODE_LINES {
            long.push(format!("{}: {lines}", f.display()));
        }
    }
    assert!(
        long.is_empty(),
        "files over {MAX_CODE_LINES} lines of non-test code:\n{}",
        long.join("\n")
    );
}
