//! The paper's figures from stored runs, each written as SVG (for papers) and PNG (for slides
//! and quick looks), drawn with plotters:
//!
//! * `fitness` (Fig. 6): mean over runs of the best-so-far fitness per generation, ± SEM.
//! * `final_fitness` (Fig. 7): a raincloud of the final best-so-far fitness: half violin (Gaussian
//!   kernel, bandwidth 0.2 × sd, cut at the data), box plot with the mean marked and no outliers,
//!   and the runs as jittered points.
//! * `modules` (Fig. 8): expressed modules of each run's best-so-far individual, one faint line
//!   per run and the mean in bold, one panel per group.
//! * `modules_fitness` (Fig. 9): expressed modules against fitness of each run's final best.
//! * `morphology_changes` (Fig. 10): beneficial morphology changes per interval (median with the
//!   25th–75th percentile band) and the share of runs with at least one change.
//!
//! Text is set in DejaVu Sans, compiled in, so a figure looks the same on every machine and
//! needs no system fonts.

use super::Group;
use super::changes::ChangeSummary;
use super::stats::{kde, mean_sem, pearson};
use super::tables::finals;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// The typeface every figure uses (Bitstream Vera licence, `master/assets/DejaVuSans-LICENSE`).
const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
pub(super) const FAMILY: &str = "sans-serif";

/// Tableau's ten colours, the default of matplotlib and seaborn, so the figures read like the
/// paper's.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the compiled-in DejaVu Sans is a valid font"));
    });
}

/// A figure drawn the same way on any backend.
pub(super) trait Draw {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static;
}

/// Draws `figure` into `<name>.svg` and `<name>.png`; returns the two file names.
pub(super) fn render(
    out: &Path,
    name: &str,
    size: (u32, u32),
    figure: &impl Draw,
) -> anyhow::Result<[String; 2]> {
    register_font();
    let svg = format!("{name}.svg");
    let png = format!("{name}.png");
    {
        let path = out.join(&svg);
        let root = SVGBackend::new(&path, size).into_drawing_area();
        root.fill(&WHITE)?;
        figure.draw(&root)?;
        root.present()?;
    }
    {
        let path = out.join(&png);
        let root = BitMapBackend::new(&path, size).into_drawing_area();
        root.fill(&WHITE)?;
        figure.draw(&root)?;
        root.present()?;
    }
    Ok([svg, png])
}

/// Writes every figure; returns the file names, SVG before PNG.
pub(crate) fn write(
    out: &Path,
    groups: &[Group],
    changes: &ChangeSummary,
) -> anyhow::Result<Vec<String>> {
    let panels = (
        groups.len().div_ceil(2).max(1) as u32,
        groups.len().clamp(1, 2) as u32,
    );
    let mut files = Vec::new();
    files.extend(render(out, "fitness", (960, 600), &Progression(groups))?);
    files.extend(render(
        out,
        "final_fitness",
        (960, 600),
        &Raincloud(groups),
    )?);
    files.extend(render(
        out,
        "modules",
        (480 * panels.1, 320 * panels.0 + 40),
        &Modules(groups),
    )?);
    files.extend(render(
        out,
        "modules_fitness",
        (480 * panels.1, 320 * panels.0 + 40),
        &ModulesFitness(groups),
    )?);
    files.extend(render(
        out,
        "morphology_changes",
        (1200, 480),
        &Changes(groups, changes),
    )?);
    Ok(files)
}

/// A range that plotters can draw: widened when empty or a single value, padded by 5 %.
fn span(values: impl IntoIterator<Item = f64>) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi {
        return 0.0..1.0;
    }
    if hi - lo < 1e-9 {
        return lo - 1.0..hi + 1.0;
    }
    let pad = 0.05 * (hi - lo);
    lo - pad..hi + pad
}

fn title_style() -> TextStyle<'static> {
    (FAMILY, 22).into_font().into()
}

fn label_style() -> TextStyle<'static> {
    (FAMILY, 15).into_font().into()
}

/// Axis numbers without spurious decimals: "10", "2.5", "0.25".
fn tick(v: &f64) -> String {
    let mut s = format!("{v:.3}");
    while s.ends_with('0') {
        s.pop();
    }
    if s.ends_with('.') {
        s.pop();
    }
    if s == "-0" { "0".to_string() } else { s }
}

/// Per generation g, the values of `series` of every run that reaches g.
fn by_generation(g: &Group, series: impl Fn(&super::RunData) -> Vec<Option<f64>>) -> Vec<Vec<f64>> {
    let mut out: Vec<Vec<f64>> = Vec::new();
    for r in &g.runs {
        for (i, v) in series(r).into_iter().enumerate() {
            if out.len() <= i {
                out.resize(i + 1, Vec::new());
            }
            if let Some(v) = v {
                out[i].push(v);
            }
        }
    }
    out
}

/// Fig. 6.
struct Progression<'a>(&'a [Group]);

impl Draw for Progression<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        let curves: Vec<Vec<(f64, f64, f64)>> = self
            .0
            .iter()
            .map(|g| {
                by_generation(g, |r| r.best_so_far.clone())
                    .iter()
                    .enumerate()
                    .filter_map(|(i, v)| mean_sem(v).map(|(m, s)| (i as f64, m, s)))
                    .collect()
            })
            .collect();
        let xs = span(curves.iter().flatten().map(|c| c.0));
        let ys = span(curves.iter().flatten().flat_map(|c| [c.1 - c.2, c.1 + c.2]));
        let mut chart = ChartBuilder::on(root)
            .caption("Best-so-far fitness (mean ± SEM over runs)", title_style())
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(xs.start.max(0.0)..xs.end, ys)?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .x_desc("generation")
            .y_desc("fitness (m)")
            .label_style(label_style())
            .axis_desc_style(label_style())
            .draw()?;
        for (i, (g, c)) in self.0.iter().zip(&curves).enumerate() {
            let col = colour(i);
            let band: Vec<(f64, f64)> = c
                .iter()
                .map(|p| (p.0, p.1 + p.2))
                .chain(c.iter().rev().map(|p| (p.0, p.1 - p.2)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, col.mix(0.2).filled())))?;
            chart
                .draw_series(LineSeries::new(
                    c.iter().map(|p| (p.0, p.1)),
                    col.stroke_width(2),
                ))?
                .label(format!("{} (n = {})", g.label, g.runs.len()))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(3))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(label_style())
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }
}

/// A deterministic jitter in [-1, 1] for point `i`: the same figure every time.
fn jitter(i: usize) -> f64 {
    let mut x = (i as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 31;
    (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// Labels categorical positions 0, 1, … with the groups' names and leaves the rest blank.
fn category_label(groups: &[Group], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < groups.len() {
        groups[i as usize].label.clone()
    } else {
        String::new()
    }
}

/// Fig. 7.
struct Raincloud<'a>(&'a [Group]);

impl Draw for Raincloud<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        let values: Vec<Vec<f64>> = self.0.iter().map(|g| finals(g).fitness_final).collect();
        let n = self.0.len().max(1) as f64;
        let mut chart = ChartBuilder::on(root)
            .caption("Final best-so-far fitness", title_style())
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.6..n - 0.4, span(values.iter().flatten().copied()))?;
        let label = |x: &f64| category_label(self.0, *x);
        chart
            .configure_mesh()
            .y_label_formatter(&tick)
            .disable_x_mesh()
            .set_tick_mark_size(LabelAreaPosition::Bottom, 0)
            .x_labels(4 * self.0.len() + 2)
            .x_label_formatter(&label)
            .y_desc("fitness (m)")
            .label_style(label_style())
            .axis_desc_style(label_style())
            .draw()?;
        for (i, v) in values.iter().enumerate() {
            if v.is_empty() {
                continue;
            }
            let x = i as f64;
            let col = colour(i);
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            // Half violin to the left, cut at the data's range.
            if let Some(density) = kde(v, 0.2) {
                let ys: Vec<f64> = (0..=120)
                    .map(|k| lo + (hi - lo) * k as f64 / 120.0)
                    .collect();
                let d: Vec<f64> = ys.iter().map(|&y| density(y)).collect();
                let top = d.iter().copied().fold(0.0, f64::max);
                let outline: Vec<(f64, f64)> = ys
                    .iter()
                    .zip(&d)
                    .map(|(&y, &d)| (x - 0.06 - 0.4 * d / top, y))
                    .chain([(x - 0.06, hi), (x - 0.06, lo)])
                    .collect();
                chart.draw_series(std::iter::once(Polygon::new(
                    outline,
                    col.mix(0.45).filled(),
                )))?;
            }
            // Box: quartiles, median, whiskers to the furthest runs within 1.5 IQR, mean marked.
            let q = [25.0, 50.0, 75.0].map(|p| super::stats::percentile(v, p));
            let iqr = q[2] - q[0];
            let low = v
                .iter()
                .copied()
                .filter(|&y| y >= q[0] - 1.5 * iqr)
                .fold(f64::INFINITY, f64::min);
            let high = v
                .iter()
                .copied()
                .filter(|&y| y <= q[2] + 1.5 * iqr)
                .fold(f64::NEG_INFINITY, f64::max);
            let (b0, b1, bc) = (x + 0.0, x + 0.12, x + 0.06);
            chart.draw_series([
                PathElement::new(vec![(bc, low), (bc, q[0])], BLACK.stroke_width(1)),
                PathElement::new(vec![(bc, q[2]), (bc, high)], BLACK.stroke_width(1)),
                PathElement::new(
                    vec![(b0 + 0.03, low), (b1 - 0.03, low)],
                    BLACK.stroke_width(1),
                ),
                PathElement::new(
                    vec![(b0 + 0.03, high), (b1 - 0.03, high)],
                    BLACK.stroke_width(1),
                ),
            ])?;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(b0, q[0]), (b1, q[2])],
                col.mix(0.8).filled(),
            )))?;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(b0, q[0]), (b1, q[2])],
                BLACK.stroke_width(1),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(b0, q[1]), (b1, q[1])],
                BLACK.stroke_width(2),
            )))?;
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            chart.draw_series(std::iter::once(TriangleMarker::new(
                (bc, mean),
                6,
                WHITE.filled(),
            )))?;
            chart.draw_series(std::iter::once(TriangleMarker::new(
                (bc, mean),
                6,
                BLACK.stroke_width(1),
            )))?;
            // The runs themselves, jittered sideways.
            chart.draw_series(v.iter().enumerate().map(|(k, &y)| {
                Circle::new((x + 0.28 + 0.08 * jitter(k * 7919 + i), y), 3, col.filled())
            }))?;
        }
        Ok(())
    }
}

/// Panels in a grid of two columns, one per group, with a title above.
fn panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    count: usize,
) -> anyhow::Result<Vec<DrawingArea<DB, Shift>>>
where
    DB::ErrorType: 'static,
{
    let area = root.titled(title, title_style())?;
    let cols = count.clamp(1, 2);
    Ok(area.split_evenly((count.div_ceil(2).max(1), cols)))
}

/// Fig. 8.
struct Modules<'a>(&'a [Group]);

impl Draw for Modules<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        let series = |r: &super::RunData| -> Vec<Option<f64>> {
            r.best_so_far_expressed
                .iter()
                .map(|m| m.map(|m| m as f64))
                .collect()
        };
        let all = self
            .0
            .iter()
            .flat_map(|g| g.runs.iter().flat_map(series))
            .flatten();
        let ys = span(all.chain([0.0]));
        let last = self
            .0
            .iter()
            .flat_map(|g| g.runs.iter().map(|r| r.last))
            .max()
            .unwrap_or(0);
        let areas = panels(
            root,
            "Expressed modules of the best-so-far individual",
            self.0.len(),
        )?;
        for (i, (g, area)) in self.0.iter().zip(&areas).enumerate() {
            let col = colour(i);
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{} (n = {})", g.label, g.runs.len()), label_style())
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..(last.max(1)) as f64, 0.0..ys.end)?;
            chart
                .configure_mesh()
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .x_desc("generation")
                .y_desc("expressed modules")
                .label_style(label_style())
                .axis_desc_style(label_style())
                .draw()?;
            for r in &g.runs {
                let points: Vec<(f64, f64)> = series(r)
                    .into_iter()
                    .enumerate()
                    .filter_map(|(k, v)| v.map(|v| (k as f64, v)))
                    .collect();
                chart.draw_series(LineSeries::new(points, col.mix(0.3).stroke_width(1)))?;
            }
            let mean: Vec<(f64, f64)> = by_generation(g, series)
                .iter()
                .enumerate()
                .filter_map(|(k, v)| mean_sem(v).map(|(m, _)| (k as f64, m)))
                .collect();
            chart.draw_series(LineSeries::new(mean, BLACK.stroke_width(3)))?;
        }
        Ok(())
    }
}

/// Fig. 9.
struct ModulesFitness<'a>(&'a [Group]);

impl Draw for ModulesFitness<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        let points: Vec<Vec<(f64, f64)>> = self
            .0
            .iter()
            .map(|g| {
                g.runs
                    .iter()
                    .filter_map(|r| {
                        Some((
                            r.best_expressed? as f64,
                            r.best_so_far.last().copied().flatten()?,
                        ))
                    })
                    .collect()
            })
            .collect();
        let xs = span(points.iter().flatten().map(|p| p.0).chain([0.0]));
        let ys = span(points.iter().flatten().map(|p| p.1));
        let areas = panels(
            root,
            "Expressed modules against fitness of each run's final best",
            self.0.len(),
        )?;
        for (i, ((g, p), area)) in self.0.iter().zip(&points).zip(&areas).enumerate() {
            let caption = match pearson(p) {
                Some(r) => format!("{} (n = {}, Pearson r = {r:.2})", g.label, p.len()),
                None => format!("{} (n = {})", g.label, p.len()),
            };
            let mut chart = ChartBuilder::on(area)
                .caption(caption, label_style())
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(50)
                .build_cartesian_2d(0.0..xs.end, ys.clone())?;
            chart
                .configure_mesh()
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .x_desc("expressed modules")
                .y_desc("fitness (m)")
                .label_style(label_style())
                .axis_desc_style(label_style())
                .draw()?;
            let col = colour(i);
            chart.draw_series(p.iter().map(|&q| Circle::new(q, 4, col.mix(0.8).filled())))?;
        }
        Ok(())
    }
}

/// Fig. 10.
struct Changes<'a>(&'a [Group], &'a ChangeSummary);

impl Draw for Changes<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        let area = root.titled(
            &format!(
                "Beneficial morphology changes per {} generations",
                self.1.interval
            ),
            title_style(),
        )?;
        let (left, right) = area.split_horizontally(area.dim_in_pixel().0 / 2);
        let intervals = self.1.groups.iter().flatten();
        let xs = span(
            intervals
                .clone()
                .flat_map(|i| [i.from as f64 - 1.0, i.to as f64]),
        );
        let top = intervals
            .clone()
            .map(|i| i.quartiles[2])
            .fold(1.0, f64::max);
        let mid = |i: &super::changes::IntervalStats| (i.from as f64 - 1.0 + i.to as f64) / 2.0;

        let mut chart = ChartBuilder::on(&left)
            .caption(
                "changes per run: median and 25th–75th percentiles",
                label_style(),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(xs.start.max(0.0)..xs.end, 0.0..top * 1.1)?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .x_desc("generation (interval midpoint)")
            .y_desc("changes")
            .label_style(label_style())
            .axis_desc_style(label_style())
            .draw()?;
        for (k, (g, stats)) in self.0.iter().zip(&self.1.groups).enumerate() {
            let col = colour(k);
            if stats.len() > 1 {
                let band: Vec<(f64, f64)> = stats
                    .iter()
                    .map(|i| (mid(i), i.quartiles[2]))
                    .chain(stats.iter().rev().map(|i| (mid(i), i.quartiles[0])))
                    .collect();
                chart.draw_series(std::iter::once(Polygon::new(band, col.mix(0.2).filled())))?;
            }
            // With one interval a band has no width: draw the percentiles as an error bar.
            chart.draw_series(stats.iter().map(|i| {
                PathElement::new(
                    vec![(mid(i), i.quartiles[0]), (mid(i), i.quartiles[2])],
                    col.stroke_width(2),
                )
            }))?;
            chart
                .draw_series(LineSeries::new(
                    stats.iter().map(|i| (mid(i), i.quartiles[1])),
                    col.stroke_width(2),
                ))?
                .label(g.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(3))
                });
            chart.draw_series(
                stats
                    .iter()
                    .map(|i| Circle::new((mid(i), i.quartiles[1]), 4, col.filled())),
            )?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(label_style())
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;

        let mut chart = ChartBuilder::on(&right)
            .caption("share of runs with at least one change", label_style())
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(xs.start.max(0.0)..xs.end, 0.0..105.0)?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .x_desc("generation (interval midpoint)")
            .y_desc("runs (%)")
            .label_style(label_style())
            .axis_desc_style(label_style())
            .draw()?;
        for (k, stats) in self.1.groups.iter().enumerate() {
            let col = colour(k);
            chart.draw_series(LineSeries::new(
                stats.iter().map(|i| (mid(i), 100.0 * i.share_changing)),
                col.stroke_width(2),
            ))?;
            chart.draw_series(
                stats
                    .iter()
                    .map(|i| Circle::new((mid(i), 100.0 * i.share_changing), 4, col.filled())),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitter_is_deterministic_and_bounded() {
        let a: Vec<f64> = (0..1000).map(jitter).collect();
        assert!(a.iter().all(|j| (-1.0..1.0).contains(j)));
        assert_eq!(a, (0..1000).map(jitter).collect::<Vec<_>>());
        assert!(a.iter().sum::<f64>().abs() < 100.0);
    }
}
