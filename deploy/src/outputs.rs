//! Output paths, checked before a command starts any work: a run whose `--summary-json`
//! cannot be written fails at once, naming the flag and the path, instead of after the run
//! with its results lost (issue 14).
//!
//! Every output flag of every command is listed here, in [`outputs`], so that a new flag
//! is checked by being listed (`plan`, `plan-bench` and `fce-log` check their own).

use crate::Command;
use crate::cmd::bench::BenchCommand;
use anyhow::{Result, bail};
use std::io::ErrorKind;
use std::path::{Path, PathBuf};

/// What an output flag names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A file written at the end (created or replaced).
    File,
    /// A directory the files go into, created if missing.
    Dir,
}

/// One output flag as given on the command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Output<'a> {
    pub flag: &'static str,
    pub path: &'a Path,
    pub kind: Kind,
}

/// The output flags `command` was given (defaults included), in flag order.
#[must_use]
pub fn outputs(command: &Command) -> Vec<Output<'_>> {
    fn file<'a>(flag: &'static str, path: &'a Option<PathBuf>) -> Option<Output<'a>> {
        path.as_deref().map(|path| Output {
            flag,
            path,
            kind: Kind::File,
        })
    }
    fn dir<'a>(flag: &'static str, path: &'a Option<PathBuf>) -> Option<Output<'a>> {
        path.as_deref().map(|path| Output {
            flag,
            path,
            kind: Kind::Dir,
        })
    }
    let found: Vec<Option<Output<'_>>> = match command {
        Command::Run { args: a, .. } | Command::Sim { args: a, .. } => vec![
            file("--summary-json", &a.summary_json),
            dir("--plots", &a.plots),
            file("--record", &a.record.record),
        ],
        Command::Replay { args: a, .. } => vec![dir("--plots", &a.plots)],
        Command::Plot { args: a, .. } => vec![Some(Output {
            flag: "--out",
            path: &a.out,
            kind: Kind::Dir,
        })],
        Command::Chaos { args: a, .. } => vec![file("--json", &a.json)],
        Command::Bench {
            command: BenchCommand::Lockstep(a),
            ..
        } => vec![file("--json", &a.json)],
        Command::Bench {
            command: BenchCommand::Scale(a),
            ..
        } => vec![
            Some(Output {
                flag: "--out",
                path: &a.out,
                kind: Kind::Dir,
            }),
            file("--json", &a.json),
        ],
        Command::Bench {
            command: BenchCommand::Latency(a),
            ..
        } => vec![file("--json", &a.json)],
        Command::Bench {
            command:
                BenchCommand::Exchange(_)
                | BenchCommand::LatencyPeer(_)
                | BenchCommand::HandoffPeer(_)
                | BenchCommand::SkeletonAgent(_),
            ..
        }
        | Command::Scenario(_)
        | Command::View(_)
        | Command::Ps { .. }
        | Command::Echo(_)
        | Command::Hz { .. }
        | Command::Sweep { .. }
        | Command::Plan { .. }
        | Command::PlanBench { .. }
        | Command::FceLog { .. }
        | Command::World(_)
        | Command::Agent(_)
        | Command::Planner(_)
        | Command::Bridge(_) => Vec::new(),
    };
    found.into_iter().flatten().collect()
}

/// Checks every output of `command`.
///
/// # Errors
/// The first output that cannot be written, naming its flag and path.
pub fn check_all(command: &Command) -> Result<()> {
    outputs(command).iter().try_for_each(check)
}

/// Checks that `o` can be written, leaving the file system as it was.
///
/// A file: not a directory; an existing one writable, a new one creatable in its (existing)
/// directory. A directory: not a file; its nearest existing ancestor a directory that can be
/// written in.
///
/// # Errors
/// Why not, naming the flag and the path.
pub fn check(o: &Output<'_>) -> Result<()> {
    let (flag, path) = (o.flag, o.path.display());
    match o.kind {
        Kind::File => {
            match std::fs::metadata(o.path) {
                Ok(m) if m.is_dir() => {
                    bail!("{flag} {path}: is a directory; give the path of a file to write")
                }
                Ok(_) => {
                    // Opened for appending, so an existing file is not truncated yet.
                    if let Err(e) = std::fs::OpenOptions::new().append(true).open(o.path) {
                        bail!("{flag} {path}: cannot be written: {e}");
                    }
                    return Ok(());
                }
                // Missing, or below a file: the parent's check says which.
                Err(e) if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::NotADirectory) => {}
                Err(e) => bail!("{flag} {path}: {e}"),
            }
            let parent = parent_of(o.path);
            match std::fs::metadata(parent) {
                Ok(m) if m.is_dir() => {}
                Ok(_) => bail!("{flag} {path}: {} is not a directory", parent.display()),
                Err(e) if e.kind() == ErrorKind::NotADirectory => bail!(
                    "{flag} {path}: {} is not a directory (a file is on its way)",
                    parent.display()
                ),
                Err(e) if e.kind() == ErrorKind::NotFound => bail!(
                    "{flag} {path}: the directory {} does not exist",
                    parent.display()
                ),
                Err(e) => bail!("{flag} {path}: {}: {e}", parent.display()),
            }
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(o.path)
            {
                Ok(f) => {
                    drop(f);
                    // The run writes it at the end; until then, leave no empty file behind.
                    let _ = std::fs::remove_file(o.path);
                    Ok(())
                }
                // Made in between by someone else: checked again when it is written.
                Err(e) if e.kind() == ErrorKind::AlreadyExists => Ok(()),
                Err(e) => bail!("{flag} {path}: cannot be created: {e}"),
            }
        }
        Kind::Dir => {
            let mut existing = o.path;
            loop {
                match std::fs::metadata(existing) {
                    Ok(m) if m.is_dir() => break,
                    Ok(_) if existing == o.path => {
                        bail!("{flag} {path}: is a file, not a directory")
                    }
                    Ok(_) => bail!(
                        "{flag} {path}: cannot be created: {} is a file",
                        existing.display()
                    ),
                    Err(e)
                        if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::NotADirectory) =>
                    {
                        existing = parent_of(existing);
                    }
                    Err(e) => bail!("{flag} {path}: {}: {e}", existing.display()),
                }
            }
            let probe = existing.join(format!(".vtolflock-write-check-{}", std::process::id()));
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&probe)
            {
                Ok(f) => {
                    drop(f);
                    let _ = std::fs::remove_file(&probe);
                    Ok(())
                }
                Err(e) if e.kind() == ErrorKind::AlreadyExists => Ok(()),
                Err(e) if existing == o.path => bail!("{flag} {path}: cannot be written in: {e}"),
                Err(e) => bail!(
                    "{flag} {path}: cannot be created in {}: {e}",
                    existing.display()
                ),
            }
        }
    }
}

/// The directory a relative or absolute path lives in (`.` for a bare name).
fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Cli;
    use clap::Parser;

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("vtolflock-out-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch dir");
        dir
    }

    fn file(path: &Path) -> Output<'_> {
        Output {
            flag: "--json",
            path,
            kind: Kind::File,
        }
    }

    fn dir(path: &Path) -> Output<'_> {
        Output {
            flag: "--out",
            path,
            kind: Kind::Dir,
        }
    }

    fn refusal(o: &Output<'_>) -> String {
        format!("{:#}", check(o).expect_err("refused"))
    }

    #[test]
    fn a_file_is_refused_for_each_reason_with_flag_and_path() {
        let d = scratch("file");
        let a_file = d.join("a-file");
        std::fs::write(&a_file, "x").expect("write");
        for (path, why) in [
            (
                PathBuf::from("/nonexistent/x.json"),
                "the directory /nonexistent does not exist",
            ),
            (d.clone(), "is a directory"),
            (a_file.join("x.json"), "is not a directory"),
            (a_file.join("sub/x.json"), "is not a directory"),
        ] {
            let msg = refusal(&file(&path));
            assert!(
                msg.starts_with(&format!("--json {}: ", path.display())) && msg.contains(why),
                "{msg}"
            );
        }
        // Fine: a new file (left uncreated), an existing one (left unchanged).
        let new = d.join("new.json");
        check(&file(&new)).expect("a new file");
        assert!(!new.exists(), "the check leaves nothing behind");
        check(&file(&a_file)).expect("an existing file");
        assert_eq!(std::fs::read(&a_file).expect("read"), b"x");
        check(&file(Path::new("bare-name.json"))).expect("relative to the working directory");
        std::fs::remove_dir_all(&d).expect("clean");
    }

    #[test]
    fn a_directory_is_refused_for_each_reason_with_flag_and_path() {
        let d = scratch("dir");
        let a_file = d.join("a-file");
        std::fs::write(&a_file, "x").expect("write");
        let msg = refusal(&dir(&a_file));
        assert!(
            msg == format!("--out {}: is a file, not a directory", a_file.display()),
            "{msg}"
        );
        let below = a_file.join("figs/deeper");
        let msg = refusal(&dir(&below));
        assert!(
            msg.starts_with(&format!("--out {}: ", below.display()))
                && msg.contains(&format!("{} is a file", a_file.display())),
            "{msg}"
        );
        let new = d.join("new/deeper");
        check(&dir(&new)).expect("a directory that can be created");
        assert!(!d.join("new").exists(), "the check creates nothing");
        check(&dir(&d)).expect("an existing directory");
        assert_eq!(
            std::fs::read_dir(&d).expect("list").count(),
            1,
            "no probe file is left"
        );
        std::fs::remove_dir_all(&d).expect("clean");
    }

    /// Every command with an output flag lists it, so that `main` checks it.
    #[test]
    fn every_output_flag_is_listed() {
        let flags = |args: &[&str]| -> Vec<(&'static str, String, Kind)> {
            let cli = Cli::try_parse_from(args).expect("parses");
            let command = cli.command.expect("a subcommand");
            outputs(&command)
                .into_iter()
                .map(|o| (o.flag, o.path.display().to_string(), o.kind))
                .collect()
        };
        use Kind::{Dir, File};
        for name in ["run", "sim"] {
            assert_eq!(
                flags(&[
                    "vtolflock",
                    name,
                    "--summary-json",
                    "s.json",
                    "--plots",
                    "p"
                ]),
                [
                    ("--summary-json", "s.json".into(), File),
                    ("--plots", "p".into(), Dir)
                ]
            );
            assert_eq!(flags(&["vtolflock", name]), []);
        }
        assert_eq!(
            flags(&["vtolflock", "plot"]),
            [("--out", "plots".into(), Dir)]
        );
        assert_eq!(
            flags(&["vtolflock", "chaos", "--json", "c.json"]),
            [("--json", "c.json".into(), File)]
        );
        assert_eq!(
            flags(&["vtolflock", "bench", "lockstep", "--json", "b.json"]),
            [("--json", "b.json".into(), File)]
        );
        assert_eq!(
            flags(&["vtolflock", "bench", "scale", "--json", "b.json"]),
            [
                ("--out", "bench-scale".into(), Dir),
                ("--json", "b.json".into(), File)
            ]
        );
        assert_eq!(
            flags(&["vtolflock", "bench", "latency", "--json", "l.json"]),
            [("--json", "l.json".into(), File)]
        );
    }
}
