//! Helpers for the cross-process tests: locating the workspace's binaries and running them.
//!
//! The binaries are found under the same `target/<profile>/` directory as the running test, so
//! `cargo test --workspace` (which builds the `modbots` and `modbots-worker` binaries for their
//! own crates' tests) is all that is needed. A binary older than any source it is built from is
//! stale (`cargo test -p modbots-tests` alone does not rebuild it): the tests then fail, naming
//! it, rather than test old code.

pub mod chaos;
pub mod http;
pub mod netns;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::SystemTime;

/// The workspace's root directory.
fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace")
        .to_path_buf()
}

/// The crates each binary is built from (their `Cargo.toml`, `build.rs`, `src/` and, for the
/// proto crate, the `.proto` files; the master also compiles in `assets/`).
fn sources_of(name: &str) -> &'static [&'static str] {
    match name {
        "modbots" => &["common", "proto", "worker", "master"],
        "modbots-worker" => &["common", "proto", "worker"],
        other => panic!("no such binary {other:?}"),
    }
}

/// The newest modification time under `path` (a file, or every file below a directory).
fn newest(path: &Path) -> Option<(SystemTime, PathBuf)> {
    let meta = std::fs::metadata(path).ok()?;
    if meta.is_file() {
        return Some((meta.modified().ok()?, path.to_path_buf()));
    }
    std::fs::read_dir(path)
        .ok()?
        .flatten()
        .filter_map(|e| newest(&e.path()))
        .max_by_key(|(t, _)| *t)
}

/// The newest source a binary is built from, and its time.
fn newest_source(name: &str) -> Option<(SystemTime, PathBuf)> {
    let root = workspace();
    sources_of(name)
        .iter()
        .flat_map(|c| {
            ["Cargo.toml", "build.rs", "src", "modbots", "assets"].map(|p| root.join(c).join(p))
        })
        .filter_map(|p| newest(&p))
        .max_by_key(|(t, _)| *t)
}

/// Path of a workspace binary next to the running test executable. Fails, naming it, if it is
/// missing or older than a source it is built from.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> (a test) or target/<profile>/<bin> (chaos-soak) ->
    // target/<profile>/<name>
    let mut dir = exe.parent().expect("target/<profile> directory");
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir = dir.parent().expect("target/<profile> directory");
    }
    binary_in(dir, name)
}

/// Path of binary `name` in `dir` (e.g. `target/release`), checked as [`binary`] checks it.
pub fn binary_in(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    let built = std::fs::metadata(&path)
        .and_then(|m| m.modified())
        .unwrap_or_else(|_| {
            panic!(
                "{} is not built; run `cargo test --workspace` (or `cargo build --workspace`) first",
                path.display()
            )
        });
    // The sources are walked once per binary and test process.
    type Newest = Option<(SystemTime, PathBuf)>;
    static NEWEST: std::sync::Mutex<Vec<(String, Newest)>> = std::sync::Mutex::new(Vec::new());
    let newest = {
        let mut known = NEWEST.lock().unwrap_or_else(|e| e.into_inner());
        match known.iter().find(|(n, _)| n == name) {
            Some((_, newest)) => newest.clone(),
            None => {
                let newest = newest_source(name);
                known.push((name.to_string(), newest.clone()));
                newest
            }
        }
    };
    if let Some((changed, source)) = newest {
        assert!(
            changed <= built,
            "{} is stale: {} changed after it was built; rebuild it (`cargo test --workspace` builds every binary) and run the tests again",
            path.display(),
            source.display()
        );
    }
    path
}

/// A loopback TCP port that the system has just handed out and nobody holds (for a process that
/// must be told its port in advance, such as a Slurm job's worker).
pub fn free_port() -> u16 {
    free_ports(1)[0]
}

/// `n` distinct free loopback ports (all held until every one is chosen).
pub fn free_ports(n: usize) -> Vec<u16> {
    let held: Vec<std::net::TcpListener> = (0..n)
        .map(|_| std::net::TcpListener::bind("127.0.0.1:0").expect("a free loopback port"))
        .collect();
    held.iter()
        .map(|l| l.local_addr().expect("its address").port())
        .collect()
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

/// A fresh (removed if present) scratch directory path for one test of this process. All of a
/// process's scratch directories share one parent, so run registers (`index.sqlite` beside the
/// run directories) stay private to the test process.
pub fn scratch_dir(name: &str) -> std::path::PathBuf {
    let parent = std::env::temp_dir().join(format!("modbots-tests-{}", std::process::id()));
    std::fs::create_dir_all(&parent).expect("scratch parent");
    let d = parent.join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Standard output as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).expect("utf-8 stdout")
}

/// Standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8(o.stderr.clone()).expect("utf-8 stderr")
}

/// A command running workspace binary `name`, in network namespace `namespace` if given
/// (`ip netns exec`, which keeps the process's id, so signals reach the binary).
fn command_in(namespace: Option<&str>, name: &str) -> Command {
    match namespace {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]).arg(binary(name));
            c
        }
        None => Command::new(binary(name)),
    }
}

/// A `modbots-worker serve` process on a loopback port chosen by the OS, killed on drop.
pub struct WorkerProcess {
    child: std::process::Child,
    /// host:port it listens on.
    pub address: String,
}

impl WorkerProcess {
    /// Starts a worker with `threads` threads and waits until it listens.
    pub fn start(threads: usize) -> WorkerProcess {
        WorkerProcess::start_with(&["--threads", &threads.to_string()], None)
    }

    /// Starts `modbots-worker serve --listen 127.0.0.1:0` with more arguments, and with
    /// `token` as its `MODBOTS_TOKEN` (none: the variable is removed).
    pub fn start_with(args: &[&str], token: Option<&str>) -> WorkerProcess {
        WorkerProcess::start_in(None, "127.0.0.1:0", args, token)
    }

    /// Starts `modbots-worker serve --listen LISTEN` with more arguments, in network namespace
    /// `namespace` if given (`ip netns exec`, which keeps the process's id, so signals reach
    /// the worker), with `token` as its `MODBOTS_TOKEN`.
    pub fn start_in(
        namespace: Option<&str>,
        listen: &str,
        args: &[&str],
        token: Option<&str>,
    ) -> WorkerProcess {
        use std::io::BufRead;
        let mut command = command_in(namespace, "modbots-worker");
        match token {
            Some(t) => command.env("MODBOTS_TOKEN", t),
            None => command.env_remove("MODBOTS_TOKEN"),
        };
        let mut child = command
            .args(["serve", "--listen", listen])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn worker");
        let mut line = String::new();
        std::io::BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("worker prints its address");
        let address = line
            .trim()
            .strip_prefix("listening on ")
            .expect("listening line")
            .to_string();
        WorkerProcess { child, address }
    }

    /// Sends `signal` (e.g. `-STOP`: the process hangs with its connections open).
    pub fn signal(&self, signal: &str) {
        Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status()
            .expect("kill");
    }

    /// Sends SIGKILL now.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Sends SIGTERM and returns the exit status.
    pub fn terminate(mut self) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .expect("kill -TERM");
        self.child.wait().expect("wait for worker")
    }
}

impl Drop for WorkerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs the experiment `spec` (TOML) alone and undisturbed with `modbots run --config` on 2
/// in-process threads into `dir` (the spec is written beside it): the reference that the
/// service, chaos and fault tests compare their runs with.
pub fn run_alone(spec: &str, dir: &Path) {
    let file = dir.with_extension("toml");
    std::fs::write(&file, spec).expect("write the spec");
    let out = run(
        "modbots",
        &[
            "run",
            "--config",
            file.to_str().expect("a UTF-8 path"),
            "--threads",
            "2",
            "--out",
            dir.to_str().expect("a UTF-8 path"),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

/// A run's stored individuals as (generation, index, genome, fitness bits), in population
/// order: what two runs must agree on exactly. Read through the master's store, which reads
/// every schema version.
pub fn stored_results(dir: &std::path::Path) -> Vec<(i64, i64, String, Option<u64>)> {
    let store =
        modbots_master::RunStore::open_read_only(&dir.join("run.sqlite")).expect("open run store");
    let rows = store.all_individuals().expect("read individuals");
    store.close().expect("close run store");
    rows.into_iter()
        .map(|r| {
            let fitness = r.fitness().map(f64::to_bits);
            (r.generation as i64, r.index as i64, r.genome, fitness)
        })
        .collect()
}

/// A `modbots serve` process on a loopback port chosen by the OS, its stderr collected, killed
/// on drop.
pub struct ServiceProcess {
    child: std::process::Child,
    /// host:port it listens on.
    pub address: String,
    log: std::sync::Arc<std::sync::Mutex<String>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl ServiceProcess {
    /// Starts `modbots serve --listen 127.0.0.1:0 --data DATA` with more arguments and with
    /// `token` as its `MODBOTS_TOKEN`, and waits until it serves.
    pub fn start(data: &std::path::Path, args: &[&str], token: Option<&str>) -> ServiceProcess {
        ServiceProcess::start_at(data, "127.0.0.1:0", args, token)
    }

    /// [`ServiceProcess::start`] on a given address (a restart on the same data directory and
    /// port, which joined workers find again).
    pub fn start_at(
        data: &std::path::Path,
        listen: &str,
        args: &[&str],
        token: Option<&str>,
    ) -> ServiceProcess {
        ServiceProcess::start_in(None, data, listen, args, token)
    }

    /// [`ServiceProcess::start_at`] in network namespace `namespace` if given (`ip netns exec`,
    /// which keeps the process's id, so signals reach the service).
    pub fn start_in(
        namespace: Option<&str>,
        data: &std::path::Path,
        listen: &str,
        args: &[&str],
        token: Option<&str>,
    ) -> ServiceProcess {
        use std::io::BufRead;
        let mut command = command_in(namespace, "modbots");
        match token {
            Some(t) => command.env("MODBOTS_TOKEN", t),
            None => command.env_remove("MODBOTS_TOKEN"),
        };
        let mut child = command
            .args(["serve", "--listen", listen, "--data"])
            .arg(data)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn modbots serve");
        let mut lines = std::io::BufReader::new(child.stderr.take().expect("stderr")).lines();
        let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let mut address = None;
        for line in lines.by_ref() {
            let line = line.expect("stderr line");
            log.lock().unwrap().push_str(&format!("{line}\n"));
            if let Some(rest) = line.strip_prefix("modbots: serving experiments on ") {
                address = rest.split(',').next().map(str::to_string);
                break;
            }
        }
        let address = address
            .unwrap_or_else(|| panic!("modbots serve did not start:\n{}", log.lock().unwrap()));
        // Keep draining stderr: a closed pipe would end the service at its next message.
        let sink = log.clone();
        let reader = std::thread::spawn(move || {
            for line in lines.map_while(Result::ok) {
                sink.lock().unwrap().push_str(&format!("{line}\n"));
            }
        });
        ServiceProcess {
            child,
            address,
            log,
            reader: Some(reader),
        }
    }

    /// Waits up to `timeout` for the service to exit by itself; its status, or None if it still
    /// runs.
    pub fn wait_exit(&mut self, timeout: std::time::Duration) -> Option<std::process::ExitStatus> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("wait for modbots serve") {
                if let Some(r) = self.reader.take() {
                    let _ = r.join();
                }
                return Some(status);
            }
            if std::time::Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// Sends SIGKILL and waits for the process; returns what it wrote to stderr.
    pub fn kill(mut self) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        self.log()
    }

    /// Waits up to 30 s for a line of stderr that starts with `prefix`; returns the rest of it.
    pub fn wait_for_line(&self, prefix: &str) -> String {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        loop {
            if let Some(rest) = self
                .log()
                .lines()
                .find_map(|l| l.strip_prefix(prefix).map(str::to_string))
            {
                return rest;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "modbots serve wrote no line starting {prefix:?}:\n{}",
                self.log()
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// The dashboard's host:port (the service was started with `--http`).
    pub fn dashboard(&self) -> String {
        self.wait_for_line("modbots: serving the dashboard on http://")
            .trim_end_matches('/')
            .to_string()
    }

    /// What the service wrote to stderr so far.
    pub fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    /// Sends SIGTERM and waits for the service to exit; returns its status.
    pub fn terminate(mut self) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .expect("kill -TERM");
        let status = self.child.wait().expect("wait for modbots serve");
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        status
    }
}

impl Drop for ServiceProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A tmpfs of a given size mounted at a directory (created if missing), unmounted on drop: a
/// small file system to fill to ENOSPC. Mounting needs root.
pub struct Tmpfs(pub PathBuf);

impl Tmpfs {
    /// Mounts a tmpfs of `size` (as `mount -o size=`, e.g. `16m`) at `dir`.
    pub fn mount(dir: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(dir).expect("create the mount point");
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .expect("run mount");
        assert!(
            status.success(),
            "cannot mount a tmpfs at {} (needs root)",
            dir.display()
        );
        Tmpfs(dir.to_path_buf())
    }

    /// Fills it with zeros until the file system refuses; returns the filler, whose removal
    /// frees the space again.
    pub fn fill(&self) -> PathBuf {
        let filler = self.0.join("filler");
        let mut f = std::fs::File::create(&filler).expect("create the filler");
        let block = vec![0u8; 64 * 1024];
        loop {
            match f.write_all(&block) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::StorageFull => break,
                Err(e) => panic!("filling {}: {e}", self.0.display()),
            }
        }
        // Whatever is left below a block.
        let _ = f.write_all(&[0u8; 512]);
        filler
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}
