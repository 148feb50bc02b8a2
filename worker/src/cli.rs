//! The `modbots-worker` command line.

use clap::{Parser, Subcommand};
use modbots_common::settings::EvalSettingsArgs;
use std::process::ExitCode;

/// modbots-worker: evaluates modbots genomes.
#[derive(Debug, Parser)]
#[command(name = "modbots-worker", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the evaluation settings that the given file, preset and flags resolve to, as the
    /// TOML [eval] table (the form a settings file takes).
    Settings {
        #[command(flatten)]
        settings: EvalSettingsArgs,
    },
}

/// Parses the command line and runs the command.
pub fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Settings { settings } => match settings.resolve() {
            Ok(s) => {
                print!("{}", s.to_toml_document());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("modbots-worker: {e}");
                ExitCode::from(2)
            }
        },
    }
}
