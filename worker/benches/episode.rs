//! `cargo bench -p modbots-worker`: CPU cost of a full 22 s episode (early stop off) for
//! bodies of 3, 6, 10 and 15 modules under sine control, with the joint accuracy, using the
//! same measurement as `modbots-worker bench --modules K`: for the model (version 2), then for
//! model version 1 (`Solver::VERSION_1`, `bench --model-version 1`).
//!
//! Quote speed only as a ratio against a MuJoCo benchmark of the same bodies measured in the
//! same run (`docs/simulation.md`): these machines vary about 2× from day to day.

use modbots_common::ControllerKind;
use modbots_worker::bench::{BenchConfig, run};
use modbots_worker::model::{Solver, Variant};

fn main() {
    // `cargo test --benches` runs bench targets with `--bench` absent: keep that quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    let count = if quick { 2 } else { 30 };
    println!(
        "solver     modules  episode_ms_median  episode_ms_p90  episodes_per_core_s  limit_excess_deg_p90  anchor_gap_p90"
    );
    for (name, solver) in [("model 2", Solver::MODEL), ("model 1", Solver::VERSION_1)] {
        for modules in [3, 6, 10, 15] {
            let r = run(&BenchConfig {
                count,
                seed: 1,
                controller: ControllerKind::Sine,
                modules: Some(modules),
                variant: Variant {
                    solver,
                    ..Variant::MODEL
                },
            })
            .expect("the initial distribution draws bodies of 3 to 15 modules");
            println!(
                "{name:<9}  {modules:>7}  {:>17.2}  {:>14.2}  {:>19.1}  {:>20.2}  {:>14.4}",
                r.episode_ms_median,
                r.episode_ms_p90,
                r.episodes_per_core_second,
                r.limit_excess_deg_p90,
                r.anchor_gap_p90
            );
        }
    }
}
