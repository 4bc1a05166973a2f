//! The crate's modules form layers with one direction: a module may use only modules of lower layers
//! (`docs/architecture.md` explains each). This test reads the `crate::` paths of every file under `src/`
//! (test modules and comments left out) and fails on an edge that points up or sideways, which also rules
//! out every import circle between modules.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Bottom to top; modules on one line are one layer and may not use each other.
const LAYERS: &[&[&str]] = &[
    &["markup", "geometry"],
    &["io", "optim"],
    &["shape", "records"],
    &["mesh", "render", "segment"],
    &["track", "init", "synth"],
    &["classify"],
    &["fit"],
    &["map"],
    &["export"],
    &["eval", "batch"],
    &["train"],
];

/// The code of a file without comments and without its `#[cfg(test)]` module (by this crate's convention
/// the last item of a file).
fn code_of(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap_or_default();
    text.lines()
        .map(|l| l.split("//").next().unwrap_or_default())
        .collect::<Vec<_>>()
        .join("\n")
}

/// Top-level modules named by the `crate::` paths of `code`, including inside `crate::{a, b::c}` groups.
fn used_modules(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // Items of the group at its top nesting level.
            let mut depth = 0;
            let mut item = String::new();
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        out.extend(first_ident(&item));
                        item.clear();
                        continue;
                    }
                    _ => {}
                }
                item.push(c);
            }
            out.extend(first_ident(&item));
        } else {
            out.extend(first_ident(rest));
        }
    }
    out
}

fn first_ident(s: &str) -> Option<String> {
    let s = s.trim_start();
    let ident: String = s
        .chars()
        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
        .collect();
    (!ident.is_empty() && ident != "self").then_some(ident)
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn modules_use_only_lower_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let layer_of: BTreeMap<&str, usize> = LAYERS
        .iter()
        .enumerate()
        .flat_map(|(k, names)| names.iter().map(move |n| (*n, k)))
        .collect();
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut wrong = Vec::new();
    let mut seen_modules = BTreeSet::new();
    for file in files {
        let rel = file.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        // The binary (`main.rs` and its `cli/` modules) is above every layer and uses the crate as `sdfest::`.
        if top == "lib" || top == "main" || top == "cli" {
            continue;
        }
        let Some(&from) = layer_of.get(top.as_str()) else {
            wrong.push(format!(
                "{}: module '{top}' has no layer in LAYERS",
                rel.display()
            ));
            continue;
        };
        seen_modules.insert(top.clone());
        let code = code_of(&std::fs::read_to_string(&file).unwrap());
        for used in used_modules(&code) {
            if used == top {
                continue;
            }
            match layer_of.get(used.as_str()) {
                Some(&to) if to < from => {}
                Some(_) => wrong.push(format!(
                    "{}: '{top}' (layer {from}) uses '{used}' (layer {}), which is not below it",
                    rel.display(),
                    layer_of[used.as_str()]
                )),
                None => wrong.push(format!(
                    "{}: uses 'crate::{used}', which has no layer in LAYERS",
                    rel.display()
                )),
            }
        }
    }
    assert!(wrong.is_empty(), "layer violations:\n{}", wrong.join("\n"));
    // Every declared module exists (a renamed module must be renamed here too).
    for name in layer_of.keys() {
        assert!(
            seen_modules.contains(*name),
            "LAYERS names '{name}', which is not a module of src/"
        );
    }
}

#[test]
fn the_parser_sees_groups_and_skips_comments_and_tests() {
    let code = code_of(
        "use crate::{io::Frame, geometry::{A, B}, shape};\n// crate::train in a comment\nfn f() { crate::render::x(); }\n#[cfg(test)]\nmod tests { use crate::eval; }",
    );
    let used: Vec<String> = used_modules(&code).into_iter().collect();
    assert_eq!(used, ["geometry", "io", "render", "shape"]);
}
