//! Tidy checks (rust-analyzer style): every source file has module docs, the pure layers touch
//! no sockets, files, clocks, threads, hash maps or stdout, the top-level modules import each
//! other only as the layer table allows (no cycle between layers, nothing on the control path
//! imports `sim`; grouped imports `use crate::{a, b::c}` count like single ones), the code map
//! in `docs/ARCHITECTURE.md` names every source file and no file that is not there, and no test
//! is ignored or expected to panic.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use crate::util::root;

/// Layers that must stay pure (sans-IO, deterministic).
const PURE_DIRS: &[&str] = &[
    "src/core",
    "src/protocol",
    "src/kinematics",
    "src/geometry",
    "src/perception",
    "src/body.rs",
    "src/config_problem.rs",
    "src/build_info.rs",
];

/// Tokens that betray I/O, clocks, threads or nondeterministic iteration.
const FORBIDDEN_IN_PURE: &[&str] = &[
    "tokio",
    "std::net",
    "std::fs",
    "std::thread",
    "Instant::now",
    "SystemTime",
    "HashMap",
    "HashSet",
    "spawn(",
    "rand::",
    "println!",
    "print!(",
    "eprintln!",
    "io::stdout",
    "io::stderr",
];

/// The layer table: each layer, its top-level modules (`src/<name>.rs` or `src/<name>/`), and
/// the layers it may import (`crate::<module>`; a layer may always import itself). Lower
/// layers first. Pure layers never import the shell (`config`, `cli`, `metrics`,
/// `recording`, `tasks`, `telemetry`), `app`, `sim` or the commands; only `sim` and the
/// commands (`demo`, `selftest`) are off the control path.
const LAYERS: &[(&str, &[&str], &[&str])] = &[
    ("leaf", &["body", "build_info", "config_problem"], &[]),
    ("kinematics", &["kinematics"], &["leaf"]),
    ("protocol", &["protocol"], &["leaf"]),
    ("geometry", &["geometry"], &["leaf", "kinematics"]),
    (
        "perception",
        &["perception"],
        &["leaf", "kinematics", "geometry", "protocol"],
    ),
    (
        "core",
        &["core"],
        &["leaf", "kinematics", "geometry", "perception", "protocol"],
    ),
    (
        "shell",
        &[
            "calibrate",
            "cli",
            "config",
            "metrics",
            "recording",
            "tasks",
            "telemetry",
        ],
        &[
            "leaf",
            "kinematics",
            "geometry",
            "perception",
            "protocol",
            "core",
        ],
    ),
    (
        "app",
        &["app"],
        &[
            "leaf",
            "kinematics",
            "geometry",
            "perception",
            "protocol",
            "core",
            "shell",
        ],
    ),
    (
        "sim",
        &["sim"],
        &[
            "leaf",
            "kinematics",
            "geometry",
            "perception",
            "protocol",
            "core",
            "shell",
        ],
    ),
    (
        "commands",
        &["demo", "selftest"],
        &[
            "leaf",
            "kinematics",
            "geometry",
            "perception",
            "protocol",
            "core",
            "shell",
            "app",
            "sim",
        ],
    ),
];

/// Layers off the control path: the simulators, and the commands that use them (the demo
/// wires them to the daemon; the selftest measures the host against the simulated robot).
const OFF_CONTROL_PATH: &[&str] = &["sim", "commands"];

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    if dir.is_file() {
        return vec![dir.to_path_buf()];
    }
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn every_source_file_has_module_docs() {
    let mut missing = Vec::new();
    for file in rust_files(&root().join("src")) {
        let text = fs::read_to_string(&file).unwrap_or_default();
        if !text.trim_start().starts_with("//!") {
            missing.push(file.display().to_string());
        }
    }
    assert!(
        missing.is_empty(),
        "files without a `//!` module doc:\n{}",
        missing.join("\n")
    );
}

/// Purity violations in one file of a pure layer: a forbidden token in the code, or a
/// forbidden `std` module inside a grouped import (`use std::{fs, net::TcpStream}`).
fn purity_violations(file: &str, text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        for token in FORBIDDEN_IN_PURE {
            if code.contains(token) {
                out.push(format!("{file}:{}: `{token}` in a pure layer", n + 1));
            }
        }
    }
    for (line, name) in names_after(&code_chars(text, false), "std::") {
        let path = format!("std::{name}");
        if FORBIDDEN_IN_PURE.contains(&path.as_str()) && !text_line_has(text, line, &path) {
            out.push(format!("{file}:{line}: `{path}` in a pure layer"));
        }
    }
    out
}

/// Whether line `line` (1-based) of `text` spells `token` out (already reported).
fn text_line_has(text: &str, line: usize, token: &str) -> bool {
    text.lines()
        .nth(line - 1)
        .is_some_and(|l| l.split("//").next().unwrap_or("").contains(token))
}

#[test]
fn pure_layers_use_no_io_clocks_threads_or_hash_maps() {
    let mut offenses = Vec::new();
    for dir in PURE_DIRS {
        for file in rust_files(&root().join(dir)) {
            let text = fs::read_to_string(&file).unwrap_or_default();
            offenses.extend(purity_violations(&file.display().to_string(), &text));
        }
    }
    assert!(
        offenses.is_empty(),
        "purity violations:\n{}",
        offenses.join("\n")
    );
}

#[test]
fn no_ignored_or_should_panic_tests() {
    let mut offenses = Vec::new();
    let mut files = rust_files(&root().join("src"));
    files.extend(rust_files(&root().join("tests")));
    let ignore = ["#[", "ignore]"].concat();
    let should_panic = ["#[", "should_panic"].concat();
    for file in files {
        let text = fs::read_to_string(&file).unwrap_or_default();
        for (n, line) in text.lines().enumerate() {
            if line.contains(&ignore) || line.contains(&should_panic) {
                offenses.push(format!("{}:{}", file.display(), n + 1));
            }
        }
    }
    assert!(
        offenses.is_empty(),
        "ignored or should_panic tests:\n{}",
        offenses.join("\n")
    );
}

/// The layer of a top-level module, if the table has it.
fn layer_of(module: &str) -> Option<&'static str> {
    LAYERS
        .iter()
        .find(|(_, modules, _)| modules.contains(&module))
        .map(|(name, _, _)| *name)
}

/// The top-level module a file under `src/` belongs to (`None` for `lib.rs` and `main.rs`,
/// which declare and use every module).
fn top_module(rel: &Path) -> Option<String> {
    let first = rel.components().next()?.as_os_str().to_str()?;
    let name = first.strip_suffix(".rs").unwrap_or(first);
    (name != "lib" && name != "main").then(|| name.to_owned())
}

/// The code of `text` (comments cut; with `cut_tests`, only up to the file's `mod tests {`
/// block) as characters with their line numbers.
fn code_chars(text: &str, cut_tests: bool) -> Vec<(usize, char)> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if cut_tests && line.starts_with("mod tests {") {
            break;
        }
        let code = line.split("//").next().unwrap_or("");
        out.extend(code.chars().map(|c| (n + 1, c)));
        out.push((n + 1, '\n'));
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Every first path segment after `prefix` in `code` (characters with their line numbers), with
/// its line: `prefix name`, and each item of a group `prefix{a, b::c}`, over several lines too
/// (a nested group belongs to its item).
fn names_after(code: &[(usize, char)], prefix: &str) -> Vec<(usize, String)> {
    let chars: Vec<char> = code.iter().map(|(_, c)| *c).collect();
    let pat: Vec<char> = prefix.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i + pat.len() <= chars.len() {
        let boundary = i == 0 || !is_ident(chars[i - 1]);
        if !boundary || chars[i..i + pat.len()] != pat[..] {
            i += 1;
            continue;
        }
        i += pat.len();
        if chars.get(i) != Some(&'{') {
            let start = i;
            while i < chars.len() && is_ident(chars[i]) {
                i += 1;
            }
            if i > start {
                out.push((code[start].0, chars[start..i].iter().collect()));
            }
            continue;
        }
        let mut depth = 0usize;
        let mut item_start = true;
        while i < chars.len() {
            match chars[i] {
                '{' => {
                    depth += 1;
                    item_start = depth == 1;
                }
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        break;
                    }
                }
                ',' if depth == 1 => item_start = true,
                c if depth == 1 && item_start && is_ident(c) => {
                    let start = i;
                    while i < chars.len() && is_ident(chars[i]) {
                        i += 1;
                    }
                    out.push((code[start].0, chars[start..i].iter().collect()));
                    item_start = false;
                    continue;
                }
                c if !c.is_whitespace() => item_start = false,
                _ => {}
            }
            i += 1;
        }
    }
    out
}

/// Every `crate::<module>` a file's code names, with its line number, grouped imports
/// included. Comments and the file's `mod tests { .. }` block (tests may reach across layers)
/// are skipped.
fn crate_imports(text: &str) -> Vec<(usize, String)> {
    names_after(&code_chars(text, true), "crate::")
}

/// Layer-table violations in one file (`module` is the file's top-level module): imports of
/// a layer the table does not allow, and of modules the table does not know.
fn layer_violations(file: &str, module: &str, text: &str) -> Vec<String> {
    let Some(from) = layer_of(module) else {
        return vec![format!(
            "{file}: module `{module}` is not in the layer table"
        )];
    };
    let allowed = LAYERS
        .iter()
        .find(|(name, _, _)| *name == from)
        .map_or(&[][..], |(_, _, allowed)| *allowed);
    let mut out = Vec::new();
    for (line, target) in crate_imports(text) {
        match layer_of(&target) {
            None => out.push(format!(
                "{file}:{line}: `crate::{target}` is not in the layer table"
            )),
            Some(to) if to != from && !allowed.contains(&to) => out.push(format!(
                "{file}:{line}: layer `{from}` may not import `crate::{target}` (layer `{to}`)"
            )),
            Some(_) => {}
        }
    }
    out
}

/// A cycle in a graph of layers, as the list of its layers, if there is one.
fn find_cycle(edges: &BTreeMap<&str, BTreeSet<&str>>) -> Option<Vec<String>> {
    fn visit<'a>(
        node: &'a str,
        edges: &BTreeMap<&'a str, BTreeSet<&'a str>>,
        path: &mut Vec<&'a str>,
        done: &mut BTreeSet<&'a str>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|n| *n == node) {
            let mut cycle: Vec<String> = path[i..].iter().map(|n| (*n).to_owned()).collect();
            cycle.push(node.to_owned());
            return Some(cycle);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node);
        for next in edges.get(node).into_iter().flatten() {
            if let Some(cycle) = visit(next, edges, path, done) {
                return Some(cycle);
            }
        }
        path.pop();
        done.insert(node);
        None
    }
    let mut done = BTreeSet::new();
    for node in edges.keys() {
        if let Some(cycle) = visit(node, edges, &mut Vec::new(), &mut done) {
            return Some(cycle);
        }
    }
    None
}

#[test]
fn top_level_modules_import_only_what_the_layer_table_allows() {
    let src = root().join("src");
    let mut offenses = Vec::new();
    let mut edges: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for file in rust_files(&src) {
        let rel = file.strip_prefix(&src).unwrap_or(&file);
        let Some(module) = top_module(rel) else {
            continue;
        };
        let text = fs::read_to_string(&file).unwrap_or_default();
        let shown = format!("src/{}", rel.display());
        offenses.extend(layer_violations(&shown, &module, &text));
        if let Some(from) = layer_of(&module) {
            for (_, target) in crate_imports(&text) {
                if let Some(to) = layer_of(&target).filter(|to| *to != from) {
                    edges.entry(from).or_default().insert(to);
                }
            }
        }
    }
    assert!(
        offenses.is_empty(),
        "layer table violations:\n{}",
        offenses.join("\n")
    );
    assert_eq!(find_cycle(&edges), None, "a cycle between layers");
}

#[test]
fn the_layer_table_itself_has_no_cycle() {
    let edges: BTreeMap<&str, BTreeSet<&str>> = LAYERS
        .iter()
        .map(|(name, _, allowed)| (*name, allowed.iter().copied().collect()))
        .collect();
    assert_eq!(find_cycle(&edges), None);
    for (name, _, allowed) in LAYERS {
        for layer in *allowed {
            assert!(
                layer_of_name(layer),
                "layer `{name}` allows unknown layer `{layer}`"
            );
        }
    }
}

fn layer_of_name(layer: &str) -> bool {
    LAYERS.iter().any(|(name, _, _)| *name == layer)
}

#[test]
fn nothing_on_the_control_path_imports_sim() {
    for (name, _, allowed) in LAYERS {
        if !OFF_CONTROL_PATH.contains(name) {
            assert!(!allowed.contains(&"sim"), "layer `{name}` may import sim");
        }
    }
}

/// Code-map problems of `docs/ARCHITECTURE.md` (`doc`) against the source files (`files`,
/// paths below the repository root, `/`-separated): a file under `src/` that the doc does not
/// name, and a `.rs` name in backticks that is no file. A file counts as named by its path
/// from the root, from `src/`, or from its top-level directory (`src/core/latch.rs`,
/// `core/latch.rs` or `latch.rs`; `robot/config.rs` for `src/tasks/robot/config.rs`);
/// `mod.rs`, `lib.rs` and `tests.rs` are named by their directory's entry.
fn code_map_problems(doc: &str, files: &[String]) -> Vec<String> {
    let named: BTreeSet<&str> = doc
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|n| n.ends_with(".rs") && n.chars().all(|c| is_ident(c) || c == '/' || c == '.'))
        .collect();
    let mut out = Vec::new();
    for file in files.iter().filter(|f| f.starts_with("src/")) {
        let parts: Vec<&str> = file.split('/').collect();
        let Some(name) = parts.last() else { continue };
        if ["mod.rs", "lib.rs", "tests.rs"].contains(name) {
            continue;
        }
        let found = (0..parts.len().min(3)).any(|i| named.contains(parts[i..].join("/").as_str()));
        if !found {
            out.push(format!(
                "docs/ARCHITECTURE.md: `{file}` is not in the code map"
            ));
        }
    }
    for name in named {
        let exists = files
            .iter()
            .any(|f| f == name || f.ends_with(&format!("/{name}")));
        if !exists {
            out.push(format!("docs/ARCHITECTURE.md: `{name}` names no file"));
        }
    }
    out
}

#[test]
fn the_architecture_code_map_names_every_source_file_and_no_other() {
    let doc = fs::read_to_string(root().join("docs/ARCHITECTURE.md")).unwrap_or_default();
    assert!(!doc.is_empty(), "docs/ARCHITECTURE.md is missing");
    let mut files = rust_files(&root().join("src"));
    files.extend(rust_files(&root().join("tests")));
    let files: Vec<String> = files
        .iter()
        .filter_map(|f| f.strip_prefix(root()).ok())
        .map(|f| f.to_string_lossy().replace('\\', "/"))
        .collect();
    let problems = code_map_problems(&doc, &files);
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn tidy_detects_a_violation() {
    // The checks above must be able to fail: run the purity scan on a synthetic line, and the
    // layer check on a synthetic file of the core that imports the shell and the simulator.
    let line = "let now = std::time::Instant::now();";
    assert!(FORBIDDEN_IN_PURE.iter().any(|t| line.contains(t)));
    let text = "//! doc\nuse crate::geometry::HumanModel;\nuse crate::config::Config; // shell\n\
                fn f() { crate::sim::robot::start(); }\n#[cfg(test)]\nmod tests {\n\
                use crate::tasks::x;\n}\n";
    assert_eq!(
        layer_violations("src/core/x.rs", "core", text),
        [
            "src/core/x.rs:3: layer `core` may not import `crate::config` (layer `shell`)",
            "src/core/x.rs:4: layer `core` may not import `crate::sim` (layer `sim`)",
        ]
    );
    // A grouped import over several lines counts like single ones.
    let grouped =
        "//! doc\nuse crate::{\n    geometry::HumanModel,\n    sim::{robot, camera},\n};\n";
    assert_eq!(
        layer_violations("src/core/x.rs", "core", grouped),
        ["src/core/x.rs:4: layer `core` may not import `crate::sim` (layer `sim`)"]
    );
    assert_eq!(
        purity_violations(
            "x.rs",
            "use std::{fmt, fs::File};\nuse std::net::TcpStream;\n"
        ),
        [
            "x.rs:2: `std::net` in a pure layer",
            "x.rs:1: `std::fs` in a pure layer"
        ]
    );
    let files = ["src/core/latch.rs".to_owned(), "src/core/mod.rs".to_owned()];
    assert_eq!(
        code_map_problems("`latch.rs` and `core/gone.rs`", &files),
        ["docs/ARCHITECTURE.md: `core/gone.rs` names no file"]
    );
    assert_eq!(
        code_map_problems("nothing", &files),
        ["docs/ARCHITECTURE.md: `src/core/latch.rs` is not in the code map"]
    );
    let mut edges: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    edges.entry("core").or_default().insert("geometry");
    edges.entry("geometry").or_default().insert("core");
    assert_eq!(
        find_cycle(&edges),
        Some(vec!["core".into(), "geometry".into(), "core".into()])
    );
}
