//! `modbots`: the master's command line. All logic lives in the library.

fn main() -> std::process::ExitCode {
    modbots_master::cli::main()
}
