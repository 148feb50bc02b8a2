//! `modbots-worker`: the worker's command line. All logic lives in the library.

fn main() -> std::process::ExitCode {
    // Die quietly when the reader of standard output goes away (`... | head`), as Unix tools
    // do, instead of panicking in `println!` on EPIPE. Rust ignores SIGPIPE by default.
    // SAFETY: restoring a signal's default disposition at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    modbots_worker::cli::main()
}
