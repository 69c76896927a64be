//! The parts' dependencies run one way: cli → simulate → fleet → backend → method.
//!
//! Every `crate::PART` path in a part's library code must name the part itself, a part below
//! it, or `error` (shared by all). Test code (`#[cfg(test)]` modules and `tests.rs` files) may
//! reach up, for example to make records with `simulate::synth`. Comments are not code.

use std::path::{Path, PathBuf};

/// Each part, lowest first, with the parts it may use.
const PARTS: [(&str, &[&str]); 4] = [
    ("method", &["method"]),
    ("backend", &["backend", "method"]),
    ("fleet", &["fleet", "backend", "method"]),
    ("simulate", &["simulate", "fleet", "backend", "method"]),
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The `crate::X` names on each line of library code, with their line numbers.
fn crate_paths(text: &str) -> Vec<(usize, String)> {
    let mut found = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.trim_start();
        // A test module at the top level ends the library code of the file.
        if code.starts_with("#[cfg(test)]") && !line.starts_with(' ') {
            break;
        }
        if code.starts_with("//") {
            continue;
        }
        let code = code.split("//").next().unwrap_or("");
        for (at, _) in code.match_indices("crate::") {
            let name: String = code[at + 7..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            found.push((i + 1, name));
        }
    }
    found
}

/// Offending `file:line: crate::name` entries of one part.
fn violations(src: &Path, part: &str, allowed: &[&str]) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(&src.join(part), &mut files);
    files.sort();
    let mut bad = Vec::new();
    for file in files {
        if file.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        let text = std::fs::read_to_string(&file).unwrap();
        for (line, name) in crate_paths(&text) {
            if name != "error" && !allowed.contains(&name.as_str()) {
                bad.push(format!("{}:{line}: crate::{name}", file.display()));
            }
        }
    }
    bad
}

#[test]
fn dependencies_run_one_way() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut bad = Vec::new();
    for (part, allowed) in PARTS {
        bad.extend(
            violations(&src, part, allowed)
                .into_iter()
                .map(|v| format!("{v} (`{part}` may use only {allowed:?} and `error`)")),
        );
    }
    assert!(
        bad.is_empty(),
        "imports against the direction:\n{}",
        bad.join("\n")
    );
    // The command line is the binary's own: nothing in the library names it.
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    assert!(!lib.contains("mod cli"), "src/lib.rs must not hold the cli");
}

#[test]
fn the_guard_sees_an_upward_import() {
    let code = "use crate::method::plan::Plan;\nuse crate::fleet::archive::Layout; // up\n\
                // crate::simulate in a comment\n#[cfg(test)]\nmod tests { use crate::simulate; }\n";
    let names: Vec<(usize, String)> = crate_paths(code);
    assert_eq!(names, [(1, "method".to_string()), (2, "fleet".to_string())]);
}

#[test]
fn every_part_has_its_folder() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    for (part, _) in PARTS {
        assert!(src.join(part).join("mod.rs").is_file(), "src/{part}/mod.rs");
    }
    assert!(src.join("cli").join("mod.rs").is_file());
    // Nothing but the crate roots and the shared error type sits flat in src/.
    let mut flat: Vec<String> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    flat.sort();
    assert_eq!(flat, ["error.rs", "lib.rs", "main.rs"]);
}

/// The files of `tests/` not declared as modules of `tests/suite.rs`, which would never run
/// (`autotests = false`).
fn undeclared_test_files(tests: &Path, suite: &str) -> Vec<String> {
    let declared: Vec<&str> = suite
        .lines()
        .filter_map(|l| l.trim().strip_prefix("mod ")?.strip_suffix(';'))
        .collect();
    let mut missing = Vec::new();
    for entry in std::fs::read_dir(tests).unwrap() {
        let path = entry.unwrap().path();
        let Some(stem) = path.file_stem().and_then(|s| s.to_str()) else {
            continue;
        };
        let is_module =
            path.extension().is_some_and(|e| e == "rs") || path.join("mod.rs").is_file();
        if is_module && stem != "suite" && !declared.contains(&stem) {
            missing.push(stem.to_string());
        }
    }
    missing.sort();
    missing
}

#[test]
fn every_test_file_is_a_module_of_the_suite() {
    let tests = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests");
    let suite = std::fs::read_to_string(tests.join("suite.rs")).unwrap();
    let missing = undeclared_test_files(&tests, &suite);
    assert!(
        missing.is_empty(),
        "tests/suite.rs lacks `mod` lines for {missing:?}"
    );
    // The check sees a file left out.
    let without_layout = suite.replace("mod layout;", "");
    assert_eq!(undeclared_test_files(&tests, &without_layout), ["layout"]);
}
