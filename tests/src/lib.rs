//! Helpers for the cross-process tests: locating the workspace's binaries and running them.
//!
//! The binaries are found under the same `target/<profile>/` directory as the running test, so
//! `cargo test --workspace` (which builds the `modbots` and `modbots-worker` binaries for their
//! own crates' tests) is all that is needed.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

/// Path of a workspace binary next to the running test executable.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile> directory");
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.exists(),
        "{} is not built; run `cargo test --workspace` (or `cargo build --workspace`) first",
        path.display()
    );
    path
}

/// Runs a binary with arguments and optional standard input, returning its output.
pub fn run(name: &str, args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(binary(name))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn binary");
    {
        let mut pipe = child.stdin.take().expect("stdin pipe");
        if let Some(text) = stdin {
            // The binary may exit before reading (a usage error): a broken pipe is its answer.
            let _ = pipe.write_all(text.as_bytes());
        }
    }
    child.wait_with_output().expect("wait for binary")
}

/// Standard output as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).expect("utf-8 stdout")
}

/// Standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8(o.stderr.clone()).expect("utf-8 stderr")
}
