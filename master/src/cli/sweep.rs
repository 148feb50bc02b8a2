//! `modbots sweep`: the paper's tuning grid (`docs/reference.md` §5): every (body rate, control rate) pair
//! of two lists, `--repeats` runs each, through one worker pool, each cell an ordinary run
//! directory. Then a report over the finished cells, whose heat map names the best pair.
//!
//! Repeat k of every cell uses seed `--seed` + k, so the cells are compared on common random
//! numbers. A sweep started again skips finished cells and resumes an interrupted one, so a
//! sweep survives a crash or a Slurm time limit like a single run.

use super::run::{EvaluatorArgs, ExperimentArgs, Pool, invalid, run_one, start_log};
use super::{Context, EXIT_STOPPED};
use crate::report::{Request, read_run, write};
use crate::run::config_diff;
use crate::store::stored_run;
use anyhow::Context as _;
use clap::Args;
use modbots_common::ControllerKind;
use std::path::PathBuf;
use std::process::ExitCode;

/// The grid's values in the original's tuning scripts (`sbatch_ctrnn_make.sh`).
const RATES: [f64; 8] = [0.01, 0.08, 0.16, 0.24, 0.32, 0.48, 0.64, 0.82];
/// Control rates for the controllers whose rate is not divided by the module count.
const UNDIVIDED_CONTROL_RATES: [f64; 8] = [0.01, 0.02, 0.04, 0.08, 0.16, 0.24, 0.32, 0.48];
/// The paper's tuning runs were 50 generations long.
const TUNING_GENERATIONS: u64 = 50;
/// More cells than this is a typo, not an experiment.
const MAX_CELLS: usize = 10_000;

#[derive(Debug, Args)]
pub(crate) struct SweepArgs {
    #[command(flatten)]
    experiment: ExperimentArgs,
    /// Body (morphology) rates, comma separated (default: the paper's eight).
    #[arg(long, value_delimiter = ',')]
    body_rates: Vec<f64>,
    /// Control rates, comma separated (default: the paper's eight for the controller).
    #[arg(long, value_delimiter = ',')]
    control_rates: Vec<f64>,
    /// Runs per pair; repeat k uses seed --seed + k.
    #[arg(long, default_value_t = 4)]
    repeats: u64,
    /// Directory of the sweep (default: runs/sweep-<controller>); each cell is a run directory
    /// in it and the report goes to <dir>/report.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    evaluators: EvaluatorArgs,
}

/// The values of one rate list, checked: not empty, no repeats.
fn rates(given: &[f64], default: &[f64], what: &str) -> Result<Vec<f64>, String> {
    let list = if given.is_empty() {
        default.to_vec()
    } else {
        given.to_vec()
    };
    for (i, r) in list.iter().enumerate() {
        if list[..i].contains(r) {
            return Err(format!("{what} {r} is listed twice"));
        }
    }
    Ok(list)
}

pub(crate) fn main(args: SweepArgs, cx: &Context) -> anyhow::Result<ExitCode> {
    let mut base = match args.experiment.resolve()? {
        Ok(c) => c,
        Err(why) => return invalid(why),
    };
    if args.experiment.generations.is_none() && !config_sets_generations(&args.experiment)? {
        base.generations = TUNING_GENERATIONS;
    }
    let control_default = match base.controller {
        ControllerKind::Sine | ControllerKind::Decentralized => RATES,
        ControllerKind::Centralized | ControllerKind::Copy => UNDIVIDED_CONTROL_RATES,
    };
    let body = match rates(&args.body_rates, &RATES, "body rate") {
        Ok(r) => r,
        Err(why) => return invalid(why),
    };
    let control = match rates(&args.control_rates, &control_default, "control rate") {
        Ok(r) => r,
        Err(why) => return invalid(why),
    };
    if !(1..=1000).contains(&args.repeats) {
        return invalid(format!("--repeats must be 1..=1000, got {}", args.repeats));
    }
    let cells = body.len() * control.len() * args.repeats as usize;
    if cells > MAX_CELLS {
        return invalid(format!(
            "{} × {} pairs × {} repeats is {cells} runs; a sweep is limited to {MAX_CELLS}",
            body.len(),
            control.len(),
            args.repeats
        ));
    }
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/sweep-{}", base.controller)));

    // Every cell's configuration, checked before anything runs.
    let mut plan = Vec::new();
    for k in 0..args.repeats {
        for &b in &body {
            for &c in &control {
                let mut config = base.clone();
                config.rates.body = b;
                config.rates.control = c;
                config.seed = base.seed + k;
                if let Err(why) = config.check() {
                    return invalid(format!("body rate {b}, control rate {c}: {why}"));
                }
                let cell = dir.join(format!("body{b}-control{c}-seed{}", config.seed));
                if let Some(stored) = stored_run(&cell)?
                    && stored.config != config
                {
                    return invalid(format!(
                        "{} holds a different run; choose another --out. Differences:\n{}",
                        cell.display(),
                        config_diff(&stored.config, &config)
                    ));
                }
                plan.push((cell, config));
            }
        }
    }

    let pool = match Pool::start(&args.evaluators, cx)? {
        Ok(p) => p,
        Err(why) => return invalid(why),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    start_log(cx, &dir.join("sweep.log"))?;
    for (i, (cell, config)) in plan.iter().enumerate() {
        if stored_run(cell)?.is_some_and(|s| s.finished) {
            continue;
        }
        eprintln!(
            "modbots: sweep cell {}/{}: body rate {}, control rate {}, seed {}",
            i + 1,
            plan.len(),
            config.rates.body,
            config.rates.control,
            config.seed
        );
        let code = run_one(config.clone(), cell, &pool, cx)?;
        if code == ExitCode::from(EXIT_STOPPED) {
            eprintln!(
                "modbots: sweep stopped; run the same command again to continue it ({} of {} cells finished before this one)",
                i,
                plan.len()
            );
            return Ok(code);
        }
        if code != ExitCode::SUCCESS {
            return Ok(code);
        }
    }

    let mut runs = Vec::new();
    for (cell, _) in &plan {
        runs.push(read_run(cell)?);
    }
    let summary = write(
        Request {
            runs,
            unfinished: Vec::new(),
            interval: 100,
        },
        &dir.join("report"),
    )?;
    println!("{summary}");
    Ok(ExitCode::SUCCESS)
}

/// Whether the `--config` file names `generations` itself (then it is not replaced by the
/// tuning length).
fn config_sets_generations(e: &ExperimentArgs) -> anyhow::Result<bool> {
    let Some(path) = &e.config else {
        return Ok(false);
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(text
        .parse::<toml::Table>()
        .is_ok_and(|t| t.contains_key("generations")))
}
