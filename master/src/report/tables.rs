//! The report's tables: `stats.md` (for reading), `stats.csv` (one row per test), `runs.csv`
//! (one row per run, the values the tests use) and `changes.csv` (Fig. 10's numbers).

use super::{Contents, Group};
use crate::cli::csv_field;
use anyhow::Context;
use std::fmt::Write as _;
use std::path::Path;

/// The sentence every statistics page opens with: what exactly was computed.
pub(crate) const METHOD: &str = "Two-sided Mann–Whitney U tests as `scipy.stats.mannwhitneyu(x, y)` computes them by default (checked against scipy 1.16.3): the exact distribution when a group has at most 8 values and nothing is tied, else the normal approximation with tie and continuity corrections. Bonferroni α as in the paper: 0.05/12 for the 12 fitness tests, 0.05/6 for the 6 module-count tests.";

/// Mean and standard error (population sd / √n, as the paper's Fig. 6) of `v`.
pub(crate) fn mean_sem(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    Some((mean, var.sqrt() / n.sqrt()))
}

/// Per group: (F(50) values, F(final) values, best individuals' expressed counts).
pub(crate) fn finals(g: &Group) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut out = (Vec::new(), Vec::new(), Vec::new());
    for r in &g.runs {
        if let Some(f) = r.best_so_far.get(50).copied().flatten() {
            out.0.push(f);
        }
        if let Some(f) = r.best_so_far.last().copied().flatten() {
            out.1.push(f);
        }
        if let Some(m) = r.best_expressed {
            out.2.push(m as f64);
        }
    }
    out
}

fn number(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:?}"))
}

/// Writes the tables; returns the names of the files written.
pub(crate) fn write(out: &Path, contents: &Contents) -> anyhow::Result<Vec<String>> {
    let Contents {
        groups,
        grids,
        rows,
        changes,
        ..
    } = *contents;
    let mut runs_csv = String::from(
        "group,dir,seed,last_generation,finished,fitness_50,fitness_final,best_expressed,morphology_changes\n",
    );
    for g in groups.iter().chain(grids.iter().flat_map(|g| &g.groups)) {
        for r in &g.runs {
            let _ = writeln!(
                runs_csv,
                "{},{},{},{},{},{},{},{},{}",
                csv_field(&g.label),
                csv_field(&r.dir.display().to_string()),
                r.config.seed,
                r.last,
                r.finished,
                number(r.best_so_far.get(50).copied().flatten()),
                number(r.best_so_far.last().copied().flatten()),
                r.best_expressed.map_or(String::new(), |m| m.to_string()),
                r.changes.len()
            );
        }
    }

    let mut stats_csv =
        String::from("family,measure,group_a,group_b,n_a,n_b,u,p,method,alpha,significant,note\n");
    for t in rows {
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

    let mut changes_csv = String::from("group,from,to,runs,p25,p50,p75,share_changing\n");
    for (g, intervals) in groups.iter().zip(&changes.groups) {
        for i in intervals {
            let _ = writeln!(
                changes_csv,
                "{},{},{},{},{:?},{:?},{:?},{:?}",
                csv_field(&g.label),
                i.from,
                i.to,
                i.runs,
                i.quartiles[0],
                i.quartiles[1],
                i.quartiles[2],
                i.share_changing
            );
        }
    }

    let files = [
        ("stats.md", markdown(contents)),
        ("stats.csv", stats_csv),
        ("runs.csv", runs_csv),
        ("changes.csv", changes_csv),
    ];
    for (name, text) in &files {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(files.iter().map(|(name, _)| name.to_string()).collect())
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
        let (f50, ffinal, modules) = finals(g);
        let median = if ffinal.is_empty() {
            "–".to_string()
        } else {
            format!("{:.3}", super::changes::percentile(&ffinal, 50.0))
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {median} | {} |",
            g.label,
            g.runs.len(),
            lasts.join(", "),
            cell(&f50),
            cell(&ffinal),
            cell(&modules)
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
