//! The `cagecap` command line: parses arguments and calls the libraries,
//! nothing else. `cagecap <verb> [inputs] -o <output> [options]`; `--json`
//! prints one machine-readable object on stdout, human messages go to
//! stderr. Exit codes: 0 success, 1 user error (one-line reason), 2 bad usage.

mod autocage;
mod bind;
mod carve;
mod convert;
mod deform;
mod demo;
mod eval;
mod ik;
mod info;
mod synth;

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
    /// Build a closed, intersection-free cage of about N vertices around a mesh.
    #[command(
        after_help = "Example:\n  cagecap autocage crane/mesh_0000.obj --vertices 141 -o cage.obj --json"
    )]
    Autocage(autocage::Args),
    /// Bind a mesh to a cage with generalized barycentric coordinates.
    #[command(
        after_help = "Example:\n  cagecap bind --mesh crane/mesh_0000.obj --cage cage.obj --coords harmonic --grid 64 --sparsify 16 -o crane.bind"
    )]
    Bind(bind::Args),
    /// Deform a bound mesh with a deformed copy of its cage.
    #[command(
        after_help = "Example:\n  cagecap deform --binding crane.bind --cage cage_moved.obj -o crane_moved.obj"
    )]
    Deform(deform::Args),
    /// Convert a mesh animation into a cage animation (Savoye 2014, §3.3).
    #[command(
        after_help = "Example:\n  cagecap convert crane/ --cage-vertices 141 --constraints 5% -o out/crane"
    )]
    Convert(convert::Args),
    /// CageIK: the cage that brings template anchors to 3D targets (§2.3).
    #[command(
        after_help = "Example:\n  cagecap ik --binding out/crane/binding.ccb --constraints drag.json -o posed.obj --cage-out cage.obj"
    )]
    Ik(ik::Args),
    /// Synthesize a multi-view capture with ground truth (performer or mesh sequence).
    #[command(
        after_help = "Examples:\n  cagecap synth -o out/performer --preset tiny\n  \
                            cagecap synth --from-sequence crane/ -o out/crane --frames 0..20 --cameras 8"
    )]
    Synth(synth::Args),
    /// Carve the visual hull of one capture frame into a watertight, smoothed mesh.
    #[command(
        after_help = "Example:\n  cagecap carve capture/ --frame 0 --resolution 256 -o hull.obj --points points.ply --json"
    )]
    Carve(carve::Args),
    /// Silhouette XOR error of a mesh against one capture frame.
    #[command(after_help = "Example:\n  cagecap eval capture/ --frame 0 --mesh hull.obj --json")]
    Eval(eval::Args),
    /// Run the main job on the embedded synthetic performer: animate, cage,
    /// bind (MVC) and convert its whole animation into a cage animation.
    #[command(
        after_help = "Examples:\n  cagecap demo -o out/demo\n  cagecap demo -o out/demo --frames 8 --constraints 5% --json"
    )]
    Demo(demo::Args),
}

/// A user error: printed as one line, exit code 1.
pub type CliResult = Result<(), String>;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.verb {
        Verb::Info(args) => info::run(args),
        Verb::Autocage(args) => autocage::run(args),
        Verb::Bind(args) => bind::run(args),
        Verb::Deform(args) => deform::run(args),
        Verb::Convert(args) => convert::run(args),
        Verb::Ik(args) => ik::run(args),
        Verb::Synth(args) => synth::run(args),
        Verb::Carve(args) => carve::run(args),
        Verb::Eval(args) => eval::run(args),
        Verb::Demo(args) => demo::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::from(1)
        }
    }
}
