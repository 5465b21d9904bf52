//! `holorig check-config FILE`: parse and validate a rig file, print a summary or every error
//! (file:line:column: key: message), and fail when there is one.

use clap::Args;
use holorig_config::Rig;
use std::path::PathBuf;

/// Options of `holorig check-config`.
#[derive(Args)]
pub struct CheckConfigArgs {
    /// The rig file (TOML), e.g. config/rig.toml.
    pub file: PathBuf,
}

/// Check the file: "OK: ..." on stdout, or the errors on stderr and a failure.
pub fn run(args: &CheckConfigArgs) -> anyhow::Result<()> {
    match Rig::load(&args.file) {
        Ok(rig) => {
            println!("OK: {}", rig.summary());
            Ok(())
        }
        Err(errors) => {
            eprintln!("{errors}");
            let n = errors.0.len();
            anyhow::bail!(
                "{}: {n} error{}",
                args.file.display(),
                if n == 1 { "" } else { "s" }
            )
        }
    }
}
