//! Issue 14, item 3: after `cargo run --release`, `cargo test --workspace --release` rebuilt
//! 39 crates, iceoryx2 among them, because a dev-dependency (proptest) turned on features of
//! crates the binary also uses (bitflags through rustix, regex-syntax's Unicode tables). Two
//! builds with different feature sets of one crate share nothing downstream of it.
//!
//! This test resolves both commands' dependency graphs with `cargo tree` and asserts that every
//! crate the run command builds gets the same features in the test command.

use std::collections::BTreeMap;
use std::process::Command;

/// `cargo tree` with `args`: package → the union of its features, target platform only.
fn features(args: &[&str]) -> BTreeMap<String, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args(["tree", "--offline", "--prefix", "none", "-f", "{p}|{f}"])
        .args(args)
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut map = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let line = line.trim_end_matches(" (*)");
        if let Some((package, feats)) = line.split_once('|') {
            // Proc macros and build scripts are built for the host, apart from the target's
            // crates; their features never mix with the binary's.
            if package.contains("(proc-macro)") {
                continue;
            }
            map.insert(package.to_string(), feats.to_string());
        }
    }
    map
}

#[test]
fn the_test_command_resolves_the_run_command_s_features() {
    // `-e normal`: what `cargo run --release` links into the binary (no build-dependencies,
    // which are host crates); `normal,dev` over the workspace: what `cargo test` links.
    let run = features(&["-p", "vtolflock", "-e", "normal"]);
    let test = features(&["--workspace", "-e", "normal,dev"]);
    assert!(run.len() > 20, "cargo tree printed too little: {run:?}");
    let differ: Vec<String> = run
        .iter()
        .filter_map(|(p, f)| match test.get(p) {
            Some(t) if t != f => Some(format!("{p}: run [{f}] test [{t}]")),
            _ => None,
        })
        .collect();
    assert!(
        differ.is_empty(),
        "crates the test command would build a second time with other features:\n{}",
        differ.join("\n")
    );
}
