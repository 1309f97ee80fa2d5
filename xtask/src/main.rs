//! `cargo xtask <task>`: the project's tooling in Rust instead of shell scripts.
//!
//! - `test [cargo test args]`: installs the Python oracle into `.venv`
//!   (pinned in `xtask/oracle-requirements.txt`), points the tests at it with
//!   `CAGECAP_PYTHON` and runs every test of the workspace.
//! - `bench [row ...]`: runs each named Rust benchmark and its Python peer
//!   on the same input in one run and prints both medians and the ratio.
//! - `fixtures [--check]`: regenerates `fixtures/` (see docs/architecture.md).

mod bench;
mod fixtures;
mod oracle;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("test") => test(&args[1..]),
        Some("bench") => bench::run(&args[1..]),
        Some("fixtures") => fixtures::run(&args[1..]),
        Some("oracle") => oracle::ensure().map(|p| println!("{}", p.display())),
        _ => Err("usage: cargo xtask <test|bench|fixtures|oracle> [args]\n  \
                  test [args]   install the oracle and run every test (args go to cargo test)\n  \
                  bench [rows]  run Rust benchmarks beside their Python peers (`bench --list`)\n  \
                  fixtures [--check]  regenerate fixtures/ (--check: compare only), fail on drift\n  \
                  oracle        install the oracle and print its Python"
            .to_string()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xtask: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in <root>/xtask")
        .to_path_buf()
}

/// Runs a command in the workspace root, failing with its name on error.
pub fn run_cmd(cmd: &mut Command) -> Result<(), String> {
    let status = cmd
        .current_dir(root())
        .status()
        .map_err(|e| format!("cannot start {cmd:?}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{cmd:?} failed with {status}"))
    }
}

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

fn test(extra: &[String]) -> Result<(), String> {
    let python = oracle::ensure()?;
    eprintln!("xtask: oracle python is {}", python.display());
    let mut cmd = cargo();
    cmd.args(["test", "--workspace"])
        .args(extra)
        .env("CAGECAP_PYTHON", &python);
    run_cmd(&mut cmd)
}
