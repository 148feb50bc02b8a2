//! Chaos (`modbots_tests::chaos`): one seeded scenario per test, with every fault of the
//! processes and the proxy; then with a full disk too; then with links down between network
//! namespaces. Each must finish every experiment with results bit-identical to undisturbed
//! runs. `MODBOTS_CHAOS_SEED` replays another schedule (default 1).

use modbots_tests::chaos::{Options, baselines, scenario};
use modbots_tests::scratch_dir;

fn seed() -> u64 {
    std::env::var("MODBOTS_CHAOS_SEED")
        .ok()
        .map_or(1, |s| s.parse().expect("MODBOTS_CHAOS_SEED is a number"))
}

fn check(name: &str, disk: bool, links: bool) {
    let root = scratch_dir(name);
    let baselines = baselines(&root.join("baselines"));
    let summary = scenario(
        &root.join("scenario"),
        &baselines,
        Options {
            seed: seed(),
            disk,
            links,
        },
    );
    eprintln!("{summary}");
    assert_eq!(summary.finished, baselines.len(), "{summary}");
    assert!(
        summary.mismatches.is_empty(),
        "{summary}: {:?} differ from their undisturbed runs",
        summary.mismatches
    );
}

#[test]
fn a_seeded_scenario_of_process_and_network_faults_loses_nothing() {
    check("chaos", false, false);
}

/// The same scenario with the data directory on a small tmpfs, which is also filled to ENOSPC
/// at random times: the master must stop naming it, and resume once space is freed.
#[test]
#[ignore = "needs root (mounts a tmpfs)"]
fn a_seeded_scenario_with_a_full_disk_too_loses_nothing() {
    check("chaos-disk", true, false);
}

/// The same scenario with every worker in a network namespace of its own, whose link is set
/// down for a few seconds and up again at random times.
#[test]
#[ignore = "needs root (network namespaces)"]
fn a_seeded_scenario_with_links_down_between_network_namespaces_loses_nothing() {
    check("chaos-links", false, true);
}
