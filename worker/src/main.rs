//! `modbots-worker`: the worker's command line. All logic lives in the library.

fn main() -> std::process::ExitCode {
    modbots_worker::cli::main()
}
