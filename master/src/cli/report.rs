//! `modbots report RUN... --out DIR [--include-unfinished]`: the paper's statistics (§7 of the
//! reference) over stored runs, as `stats.md`, `stats.csv` and `runs.csv`. Figures come next.
//!
//! Runs are grouped by their configuration without the seed; a group is named by its
//! controller, with a variant number when two groups share one. Unfinished runs are listed and
//! left out unless `--include-unfinished`. The tests are the paper's: two-sided Mann–Whitney U
//! for every pair of groups on the best-so-far fitness F(50) and F(final) (one family,
//! Bonferroni α = 0.05/12) and on the expressed module count of each run's best individual
//! (α = 0.05/6). A test a group cannot take (no run reaches generation 50, say) is reported as
//! not applicable.

use crate::run::STORE_FILE;
use crate::stats::{Method, mann_whitney};
use crate::store::Store;
use anyhow::Context;
use clap::Args;
use modbots_common::ControllerKind;
use modbots_common::experiment::ExperimentConfig;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Args)]
pub(crate) struct ReportArgs {
    /// Run directories.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Directory to write the report into.
    #[arg(long)]
    out: PathBuf,
    /// Include runs that have not finished all their generations.
    #[arg(long)]
    include_unfinished: bool,
}

/// What the statistics need of one run.
struct RunData {
    dir: PathBuf,
    config: ExperimentConfig,
    last: u64,
    finished: bool,
    /// Best-so-far fitness F(g), g = 0..=last.
    best_so_far: Vec<Option<f64>>,
    /// Expressed modules of the run's best individual (the first to reach its maximum).
    best_expressed: Option<usize>,
}

fn read_run(dir: &Path) -> anyhow::Result<RunData> {
    let store = Store::open_read_only(&dir.join(STORE_FILE))?;
    store.check_schema()?;
    let crate::run::StoredRun {
        config,
        last_generation: last,
        finished,
    } = store
        .stored_run()
        .with_context(|| dir.display().to_string())?
        .with_context(|| format!("{} has no committed generation", dir.display()))?;
    let mut best_so_far = Vec::new();
    for g in 0..=last {
        best_so_far.push(
            store
                .generation(g)?
                .context("missing generation")?
                .best_so_far,
        );
    }
    let best_at = store.generation(last)?.and_then(|g| g.best_so_far_at);
    let best_expressed = match best_at {
        Some((g, i)) => store.individuals(g)?.get(i).map(|r| r.expressed_count),
        None => None,
    };
    Ok(RunData {
        dir: dir.to_path_buf(),
        config,
        last,
        finished,
        best_so_far,
        best_expressed,
    })
}

/// A group of runs sharing a configuration but the seed.
struct Group {
    label: String,
    key: String,
    runs: Vec<RunData>,
}

fn controller_rank(c: ControllerKind) -> usize {
    ControllerKind::ALL
        .iter()
        .position(|&k| k == c)
        .unwrap_or(usize::MAX)
}

fn group(runs: Vec<RunData>) -> Vec<Group> {
    let mut groups: Vec<Group> = Vec::new();
    for run in runs {
        let mut c = run.config.clone();
        c.seed = 0;
        let key = c.to_toml();
        match groups.iter_mut().find(|g| g.key == key) {
            Some(g) => g.runs.push(run),
            None => groups.push(Group {
                label: String::new(),
                key,
                runs: vec![run],
            }),
        }
    }
    groups.sort_by_key(|g| controller_rank(g.runs[0].config.controller));
    for i in 0..groups.len() {
        let controller = groups[i].runs[0].config.controller;
        let same: Vec<usize> = (0..groups.len())
            .filter(|&j| groups[j].runs[0].config.controller == controller)
            .collect();
        groups[i].label = if same.len() == 1 {
            controller.to_string()
        } else {
            let k = same.iter().position(|&j| j == i).unwrap_or(0) + 1;
            format!("{controller} (variant {k})")
        };
    }
    groups
}

/// One row of `stats.csv`.
struct TestRow {
    family: &'static str,
    measure: String,
    a: String,
    b: String,
    n: (usize, usize),
    result: Option<(f64, f64, Method)>,
    alpha: f64,
    note: String,
}

/// The Bonferroni α of the paper's two families.
const FITNESS_ALPHA: f64 = 0.05 / 12.0;
const MODULES_ALPHA: f64 = 0.05 / 6.0;

fn tests(groups: &[Group]) -> Vec<TestRow> {
    let mut rows = Vec::new();
    let fitness_at = |g: &Group, generation: Option<u64>| -> Vec<f64> {
        g.runs
            .iter()
            .filter_map(|r| match generation {
                Some(at) => r.best_so_far.get(at as usize).copied().flatten(),
                None => r.best_so_far.last().copied().flatten(),
            })
            .collect()
    };
    let modules = |g: &Group| -> Vec<f64> {
        g.runs
            .iter()
            .filter_map(|r| r.best_expressed.map(|m| m as f64))
            .collect()
    };
    type Measure<'a> = (
        &'static str,
        String,
        Box<dyn Fn(&Group) -> Vec<f64> + 'a>,
        f64,
    );
    let measures: Vec<Measure> = vec![
        (
            "fitness",
            "best-so-far fitness at generation 50".into(),
            Box::new(|g: &Group| fitness_at(g, Some(50))),
            FITNESS_ALPHA,
        ),
        (
            "fitness",
            "best-so-far fitness at each run's final generation".into(),
            Box::new(|g: &Group| fitness_at(g, None)),
            FITNESS_ALPHA,
        ),
        (
            "modules",
            "expressed modules of each run's best individual".into(),
            Box::new(modules),
            MODULES_ALPHA,
        ),
    ];
    for (family, measure, values, alpha) in &measures {
        for i in 0..groups.len() {
            for j in i + 1..groups.len() {
                let (x, y) = (values(&groups[i]), values(&groups[j]));
                let result = mann_whitney(&x, &y).map(|r| (r.u, r.p, r.method));
                let note = if result.is_none() {
                    "not applicable: a group has no run with this measure".to_string()
                } else {
                    String::new()
                };
                rows.push(TestRow {
                    family,
                    measure: measure.clone(),
                    a: groups[i].label.clone(),
                    b: groups[j].label.clone(),
                    n: (x.len(), y.len()),
                    result,
                    alpha: *alpha,
                    note,
                });
            }
        }
    }
    rows
}

use super::csv_field;

pub(crate) fn main(args: ReportArgs) -> anyhow::Result<ExitCode> {
    let mut runs = Vec::new();
    let mut unfinished = Vec::new();
    for dir in &args.runs {
        if !dir.join(STORE_FILE).exists() {
            eprintln!(
                "modbots: {} holds no run ({STORE_FILE} is missing)",
                dir.display()
            );
            return Ok(ExitCode::from(super::EXIT_INVALID));
        }
        let run = read_run(dir)?;
        if run.finished || args.include_unfinished {
            if !run.finished {
                unfinished.push(format!("{} (included)", run.dir.display()));
            }
            runs.push(run);
        } else {
            unfinished.push(format!(
                "{} (left out: generation {} of {})",
                run.dir.display(),
                run.last,
                run.config.generations
            ));
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let groups = group(runs);
    let rows = tests(&groups);

    let mut runs_csv = String::from(
        "group,dir,seed,last_generation,finished,fitness_50,fitness_final,best_expressed\n",
    );
    for g in &groups {
        for r in &g.runs {
            let f = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:?}"));
            let _ = writeln!(
                runs_csv,
                "{},{},{},{},{},{},{},{}",
                csv_field(&g.label),
                csv_field(&r.dir.display().to_string()),
                r.config.seed,
                r.last,
                r.finished,
                f(r.best_so_far.get(50).copied().flatten()),
                f(r.best_so_far.last().copied().flatten()),
                r.best_expressed.map_or(String::new(), |m| m.to_string())
            );
        }
    }
    let mut stats_csv =
        String::from("family,measure,group_a,group_b,n_a,n_b,u,p,method,alpha,significant,note\n");
    for t in &rows {
        let (u, p, method, significant) = match t.result {
            Some((u, p, m)) => (
                format!("{u:?}"),
                format!("{p:?}"),
                format!("{m:?}").to_lowercase(),
                (p < t.alpha).to_string(),
            ),
            None => Default::default(),
        };
        let _ = writeln!(
            stats_csv,
            "{},{},{},{},{},{},{u},{p},{method},{:?},{significant},{}",
            t.family,
            csv_field(&t.measure),
            csv_field(&t.a),
            csv_field(&t.b),
            t.n.0,
            t.n.1,
            t.alpha,
            csv_field(&t.note)
        );
    }

    let mut md = String::from("# Statistics\n\n");
    md.push_str("Two-sided Mann–Whitney U tests as `scipy.stats.mannwhitneyu(x, y)` computes them by default (checked against scipy 1.16.3): the exact distribution when a group has at most 8 values and nothing is tied, else the normal approximation with tie and continuity corrections. Bonferroni α as in the paper: 0.05/12 for the 12 fitness tests, 0.05/6 for the 6 module-count tests.\n\n## Groups\n\n| group | runs | final generations |\n|---|---|---|\n");
    for g in &groups {
        let mut lasts: Vec<u64> = g.runs.iter().map(|r| r.last).collect();
        lasts.sort_unstable();
        lasts.dedup();
        let lasts: Vec<String> = lasts.iter().map(u64::to_string).collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} |",
            g.label,
            g.runs.len(),
            lasts.join(", ")
        );
    }
    // A controller with several configurations: say how each differs from its first.
    for (i, g) in groups.iter().enumerate() {
        let controller = g.runs[0].config.controller;
        let Some(first) = groups[..i]
            .iter()
            .find(|f| f.runs[0].config.controller == controller)
        else {
            continue;
        };
        let (mut a, mut b) = (first.runs[0].config.clone(), g.runs[0].config.clone());
        (a.seed, b.seed) = (0, 0);
        let diff = crate::run::config_diff(&a, &b)
            .replace("  stored: ", &format!("  {}: ", first.label))
            .replace("  given:  ", &format!("  {}: ", g.label));
        let _ = writeln!(
            md,
            "\n{} differs from {}:\n\n```\n{diff}\n```",
            g.label, first.label
        );
    }
    if !unfinished.is_empty() {
        md.push_str("\n**Unfinished runs:**\n\n");
        for u in &unfinished {
            let _ = writeln!(md, "* {u}");
        }
    }
    md.push_str("\n## Tests\n\n");
    if rows.is_empty() {
        md.push_str("One group only: no test applies.\n");
    } else {
        md.push_str(
            "| measure | groups | n | U | p | α | significant |\n|---|---|---|---|---|---|---|\n",
        );
        for t in &rows {
            let cells = match t.result {
                Some((u, p, _)) => format!(
                    "{u} | {p:.3e} | {:.5} | {}",
                    t.alpha,
                    if p < t.alpha { "yes" } else { "no" }
                ),
                None => format!("– | – | {:.5} | {}", t.alpha, t.note),
            };
            let _ = writeln!(
                md,
                "| {} | {} – {} | {}, {} | {cells} |",
                t.measure, t.a, t.b, t.n.0, t.n.1
            );
        }
    }
    for (name, text) in [
        ("stats.md", &md),
        ("stats.csv", &stats_csv),
        ("runs.csv", &runs_csv),
    ] {
        let path = args.out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!(
        "{} runs in {} groups, {} tests; {}",
        groups.iter().map(|g| g.runs.len()).sum::<usize>(),
        groups.len(),
        rows.len(),
        args.out.join("stats.md").display()
    );
    Ok(ExitCode::SUCCESS)
}
