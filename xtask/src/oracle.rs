//! The Python oracle: a virtual environment in `<root>/.venv` with the
//! pinned packages of `xtask/oracle-requirements.txt`, installed once and
//! re-installed when that file changes.

use crate::{root, run_cmd};
use std::path::PathBuf;
use std::process::Command;

/// Makes sure the oracle is installed and returns its interpreter.
pub fn ensure() -> Result<PathBuf, String> {
    let root = root();
    let venv = root.join(".venv");
    let python = venv.join("bin").join("python");
    let requirements = root.join("xtask").join("oracle-requirements.txt");
    let wanted = std::fs::read_to_string(&requirements)
        .map_err(|e| format!("{}: {e}", requirements.display()))?;
    let stamp = venv.join(".cagecap-requirements");
    if python.is_file() && std::fs::read_to_string(&stamp).ok().as_deref() == Some(&wanted) {
        return Ok(python);
    }
    if !python.is_file() {
        eprintln!("xtask: creating {}", venv.display());
        let host = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
        run_cmd(Command::new(host).args(["-m", "venv"]).arg(&venv))?;
    }
    eprintln!("xtask: installing the oracle ({})", requirements.display());
    run_cmd(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "-r",
            ])
            .arg(&requirements),
    )?;
    run_cmd(Command::new(&python).args([
        "-c",
        "import numpy, scipy, trimesh, rtree, igl; print('oracle ready: trimesh', trimesh.__version__)",
    ]))?;
    std::fs::write(&stamp, wanted).map_err(|e| format!("{}: {e}", stamp.display()))?;
    Ok(python)
}
