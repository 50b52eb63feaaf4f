//! Issue 14, item 3: after `cargo run --release`, `cargo test --workspace --release` rebuilt
//! 39 crates, iceoryx2 among them, because a dev-dependency (proptest) turned on features of
//! crates the binary also uses (bitflags through rustix, regex-syntax's Unicode tables). Two
//! builds with different feature sets of one crate share nothing downstream of it.
//!
//! The first test resolves both commands' dependency graphs with `cargo tree` and asserts that
//! every crate the run command builds gets the same features in the test command. The second
//! reads the built binary's ELF headers: an agent's turn's functions sit in one `.text.hot`
//! section (`deploy/build.rs`).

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

/// One section header of an ELF64 file, the fields the test reads.
#[derive(Debug, Clone)]
struct Section {
    name: String,
    addr: u64,
    size: u64,
    offset: u64,
    link: u32,
}

/// The NUL-terminated string at `at`.
fn c_str(elf: &[u8], at: usize) -> String {
    let end = elf[at..].iter().position(|&b| b == 0).expect("a NUL") + at;
    String::from_utf8_lossy(&elf[at..end]).into_owned()
}

/// An ELF64 little-endian file's sections.
fn sections(elf: &[u8]) -> Vec<Section> {
    let u16_at = |o: usize| u16::from_le_bytes([elf[o], elf[o + 1]]) as usize;
    let u32_at = |o: usize| u32::from_le_bytes(elf[o..o + 4].try_into().expect("4 bytes"));
    let u64_at = |o: usize| u64::from_le_bytes(elf[o..o + 8].try_into().expect("8 bytes"));
    assert_eq!(&elf[..5], b"\x7fELF\x02", "an ELF64 file");
    let (shoff, shentsize, shnum, shstrndx) = (
        u64_at(0x28) as usize,
        u16_at(0x3a),
        u16_at(0x3c),
        u16_at(0x3e),
    );
    let header = |i: usize| shoff + i * shentsize;
    let names_at = u64_at(header(shstrndx) + 0x18) as usize;
    (0..shnum)
        .map(|i| {
            let h = header(i);
            Section {
                name: c_str(elf, names_at + u32_at(h) as usize),
                addr: u64_at(h + 0x10),
                offset: u64_at(h + 0x18),
                size: u64_at(h + 0x20),
                link: u32_at(h + 0x28),
            }
        })
        .collect()
}

#[test]
fn the_binary_keeps_an_agents_turn_in_one_hot_text_section() {
    let elf = std::fs::read(env!("CARGO_BIN_EXE_vtolflock")).expect("the built binary");
    let sections = sections(&elf);
    let named = |name: &str| sections.iter().find(|s| s.name == name);
    let hot = named(".text.hot")
        .unwrap_or_else(|| panic!("no .text.hot section (deploy/build.rs's link option?)"));
    let (start, end) = (hot.addr, hot.addr + hot.size);
    // The marked functions are there: the agent's turn (its law's step) and the sample
    // table's read, each found by name in the symbol table.
    let symtab = named(".symtab").expect("a symbol table (the release profile keeps one)");
    let strings = sections[symtab.link as usize].offset as usize;
    let entries = &elf[symtab.offset as usize..(symtab.offset + symtab.size) as usize];
    let mut found = Vec::new();
    for entry in entries.chunks_exact(24) {
        let name = c_str(
            &elf,
            strings + u32::from_le_bytes(entry[..4].try_into().expect("4")) as usize,
        );
        let value = u64::from_le_bytes(entry[8..16].try_into().expect("8"));
        for wanted in ["15vtolflock_agent7control4step", "10RingReader4take"] {
            if name.contains(wanted) {
                found.push((wanted, (start..end).contains(&value)));
            }
        }
    }
    assert!(
        found.iter().any(|f| f.0.contains("control4step"))
            && found.iter().any(|f| f.0.contains("RingReader")),
        "symbols not found: {found:?}"
    );
    assert!(
        found.iter().all(|f| f.1),
        "outside .text.hot [{start:#x}, {end:#x}): {found:?}"
    );
    // Cold code apart too.
    assert!(named(".text.unlikely").is_some());
}
