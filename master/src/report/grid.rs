//! Rate grids (`docs/reference.md` §5, Fig. 5): groups of one controller whose configurations differ only
//! in the body and control rates, as `modbots sweep` makes them. A grid is summarised by the
//! mean final best-so-far fitness of every (body, control) pair, the rows and columns collapsed
//! (pooled over the runs of each body rate and of each control rate), and the best pair; it is
//! drawn as a heat map. Its groups are not put through the controller comparison, which would
//! otherwise test every pair of cells.

use super::Group;
use super::figures::{Draw, FAMILY, render};
use modbots_common::ControllerKind;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::fmt::Write as _;
use std::path::Path;

/// One grid.
pub(crate) struct Grid {
    pub(crate) controller: ControllerKind,
    /// The file name stem of its heat map.
    pub(crate) name: String,
    /// Distinct body rates and control rates, ascending.
    pub(crate) body: Vec<f64>,
    pub(crate) control: Vec<f64>,
    /// Per (body index, control index): the final fitnesses of the pair's runs.
    pub(crate) cells: Vec<Vec<Vec<f64>>>,
    /// The grid's groups, one per pair, labelled with their rates.
    pub(crate) groups: Vec<Group>,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

impl Grid {
    /// Mean fitness of each row (body rate), pooled over the row's runs.
    pub(crate) fn row_means(&self) -> Vec<Option<f64>> {
        self.cells.iter().map(|row| mean(&row.concat())).collect()
    }

    /// Mean fitness of each column (control rate), pooled over the column's runs.
    pub(crate) fn column_means(&self) -> Vec<Option<f64>> {
        (0..self.control.len())
            .map(|j| {
                mean(
                    &self
                        .cells
                        .iter()
                        .flat_map(|row| row[j].clone())
                        .collect::<Vec<_>>(),
                )
            })
            .collect()
    }

    /// The pair with the highest mean fitness: (body, control, mean, runs). The first in
    /// row-major order wins a tie.
    pub(crate) fn best(&self) -> Option<(f64, f64, f64, usize)> {
        let mut best: Option<(f64, f64, f64, usize)> = None;
        for (i, row) in self.cells.iter().enumerate() {
            for (j, cell) in row.iter().enumerate() {
                if let Some(m) = mean(cell)
                    && best.is_none_or(|b| m > b.2)
                {
                    best = Some((self.body[i], self.control[j], m, cell.len()));
                }
            }
        }
        best
    }
}

fn sorted_distinct(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// Splits groups into rate grids and the groups left for the controller comparison.
pub(crate) fn split(groups: Vec<Group>) -> (Vec<Grid>, Vec<Group>) {
    // Key: the configuration without seed and the two rates.
    let key = |g: &Group| {
        let mut c = g.runs[0].config.clone();
        c.seed = 0;
        c.rates.body = 0.0;
        c.rates.control = 0.0;
        c.to_toml()
    };
    let mut families: Vec<(String, Vec<Group>)> = Vec::new();
    for g in groups {
        let k = key(&g);
        match families.iter_mut().find(|f| f.0 == k) {
            Some(f) => f.1.push(g),
            None => families.push((k, vec![g])),
        }
    }
    let mut grids: Vec<Grid> = Vec::new();
    let mut rest = Vec::new();
    for (_, members) in families {
        if members.len() < 2 {
            rest.extend(members);
            continue;
        }
        let controller = members[0].runs[0].config.controller;
        let body = sorted_distinct(
            members
                .iter()
                .map(|g| g.runs[0].config.rates.body)
                .collect(),
        );
        let control = sorted_distinct(
            members
                .iter()
                .map(|g| g.runs[0].config.rates.control)
                .collect(),
        );
        let mut cells = vec![vec![Vec::new(); control.len()]; body.len()];
        let mut groups = members;
        for g in &mut groups {
            let r = g.runs[0].config.rates;
            g.label = format!("{controller} (body {}, control {})", r.body, r.control);
            let i = body.iter().position(|&b| b == r.body).expect("listed");
            let j = control
                .iter()
                .position(|&c| c == r.control)
                .expect("listed");
            cells[i][j] = super::tables::finals(g).fitness_final;
        }
        let same = grids.iter().filter(|g| g.controller == controller).count();
        let name = match same {
            0 => format!("grid_{controller}"),
            n => format!("grid_{controller}_{}", n + 1),
        };
        grids.push(Grid {
            controller,
            name,
            body,
            control,
            cells,
            groups,
        });
    }
    (grids, rest)
}

/// A grid as a markdown table: mean final fitness (runs) per pair, the collapsed row and
/// column, and the best pair.
pub(crate) fn markdown(grid: &Grid) -> String {
    let cell = |v: Option<f64>, n: usize| v.map_or("–".to_string(), |m| format!("{m:.2} ({n})"));
    let mut md = format!(
        "\n### {} ({})\n\nMean final best-so-far fitness (runs) per pair; rows are body rates, columns control rates, and the last row and column pool the runs of each column and row.\n\n| body \\ control |",
        grid.controller, grid.name
    );
    for c in &grid.control {
        let _ = write!(md, " {c} |");
    }
    md.push_str(" all |\n|---|");
    md.push_str(&"---|".repeat(grid.control.len() + 1));
    md.push('\n');
    let rows = grid.row_means();
    for (i, b) in grid.body.iter().enumerate() {
        let _ = write!(md, "| {b} |");
        for c in &grid.cells[i] {
            let _ = write!(md, " {} |", cell(mean(c), c.len()));
        }
        let n = grid.cells[i].iter().map(Vec::len).sum();
        let _ = writeln!(md, " {} |", cell(rows[i], n));
    }
    md.push_str("| all |");
    for (j, m) in grid.column_means().iter().enumerate() {
        let n = grid.cells.iter().map(|row| row[j].len()).sum();
        let _ = write!(md, " {} |", cell(*m, n));
    }
    md.push_str(" |\n");
    match grid.best() {
        Some((b, c, m, n)) => {
            let _ = writeln!(
                md,
                "\nBest pair: body {b}, control {c} (mean {m:.3} over {n} runs)."
            );
        }
        None => md.push_str("\nNo pair has a finished run.\n"),
    }
    md
}

/// Viridis, by linear interpolation between nine of its colours.
fn viridis(t: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f64;
    let mix = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * f).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

struct Heatmap<'a>(&'a Grid);

impl Draw for Heatmap<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        let g = self.0;
        let (nb, nc) = (g.body.len(), g.control.len());
        // Cells at integer positions; the collapsed column and row one step beyond a gap.
        let cols = nc as f64 + 1.0;
        let rows = nb as f64 + 1.0;
        let mut values: Vec<(f64, f64, Option<f64>)> = Vec::new();
        for i in 0..nb {
            for j in 0..nc {
                values.push((j as f64, i as f64, mean(&g.cells[i][j])));
            }
        }
        for (i, m) in g.row_means().into_iter().enumerate() {
            values.push((cols - 1.0 + 0.2, i as f64, m));
        }
        for (j, m) in g.column_means().into_iter().enumerate() {
            values.push((j as f64, rows - 1.0 + 0.2, m));
        }
        let (lo, hi) = values
            .iter()
            .filter_map(|v| v.2)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                (l.min(v), h.max(v))
            });
        let caption = match g.best() {
            Some((b, c, m, _)) => format!(
                "{}: mean final fitness per rate pair (best: body {b}, control {c}, {m:.2})",
                g.controller
            ),
            None => format!("{}: mean final fitness per rate pair", g.controller),
        };
        let body_label = |y: &f64| axis_label(*y, &g.body, rows - 1.0 + 0.2);
        let control_label = |x: &f64| axis_label(*x, &g.control, cols - 1.0 + 0.2);
        let mut chart = ChartBuilder::on(root)
            .caption(caption, (FAMILY, 20).into_font())
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5..cols - 0.3, -0.5..rows - 0.3)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .set_all_tick_mark_size(0)
            .x_labels(10 * (nc + 2))
            .y_labels(10 * (nb + 2))
            .x_label_formatter(&control_label)
            .y_label_formatter(&body_label)
            .x_desc("control rate")
            .y_desc("body rate")
            .label_style((FAMILY, 14).into_font())
            .axis_desc_style((FAMILY, 15).into_font())
            .draw()?;
        for (x, y, v) in values {
            let Some(v) = v else { continue };
            let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
            let fill = viridis(t);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x - 0.48, y - 0.48), (x + 0.48, y + 0.48)],
                fill.filled(),
            )))?;
            let ink = if t > 0.6 { BLACK } else { WHITE };
            let style = TextStyle::from((FAMILY, 14).into_font())
                .color(&ink)
                .pos(Pos::new(HPos::Center, VPos::Center));
            chart.draw_series(std::iter::once(Text::new(format!("{v:.1}"), (x, y), style)))?;
        }
        Ok(())
    }
}

/// The rate at integer position `v`, "all" at the collapsed position, blank elsewhere.
fn axis_label(v: f64, rates: &[f64], collapsed: f64) -> String {
    if (v - collapsed).abs() < 1e-6 {
        return "all".into();
    }
    let i = v.round();
    if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < rates.len() {
        rates[i as usize].to_string()
    } else {
        String::new()
    }
}

/// Draws every grid's heat map; returns the file names.
pub(crate) fn write(out: &Path, grids: &[Grid]) -> anyhow::Result<Vec<String>> {
    let mut files = Vec::new();
    for g in grids {
        let size = (
            (140 + 90 * (g.control.len() + 1)).max(760) as u32,
            (140 + 60 * (g.body.len() + 1)).max(400) as u32,
        );
        files.extend(render(out, &g.name, size, &Heatmap(g))?);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_runs_from_purple_to_yellow() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(0.5), RGBColor(33, 144, 141));
    }

    #[test]
    fn axis_labels_name_rates_and_the_collapsed_line_only() {
        let rates = [0.01, 0.08];
        assert_eq!(axis_label(1.0, &rates, 2.2), "0.08");
        assert_eq!(axis_label(2.2, &rates, 2.2), "all");
        assert_eq!(axis_label(0.5, &rates, 2.2), "");
        assert_eq!(axis_label(2.0, &rates, 2.2), "");
    }
}
