//! `chaos-soak`: the chaos scenarios of `tests/tests/chaos.rs`, one after another with seeds
//! 1, 2, 3, … for as long as asked, and the totals: faults of each kind injected, experiments
//! finished, and experiments whose results differ from their undisturbed runs.
//!
//! ```sh
//! cargo build --workspace && cargo run -p modbots-tests --bin chaos-soak -- --minutes 30 --disk --links
//! ```
//!
//! `--disk` and `--links` (root) take turns with the plain scenario: with both, seeds cycle
//! through plain, full disk and links down. A scenario that fails (a store that fails its
//! integrity check, experiments that do not finish in time, a panic in a log) is counted and
//! named, and the soak goes on. It exits 1 if any scenario failed or any result differed.

use modbots_tests::chaos::{Options, Summary, baselines, scenario};
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::{Duration, Instant};

struct Args {
    minutes: f64,
    disk: bool,
    links: bool,
    first_seed: u64,
}

fn parse() -> Result<Args, String> {
    let mut args = Args {
        minutes: 30.0,
        disk: false,
        links: false,
        first_seed: 1,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--minutes" => {
                let v = value("--minutes")?;
                args.minutes = v
                    .parse()
                    .ok()
                    .filter(|m: &f64| *m > 0.0)
                    .ok_or(format!("--minutes must be a positive number, got {v:?}"))?;
            }
            "--first-seed" => {
                let v = value("--first-seed")?;
                args.first_seed = v
                    .parse()
                    .map_err(|_| format!("--first-seed must be a whole number, got {v:?}"))?;
            }
            "--disk" => args.disk = true,
            "--links" => args.links = true,
            "-h" | "--help" => {
                println!(
                    "chaos-soak [--minutes M (30)] [--disk] [--links] [--first-seed S (1)]: chaos scenarios for M minutes (--disk and --links need root)"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other:?} (see --help)")),
        }
    }
    Ok(args)
}

fn main() -> ExitCode {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("chaos-soak: {e}");
            return ExitCode::from(2);
        }
    };
    let root = std::env::temp_dir().join(format!("modbots-soak-{}", std::process::id()));
    let started = Instant::now();
    let baselines = baselines(&root.join("baselines"));
    eprintln!(
        "chaos-soak: baselines made in {:.0?}; soaking for {} minutes",
        started.elapsed(),
        args.minutes
    );
    let mut kinds = vec![(false, false)];
    if args.disk {
        kinds.push((true, false));
    }
    if args.links {
        kinds.push((false, true));
    }
    // The time asked for is the scenarios' (at least one runs); the baselines come first.
    let soak = Instant::now();
    let until = soak + Duration::from_secs_f64(args.minutes * 60.0);
    let mut summaries: Vec<Summary> = Vec::new();
    let mut failed: Vec<(u64, String)> = Vec::new();
    let mut seed = args.first_seed;
    loop {
        let (disk, links) = kinds[(seed - args.first_seed) as usize % kinds.len()];
        let dir = root.join(format!("seed-{seed}"));
        let options = Options { seed, disk, links };
        let run = std::panic::catch_unwind(|| scenario(&dir, &baselines, options));
        match run {
            Ok(summary) => {
                println!(
                    "{}{summary}",
                    match (disk, links) {
                        (true, _) => "[full disk] ",
                        (_, true) => "[links] ",
                        _ => "",
                    }
                );
                summaries.push(summary);
                let _ = std::fs::remove_dir_all(&dir);
            }
            Err(panic) => {
                let why = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "a panic".into());
                println!("seed {seed}: FAILED: {why}");
                failed.push((seed, why));
            }
        }
        seed += 1;
        if Instant::now() >= until {
            break;
        }
    }
    let mut faults: BTreeMap<&str, usize> = BTreeMap::new();
    for s in &summaries {
        for (k, n) in &s.faults {
            *faults.entry(k).or_default() += n;
        }
    }
    let mismatches: usize = summaries.iter().map(|s| s.mismatches.len()).sum();
    let totals = serde_json::json!({
        "minutes": soak.elapsed().as_secs_f64() / 60.0,
        "scenarios": summaries.len() + failed.len(),
        "scenarios_failed": failed.iter().map(|(s, _)| s).collect::<Vec<_>>(),
        "faults": faults,
        "faults_total": faults.values().sum::<usize>(),
        "full_disks_that_stopped_the_master": summaries.iter().map(|s| s.disk_stops).sum::<usize>(),
        "silent_workers_dropped": summaries.iter().map(|s| s.drops).sum::<usize>(),
        "experiments_finished": summaries.iter().map(|s| s.finished).sum::<usize>(),
        "experiments_differing": mismatches,
    });
    println!("{totals}");
    let _ = std::fs::remove_dir_all(&root);
    if failed.is_empty() && mismatches == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
