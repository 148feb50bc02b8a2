//! `index.html`: the whole report on one page that opens from disk with no network: the
//! figures inlined as SVG, the tables as HTML, and links to the CSV and PNG files beside it.

use super::Contents;
use super::grid::Grid;
use super::stats::mean_sem;
use super::tables::{Finals, METHOD, finals};
use anyhow::Context;
use std::fmt::Write as _;
use std::path::Path;

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The paper's figure each file stands for, in page order.
const FIGURES: [(&str, &str); 5] = [
    (
        "fitness",
        "Fig. 6: best-so-far fitness per generation, mean over runs ± SEM.",
    ),
    (
        "final_fitness",
        "Fig. 7: final best-so-far fitness: density, box plot (triangle: mean) and runs.",
    ),
    (
        "modules",
        "Fig. 8: expressed modules of each run's best-so-far individual (thin) and their mean (bold).",
    ),
    (
        "modules_fitness",
        "Fig. 9: expressed modules against fitness of each run's final best individual.",
    ),
    (
        "morphology_changes",
        "Fig. 10: beneficial morphology changes per interval and the share of runs with at least one.",
    ),
];

/// Writes `index.html` from the files already in `out`.
pub(crate) fn write(out: &Path, contents: &Contents, files: &[String]) -> anyhow::Result<()> {
    let Contents {
        groups,
        grids,
        rows,
        unfinished,
        changes,
    } = *contents;
    let mut h = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>modbots report</title>\n<style>body{font-family:'DejaVu Sans',sans-serif;max-width:1250px;margin:2em auto;padding:0 1em;color:#222}table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}td:first-child,th:first-child{text-align:left}figure{margin:2em 0}figure svg{max-width:100%;height:auto}.yes{font-weight:bold}.na{color:#888}</style></head><body>\n<h1>modbots report</h1>\n",
    );
    let _ = writeln!(h, "<p>{}</p>", escape(METHOD));

    h.push_str("<h2>Groups</h2>\n<table><tr><th>group</th><th>runs</th><th>F(50) mean ± SEM</th><th>F(final) mean ± SEM</th><th>expressed modules of the best, mean ± SEM</th></tr>\n");
    let cell =
        |v: &[f64]| mean_sem(v).map_or("–".to_string(), |(m, s)| format!("{m:.3} ± {s:.3}"));
    for g in groups {
        let Finals {
            fitness_50,
            fitness_final,
            best_expressed,
        } = finals(g);
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&g.label),
            g.runs.len(),
            cell(&fitness_50),
            cell(&fitness_final),
            cell(&best_expressed)
        );
    }
    h.push_str("</table>\n");
    if !unfinished.is_empty() {
        h.push_str("<p><strong>Unfinished runs:</strong></p><ul>\n");
        for u in unfinished {
            let _ = writeln!(h, "<li>{}</li>", escape(u));
        }
        h.push_str("</ul>\n");
    }

    let grid_captions: Vec<(String, String)> = grids
        .iter()
        .map(|g| {
            let best = g.best().map_or(String::new(), |(b, c, m, n)| {
                format!(" Best pair: body {b}, control {c} (mean {m:.3} over {n} runs).")
            });
            (
                g.name.clone(),
                format!(
                    "Fig. 5: {} rate grid, mean final best-so-far fitness per (body, control) pair; \"all\" pools a row's or a column's runs.{best}",
                    g.controller
                ),
            )
        })
        .collect();
    let figures = FIGURES
        .iter()
        .map(|(n, c)| (n.to_string(), c.to_string()))
        .chain(grid_captions);
    for (name, caption) in figures {
        let svg_name = format!("{name}.svg");
        if !files.contains(&svg_name) {
            continue;
        }
        let path = out.join(&svg_name);
        let svg = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let svg = svg.trim_start_matches(|c| c != '<');
        let svg = match svg.strip_prefix("<?xml") {
            Some(rest) => rest.split_once("?>").map_or(rest, |(_, body)| body),
            None => svg,
        };
        let _ = writeln!(
            h,
            "<figure>{svg}<figcaption>{} (<a href=\"{name}.png\">PNG</a>, <a href=\"{name}.svg\">SVG</a>)</figcaption></figure>",
            escape(&caption)
        );
    }

    for g in grids {
        grid_table(&mut h, g);
    }
    h.push_str("<h2>Tests</h2>\n");
    if rows.is_empty() {
        h.push_str("<p>Fewer than two groups to compare: no test applies.</p>\n");
    } else {
        h.push_str("<table><tr><th>measure</th><th>groups</th><th>n</th><th>U</th><th>p</th><th>α</th><th>significant</th></tr>\n");
        for t in rows {
            let cells = match t.result.map(|r| (r.u, r.p)) {
                Some((u, p)) => {
                    let yes = p < t.alpha;
                    format!(
                        "<td>{u}</td><td>{p:.3e}</td><td>{:.5}</td><td class=\"{}\">{}</td>",
                        t.alpha,
                        if yes { "yes" } else { "no" },
                        if yes { "yes" } else { "no" }
                    )
                }
                None => format!(
                    "<td class=\"na\">–</td><td class=\"na\">–</td><td>{:.5}</td><td class=\"na\">{}</td>",
                    t.alpha,
                    escape(&t.note)
                ),
            };
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>{} – {}</td><td>{}, {}</td>{cells}</tr>",
                escape(&t.measure),
                escape(&t.a),
                escape(&t.b),
                t.sizes[0],
                t.sizes[1]
            );
        }
        h.push_str("</table>\n");
    }

    let _ = writeln!(
        h,
        "<h2>Beneficial morphology changes</h2>\n<table><tr><th>group</th><th>generations</th><th>runs</th><th>p25</th><th>median</th><th>p75</th><th>runs with ≥ 1 change</th></tr>"
    );
    for (g, intervals) in groups.iter().zip(&changes.groups) {
        for i in intervals {
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>{}–{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.0} %</td></tr>",
                escape(&g.label),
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
    h.push_str("</table>\n<h2>Files</h2>\n<ul>\n");
    for f in files {
        let _ = writeln!(h, "<li><a href=\"{0}\">{0}</a></li>", escape(f));
    }
    h.push_str("</ul>\n</body></html>\n");
    let path = out.join("index.html");
    std::fs::write(&path, h).with_context(|| format!("cannot write {}", path.display()))
}

/// A rate grid's means as a table, the collapsed row and column last.
fn grid_table(h: &mut String, g: &Grid) {
    let cell = |v: Option<f64>| v.map_or("–".to_string(), |m| format!("{m:.2}"));
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let _ = write!(
        h,
        "<h2>{} rate grid</h2>\n<table><tr><th>body \\ control</th>",
        escape(&g.controller.to_string())
    );
    for c in &g.control {
        let _ = write!(h, "<th>{c}</th>");
    }
    h.push_str("<th>all</th></tr>\n");
    let rows = g.row_means();
    for (i, b) in g.body.iter().enumerate() {
        let _ = write!(h, "<tr><td>{b}</td>");
        for c in &g.cells[i] {
            let _ = write!(h, "<td>{}</td>", cell(mean(c)));
        }
        let _ = writeln!(h, "<td>{}</td></tr>", cell(rows[i]));
    }
    h.push_str("<tr><td>all</td>");
    for m in g.column_means() {
        let _ = write!(h, "<td>{}</td>", cell(m));
    }
    h.push_str("<td></td></tr></table>\n");
    if let Some((b, c, m, n)) = g.best() {
        let _ = writeln!(
            h,
            "<p>Best pair: body {b}, control {c} (mean {m:.3} over {n} runs).</p>"
        );
    }
}
