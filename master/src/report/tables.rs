//! The report's tables: `stats.md` (for reading), `stats.csv` (one row per test), `runs.csv`
//! (one row per run, the values the tests use) and `changes.csv` (Fig. 10's numbers).

use super::data::Work;
use super::stats::{mean_sem, percentile};
use super::{Contents, Group};
use crate::table::CsvFile;
use anyhow::Context;
use modbots_common::float_text::{full, full_opt};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// The sentence every statistics page opens with: what exactly was computed.
pub(crate) const METHOD: &str = "Two-sided Mann–Whitney U tests as `scipy.stats.mannwhitneyu(x, y)` computes them by default (checked against scipy 1.16.3): the exact distribution when a group has at most 8 values and nothing is tied, else the normal approximation with tie and continuity corrections. Bonferroni α as in the paper: 0.05/12 for the 12 fitness tests, 0.05/6 for the 6 module-count tests.";

/// A group's values that the tests and figures use, one per run that has it.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Finals {
    /// Best-so-far fitness at generation 50.
    pub(crate) fitness_50: Vec<f64>,
    /// Best-so-far fitness at each run's final generation.
    pub(crate) fitness_final: Vec<f64>,
    /// Expressed modules of each run's best individual.
    pub(crate) best_expressed: Vec<f64>,
}

/// A group's [`Finals`].
pub(crate) fn finals(g: &Group) -> Finals {
    let mut out = Finals::default();
    for r in &g.runs {
        if let Some(f) = r.best_so_far.get(50).copied().flatten() {
            out.fitness_50.push(f);
        }
        if let Some(f) = r.best_so_far.last().copied().flatten() {
            out.fitness_final.push(f);
        }
        if let Some(m) = r.best_expressed {
            out.best_expressed.push(m as f64);
        }
    }
    out
}

/// A row of `runs.csv`.
#[derive(Serialize, Default)]
struct RunCsv<'a> {
    group: &'a str,
    dir: String,
    seed: u64,
    last_generation: u64,
    finished: bool,
    #[serde(serialize_with = "full_opt")]
    fitness_50: Option<f64>,
    #[serde(serialize_with = "full_opt")]
    fitness_final: Option<f64>,
    best_expressed: Option<usize>,
    morphology_changes: usize,
    evaluations: u64,
    simulated: u64,
    cache_hits: u64,
    early_stops: u64,
    failures: u64,
}

/// A row of `stats.csv`: one test.
#[derive(Serialize, Default)]
struct TestCsv<'a> {
    family: &'a str,
    measure: &'a str,
    group_a: &'a str,
    group_b: &'a str,
    n_a: usize,
    n_b: usize,
    #[serde(serialize_with = "full_opt")]
    u: Option<f64>,
    #[serde(serialize_with = "full_opt")]
    p: Option<f64>,
    method: Option<&'static str>,
    #[serde(serialize_with = "full")]
    alpha: f64,
    significant: Option<bool>,
    note: &'a str,
}

/// A row of `changes.csv`: one interval of one group.
#[derive(Serialize, Default)]
struct ChangeCsv<'a> {
    group: &'a str,
    from: u64,
    to: u64,
    runs: usize,
    #[serde(serialize_with = "full")]
    p25: f64,
    #[serde(serialize_with = "full")]
    p50: f64,
    #[serde(serialize_with = "full")]
    p75: f64,
    #[serde(serialize_with = "full")]
    share_changing: f64,
}

/// Writes the tables; returns the names of the files written.
pub(crate) fn write(out: &Path, contents: &Contents) -> anyhow::Result<Vec<String>> {
    let Contents {
        groups,
        grids,
        rows,
        changes,
        unfinished: _,
    } = *contents;
    let mut runs = CsvFile::create(&out.join("runs.csv"))?;
    for g in groups.iter().chain(grids.iter().flat_map(|g| &g.groups)) {
        for r in &g.runs {
            runs.row(&RunCsv {
                group: &g.label,
                dir: r.dir.display().to_string(),
                seed: r.config.seed,
                last_generation: r.last,
                finished: r.finished,
                fitness_50: r.best_so_far.get(50).copied().flatten(),
                fitness_final: r.best_so_far.last().copied().flatten(),
                best_expressed: r.best_expressed,
                morphology_changes: r.changes.len(),
                evaluations: r.work.evaluations,
                simulated: r.work.simulated(),
                cache_hits: r.work.cache_hits,
                early_stops: r.work.early_stops,
                failures: r.work.failures,
            })?;
        }
    }
    runs.finish::<RunCsv>()?;

    let mut stats = CsvFile::create(&out.join("stats.csv"))?;
    for t in rows {
        stats.row(&TestCsv {
            family: t.family,
            measure: &t.measure,
            group_a: &t.a,
            group_b: &t.b,
            n_a: t.sizes[0],
            n_b: t.sizes[1],
            u: t.result.map(|r| r.u),
            p: t.result.map(|r| r.p),
            method: t.result.map(|r| r.method.name()),
            alpha: t.alpha,
            significant: t.result.map(|r| r.p < t.alpha),
            note: &t.note,
        })?;
    }
    stats.finish::<TestCsv>()?;

    let mut changes_csv = CsvFile::create(&out.join("changes.csv"))?;
    for (g, intervals) in groups.iter().zip(&changes.groups) {
        for i in intervals {
            changes_csv.row(&ChangeCsv {
                group: &g.label,
                from: i.from,
                to: i.to,
                runs: i.runs,
                p25: i.quartiles[0],
                p50: i.quartiles[1],
                p75: i.quartiles[2],
                share_changing: i.share_changing,
            })?;
        }
    }
    changes_csv.finish::<ChangeCsv>()?;

    let path = out.join("stats.md");
    std::fs::write(&path, markdown(contents))
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(["stats.md", "stats.csv", "runs.csv", "changes.csv"]
        .map(String::from)
        .to_vec())
}
fn markdown(contents: &Contents) -> String {
    let Contents {
        groups,
        grids,
        rows,
        unfinished,
        changes,
    } = *contents;
    let mut md = format!("# Statistics\n\n{METHOD}\n\n## Groups\n\n");
    md.push_str("| group | runs | final generations | F(50) mean ± SEM | F(final) mean ± SEM | F(final) median | expressed modules of the best, mean ± SEM |\n|---|---|---|---|---|---|---|\n");
    let cell =
        |v: &[f64]| mean_sem(v).map_or("–".to_string(), |(m, s)| format!("{m:.3} ± {s:.3}"));
    for g in groups {
        let mut lasts: Vec<u64> = g.runs.iter().map(|r| r.last).collect();
        lasts.sort_unstable();
        lasts.dedup();
        let lasts: Vec<String> = lasts.iter().map(u64::to_string).collect();
        let Finals {
            fitness_50,
            fitness_final,
            best_expressed,
        } = finals(g);
        let median = if fitness_final.is_empty() {
            "–".to_string()
        } else {
            format!("{:.3}", percentile(&fitness_final, 50.0))
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {median} | {} |",
            g.label,
            g.runs.len(),
            lasts.join(", "),
            cell(&fitness_50),
            cell(&fitness_final),
            cell(&best_expressed)
        );
    }
    md.push_str("\n## Work\n\nEvaluations of all runs of a group, and of them: simulated (the rest reused the fitness of an identical genome), cache hits, simulated episodes that stopped early, and failed evaluations.\n\n| group | evaluations | simulated | cache hits | early stops (of simulated) | failed |\n|---|---|---|---|---|---|\n");
    let share = |n: u64, of: u64| {
        if of == 0 {
            "–".to_string()
        } else {
            format!("{:.1} %", 100.0 * n as f64 / of as f64)
        }
    };
    for g in groups {
        let work = Work::total(&g.runs);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} ({}) | {} ({}) | {} |",
            g.label,
            work.evaluations,
            work.simulated(),
            work.cache_hits,
            share(work.cache_hits, work.evaluations),
            work.early_stops,
            share(work.early_stops, work.simulated()),
            work.failures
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
        for u in unfinished {
            let _ = writeln!(md, "* {u}");
        }
    }
    if !grids.is_empty() {
        md.push_str("\n## Rate grids\n");
        for g in grids {
            md.push_str(&super::grid::markdown(g));
        }
    }
    md.push_str("\n## Tests\n\n");
    if rows.is_empty() {
        md.push_str("Fewer than two groups to compare: no test applies.\n");
    } else {
        md.push_str(
            "| measure | groups | n | U | p | α | significant |\n|---|---|---|---|---|---|---|\n",
        );
        for t in rows {
            let cells = match t.result.map(|r| (r.u, r.p)) {
                Some((u, p)) => format!(
                    "{u} | {p:.3e} | {:.5} | {}",
                    t.alpha,
                    if p < t.alpha { "yes" } else { "no" }
                ),
                None => format!("– | – | {:.5} | {}", t.alpha, t.note),
            };
            let _ = writeln!(
                md,
                "| {} | {} – {} | {}, {} | {cells} |",
                t.measure, t.a, t.b, t.sizes[0], t.sizes[1]
            );
        }
    }
    let _ = write!(
        md,
        "\n## Beneficial morphology changes (Fig. 10)\n\nPer {}-generation interval: the 25th, 50th and 75th percentiles of each run's change count, and the share of runs with at least one change. A change is counted when a generation's best is at least as fit as the reference and its expressed morphology differs.\n\n| group | generations | runs | p25 | median | p75 | runs with ≥ 1 change |\n|---|---|---|---|---|---|---|\n",
        changes.interval
    );
    for (g, intervals) in groups.iter().zip(&changes.groups) {
        for i in intervals {
            let _ = writeln!(
                md,
                "| {} | {}–{} | {} | {} | {} | {} | {:.0} % |",
                g.label,
                i.from,
                i.to,
                i.runs,
                i.quartiles[0],
                i.quartiles[1],
                i.quartiles[2],
                100.0 * i.share_changing
            );
        }
    }
    md
}
