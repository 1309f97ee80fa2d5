//! The `cagecap` command line: parses arguments and calls the libraries,
//! nothing else. `cagecap <verb> [inputs] -o <output> [options]`; `--json`
//! prints one machine-readable object on stdout, human messages go to
//! stderr. Exit codes: 0 success, 1 user error (one-line reason), 2 bad usage.

mod carve;
mod eval;
mod info;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "cagecap", version, about = "Cage-based performance capture", long_about = None)]
struct Cli {
    #[command(subcommand)]
    verb: Verb,
}

#[derive(Subcommand)]
enum Verb {
    /// Print a mesh's size, area, volume, bounding box and topology.
    #[command(after_help = "Example:\n  cagecap info crane/mesh_0000.obj --json")]
    Info(info::Args),
    /// Carve the visual hull of one capture frame into a watertight, smoothed mesh.
    #[command(
        after_help = "Example:\n  cagecap carve capture/ --frame 0 --resolution 256 -o hull.obj --points points.ply --json"
    )]
    Carve(carve::Args),
    /// Silhouette XOR error of a mesh against one capture frame.
    #[command(after_help = "Example:\n  cagecap eval capture/ --frame 0 --mesh hull.obj --json")]
    Eval(eval::Args),
    /// Run the main job on an embedded synthetic performer.
    #[command(after_help = "Example:\n  cagecap demo -o out/demo")]
    Demo {
        /// Output folder.
        #[arg(short, long, default_value = "out/demo")]
        output: std::path::PathBuf,
    },
}

/// A user error: printed as one line, exit code 1.
pub type CliResult = Result<(), String>;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.verb {
        Verb::Info(args) => info::run(args),
        Verb::Carve(args) => carve::run(args),
        Verb::Eval(args) => eval::run(args),
        Verb::Demo { output } => {
            eprintln!(
                "cagecap demo: the demo (synthetic performer → cage → conversion, written under {}) \
                 arrives with the capture pipeline; today `cagecap info <mesh>` works.",
                output.display()
            );
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::from(1)
        }
    }
}
