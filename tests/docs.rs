//! The README and `docs/` stay true: every link and anchor resolves, every repository path they
//! name exists, and every `torus` command they show is one the binary has.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
/// Where repository paths in the text start (anything else, such as `/etc/torus/`, is a path
/// on the deployed machine, not in the repository).
const TOP: [&str; 13] = [
    "control/",
    "gateway/",
    "protocol/",
    "nodes/",
    "bridge/",
    "src/",
    "config/",
    "tests/",
    "scripts/",
    "deploy/",
    "clients/",
    "docs/",
    ".ci/",
];

fn pages() -> Vec<PathBuf> {
    let mut v = vec![Path::new(ROOT).join("README.md")];
    let docs = std::fs::read_dir(Path::new(ROOT).join("docs")).expect("docs/");
    let mut d: Vec<PathBuf> = docs
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    d.sort();
    v.extend(d);
    v
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// GitHub's anchor for a heading: lower case, spaces to hyphens, punctuation dropped.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

fn anchors(text: &str) -> BTreeSet<String> {
    text.lines()
        .filter(|l| l.starts_with('#'))
        .map(|l| slug(l.trim_start_matches('#')))
        .collect()
}

/// `[text](target)` links of a page.
fn links(text: &str) -> Vec<String> {
    let mut out = vec![];
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        if let Some(j) = rest.find(')') {
            out.push(rest[..j].to_string());
            rest = &rest[j..];
        }
    }
    out
}

#[test]
fn links_and_anchors_resolve() {
    let mut bad = vec![];
    for page in pages() {
        let text = read(&page);
        for link in links(&text) {
            if link.starts_with("http") {
                continue;
            }
            let (file, anchor) = link.split_once('#').unwrap_or((&link, ""));
            let target = if file.is_empty() {
                page.clone()
            } else {
                page.parent().expect("a folder").join(file)
            };
            if !target.exists() {
                bad.push(format!("{}: {link}: no such file", page.display()));
                continue;
            }
            if !anchor.is_empty() && !anchors(&read(&target)).contains(anchor) {
                bad.push(format!("{}: {link}: no such heading", page.display()));
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// `a/{b,c}.rs` → `a/b.rs`, `a/c.rs`.
fn expand(path: &str) -> Vec<String> {
    match (path.find('{'), path.find('}')) {
        (Some(a), Some(b)) if a < b => path[a + 1..b]
            .split(',')
            .flat_map(|alt| expand(&format!("{}{alt}{}", &path[..a], &path[b + 1..])))
            .collect(),
        _ => vec![path.to_string()],
    }
}

#[test]
fn repository_paths_exist() {
    let mut bad = vec![];
    for page in pages() {
        let text = read(&page);
        for (i, quoted) in text.split('`').enumerate() {
            // Odd pieces are inside backticks.
            let candidate = quoted.split_whitespace().next().unwrap_or("");
            if i % 2 == 0 || !TOP.iter().any(|t| candidate.starts_with(t)) {
                continue;
            }
            for p in expand(candidate.trim_end_matches([',', ':', ')'])) {
                if !Path::new(ROOT).join(&p).exists() {
                    bad.push(format!("{}: `{p}` does not exist", page.display()));
                }
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The command words after `torus` (or `cargo run --release --`) on a line of a shell block.
fn torus_words(line: &str) -> Option<Vec<String>> {
    let line = line.trim();
    let rest = line
        .strip_prefix("torus ")
        .or_else(|| line.strip_prefix("cargo run --release -- "))?;
    Some(
        rest.split_whitespace()
            .take_while(|w| !w.starts_with('-') && !w.contains(['/', '.', '#', '&']))
            .map(str::to_string)
            .collect(),
    )
}

fn help(words: &[String]) -> Option<String> {
    let out = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(words)
        .arg("--help")
        .output()
        .expect("run torus");
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn every_command_shown_exists() {
    let mut shown = BTreeSet::new();
    for page in pages() {
        let mut in_shell = false;
        for line in read(&page).lines() {
            if line.trim_start().starts_with("```") {
                in_shell = !in_shell && line.contains("sh");
                continue;
            }
            if in_shell && let Some(words) = torus_words(line) {
                shown.insert(words);
            }
        }
    }
    assert!(shown.len() > 10, "found only {shown:?}");
    let mut bad = vec![];
    for words in &shown {
        let Some(first) = words.first() else { continue };
        let Some(text) = help(std::slice::from_ref(first)) else {
            bad.push(format!("torus {first}"));
            continue;
        };
        // A family (`torus client …`): its subcommand must exist too.
        if text.contains("\nCommands:") && words.len() > 1 && help(&words[..2]).is_none() {
            bad.push(format!("torus {} {}", words[0], words[1]));
        }
    }
    assert!(
        bad.is_empty(),
        "commands in the docs that torus does not have: {bad:?}"
    );
}

/// The Python client's enumeration tables are the vocabulary's: the same names in the same
/// order as the CAN catalogue numbers them (what `wire.py` decodes a status byte with).
#[test]
fn python_tables_are_the_vocabulary() {
    use torus_protocol::can::{
        AxisState, PierSideCode, RefusalCode, SettingKey, TelescopeRequest, TelescopeState,
        TrackMode,
    };
    let wire =
        read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/python/torus_client/wire.py"));
    let table = |name: &str| -> Vec<String> {
        let start = wire
            .find(&format!("\n{name} = "))
            .unwrap_or_else(|| panic!("wire.py has no {name}"));
        let body = &wire[start + 1..];
        let end = [body.find("]\n"), body.find("}\n")]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(body.len());
        body[..end]
            .split('"')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect()
    };
    let names = |all: &[&str]| all.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let of = |v: Vec<&'static str>| names(&v);
    assert_eq!(
        table("TELESCOPE_STATES"),
        of(TelescopeState::ALL.iter().map(|m| m.name()).collect())
    );
    assert_eq!(
        table("PIER_SIDES"),
        of(PierSideCode::ALL.iter().map(|m| m.name()).collect())
    );
    assert_eq!(
        table("TRACK_MODES"),
        of(TrackMode::ALL.iter().map(|m| m.name()).collect())
    );
    assert_eq!(
        table("REFUSALS"),
        of(RefusalCode::ALL.iter().map(|m| m.name()).collect())
    );
    assert_eq!(
        table("AXIS_STATES"),
        of(AxisState::ALL.iter().map(|m| m.name()).collect())
    );
    assert_eq!(table("REQUESTS").len(), TelescopeRequest::ALL.len());
    assert_eq!(table("SETTINGS").len(), SettingKey::ALL.len());
}
