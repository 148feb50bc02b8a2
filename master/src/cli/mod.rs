//! The `modbots` command line: argument parsing and dispatch. Each command group lives in its
//! own file and returns an exit status; errors that end a command are printed here.

mod genome;
mod input;
mod run;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// modbots: co-evolution of bodies and brains of modular robots.
#[derive(Debug, Parser)]
#[command(name = "modbots", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Create, check, mutate and run genomes without a simulator.
    #[command(subcommand)]
    Genome(genome::GenomeCommand),
    /// Run (or resume) an experiment: the GA on local threads, stored in SQLite.
    Run(run::RunArgs),
}

/// Exit status for input that was read but is invalid (bad genome, bad CSV): 2, as for usage
/// errors, so scripts can tell bad input from a crash (1).
pub(crate) const EXIT_INVALID: u8 = 2;

/// Parses the command line and runs the command.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Genome(cmd) => genome::run(cmd),
        Command::Run(args) => run::main(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("modbots: {e:#}");
            ExitCode::FAILURE
        }
    }
}
