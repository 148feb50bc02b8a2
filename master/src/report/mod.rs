//! `modbots report`: the paper's analysis (`docs/reference.md` §7) over stored runs.
//!
//! Runs are grouped by their configuration without the seed; a group is named by its
//! controller, with a variant number when two groups share one. The tests are the paper's:
//! two-sided Mann–Whitney U for every pair of groups on the best-so-far fitness F(50) and
//! F(final) (one family, Bonferroni α = 0.05/12) and on the expressed module count of each run's
//! best individual (α = 0.05/6). A test a group cannot take (no run reaches generation 50, say)
//! is reported as not applicable. The figures are the paper's Fig. 6–10, as PNG and SVG, and
//! `index.html` shows everything on one self-contained page.

mod changes;
mod data;
mod figures;
mod grid;
mod html;
pub mod stats;
mod tables;

pub(crate) use data::{RunData, read_run};

use modbots_common::ControllerKind;
use stats::{MannWhitney, mann_whitney};
use std::fmt::Write as _;
use std::path::Path;

/// A group of runs sharing a configuration but the seed.
pub(crate) struct Group {
    /// The controller's name, with a variant number when two groups share a controller.
    pub(crate) label: String,
    key: String,
    pub(crate) runs: Vec<RunData>,
}

fn controller_rank(c: ControllerKind) -> usize {
    ControllerKind::ALL
        .iter()
        .position(|&k| k == c)
        .unwrap_or(usize::MAX)
}

/// Groups runs by their configuration without the seed, in the paper's controller order.
pub(crate) fn group(runs: Vec<RunData>) -> Vec<Group> {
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

/// One test: a row of `stats.csv`.
pub(crate) struct TestRow {
    pub(crate) family: &'static str,
    pub(crate) measure: String,
    pub(crate) a: String,
    pub(crate) b: String,
    /// The two groups' sample sizes.
    pub(crate) sizes: [usize; 2],
    /// U, p and how p was computed; None when the test cannot apply.
    pub(crate) result: Option<MannWhitney>,
    pub(crate) alpha: f64,
    pub(crate) note: String,
}

/// The Bonferroni α of the paper's two families.
const FITNESS_ALPHA: f64 = 0.05 / 12.0;
const MODULES_ALPHA: f64 = 0.05 / 6.0;

/// The paper's 18 tests (fewer with fewer groups), in the order `stats.csv` lists them.
pub(crate) fn tests(groups: &[Group]) -> Vec<TestRow> {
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
                let result = mann_whitney(&x, &y);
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
                    sizes: [x.len(), y.len()],
                    result,
                    alpha: *alpha,
                    note,
                });
            }
        }
    }
    rows
}

/// What a report was asked to cover.
pub(crate) struct Request {
    /// Runs to analyse (finished, or unfinished ones the user included).
    pub(crate) runs: Vec<RunData>,
    /// One line per unfinished run: included, or left out and why.
    pub(crate) unfinished: Vec<String>,
    /// Width of the Fig. 10 intervals, in generations.
    pub(crate) interval: u64,
}

/// Everything a report says, for the writers of its tables and page.
pub(crate) struct Contents<'a> {
    /// The groups compared with each other.
    pub(crate) groups: &'a [Group],
    /// Rate grids, summarised apart.
    pub(crate) grids: &'a [grid::Grid],
    pub(crate) rows: &'a [TestRow],
    /// One line per unfinished run: included, or left out and why.
    pub(crate) unfinished: &'a [String],
    pub(crate) changes: &'a changes::ChangeSummary,
}

/// Writes every file of the report into `out` and returns a one-line summary.
pub(crate) fn write(request: Request, out: &Path) -> anyhow::Result<String> {
    let Request {
        runs,
        unfinished,
        interval,
    } = request;
    std::fs::create_dir_all(out)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", out.display()))?;
    let (grids, groups) = grid::split(group(runs));
    let rows = tests(&groups);
    let changes = changes::ChangeSummary::of(&groups, interval);
    let contents = Contents {
        groups: &groups,
        grids: &grids,
        rows: &rows,
        unfinished: &unfinished,
        changes: &changes,
    };
    let mut files = tables::write(out, &contents)?;
    if !groups.is_empty() {
        files.extend(figures::write(out, &groups, &changes)?);
    }
    files.extend(grid::write(out, &grids)?);
    html::write(out, &contents, &files)?;
    let mut summary = format!(
        "{} runs: {} groups compared in {} tests, {} rate grids",
        groups.iter().map(|g| g.runs.len()).sum::<usize>()
            + grids
                .iter()
                .flat_map(|g| &g.groups)
                .map(|g| g.runs.len())
                .sum::<usize>(),
        groups.len(),
        rows.len(),
        grids.len()
    );
    for g in &grids {
        if let Some((b, c, m, n)) = g.best() {
            let _ = write!(
                summary,
                "; {} grid best pair: body {b}, control {c} (mean {m:.3}, {n} runs)",
                g.controller
            );
        }
    }
    let _ = write!(summary, "; {}", out.join("index.html").display());
    Ok(summary)
}
