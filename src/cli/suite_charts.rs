//! The charts of `bge suite --report DIR`, drawn with `plotters` to SVG: the success rate
//! of every cell with its 95% interval and the published rates (success.svg), how the
//! episodes ended (outcomes.svg) and the distribution of their lengths (lengths.svg).
//!
//! Text is SVG `<text>`, set by the viewer's own sans-serif font: plotters is built
//! without a font backend, and its layout estimates a string's width from its length
//! alone, so the labels are placed at fixed offsets rather than measured.

use super::suite::{Cell, Ending, SuiteReport};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The agents' colours (Okabe and Ito's palette, which stays distinct for colour-blind
/// readers), by column; more agents than colours reuse them.
pub const AGENT_COLOURS: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(213, 94, 0),
    RGBColor(120, 120, 120),
];

/// The colour of agent `k`'s bars and lines.
pub fn agent_colour(k: usize) -> RGBColor {
    AGENT_COLOURS[k % AGENT_COLOURS.len()]
}

/// The colour of an ending in outcomes.svg.
pub fn ending_colour(e: Ending) -> RGBColor {
    match e {
        Ending::Success => RGBColor(0, 158, 115),
        Ending::GoalOut => RGBColor(213, 94, 0),
        Ending::ClutterOut => RGBColor(230, 159, 0),
        Ending::GripperOut => RGBColor(204, 121, 167),
        Ending::OtherFailure => RGBColor(60, 60, 60),
        Ending::Truncation => RGBColor(170, 170, 170),
    }
}

const FONT: &str = "sans-serif";
const WIDTH: u32 = 980;
const LABELS: i32 = 330; // the left band: experiment names and agent names
const TOP: i32 = 74; // title and legend
const BOTTOM: i32 = 50; // the x axis and its name
const BAR: f64 = 16.0; // one agent's bar, in pixels
const GAP: f64 = 14.0; // between experiments

fn err<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("drawing {what}: {e}")
}

/// The three charts, as (file name, SVG text).
pub fn charts(r: &SuiteReport) -> anyhow::Result<Vec<(&'static str, String)>> {
    Ok(vec![("success.svg", success(r)?), ("outcomes.svg", outcomes(r)?), ("lengths.svg", lengths(r)?)])
}

fn subtitle(r: &SuiteReport) -> String {
    let kind = if r.protocol { "the protocol" } else { "NOT the protocol (--quick or --only)" };
    format!("{} episodes per cell, test seed {}: {kind}", r.episodes, r.seed)
}

/// The band layout shared by success.svg and outcomes.svg: one band per experiment, one
/// bar per agent in it, top to bottom. Y is in pixels up from the plot's bottom.
struct Bands {
    agents: usize,
    rows: usize,
}

impl Bands {
    fn height(&self) -> f64 {
        self.rows as f64 * (self.agents as f64 * BAR + GAP)
    }
    /// The y of a point `down` pixels below the plot's top.
    fn y(&self, down: f64) -> f64 {
        self.height() - down
    }
    /// The upper and lower edge of agent `k`'s bar in experiment `row` (upper > lower).
    fn bar(&self, row: usize, k: usize) -> (f64, f64) {
        let top = row as f64 * (self.agents as f64 * BAR + GAP) + GAP / 2.0 + k as f64 * BAR;
        (self.y(top + 1.5), self.y(top + BAR - 1.5))
    }
    fn centre(&self, row: usize, k: usize) -> f64 {
        let (a, b) = self.bar(row, k);
        (a + b) / 2.0
    }
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

/// A banded chart: title, the x axis (0 to 1, named `x_name`) and, at the left, each
/// experiment's name with its agents' names beside their bars. Returns the chart (y in
/// pixels up from the plot's bottom, [`Bands`]) to draw the bars on.
fn banded<'a, 'b>(root: &'a DrawingArea<SVGBackend<'b>, Shift>, r: &SuiteReport, title: &str, x_name: &str) -> anyhow::Result<Chart<'a, 'b>> {
    let bands = Bands { agents: r.agents.len(), rows: r.rows.len() };
    root.fill(&WHITE).map_err(err(title))?;
    root.draw(&Text::new(title.to_string(), (12, 10), (FONT, 20).into_font().style(FontStyle::Bold).color(&BLACK))).map_err(err(title))?;
    root.draw(&Text::new(subtitle(r), (12, 36), (FONT, 14).into_font().color(&RGBColor(80, 80, 80)))).map_err(err(title))?;
    let mut chart = ChartBuilder::on(root)
        .margin_top(TOP)
        .margin_right(24)
        .x_label_area_size(BOTTOM)
        .y_label_area_size(LABELS)
        .build_cartesian_2d(0.0..1.0, 0.0..bands.height())
        .map_err(err(title))?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .disable_y_axis()
        .x_labels(11)
        .x_max_light_lines(2)
        .x_label_formatter(&|v| format!("{v:.1}"))
        .x_desc(x_name)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(err(title))?;
    let name = (FONT, 14).into_font().style(FontStyle::Bold).color(&BLACK);
    let agent = (FONT, 12).into_font().color(&RGBColor(60, 60, 60)).pos(Pos::new(HPos::Right, VPos::Center));
    for (i, row) in r.rows.iter().enumerate() {
        let (x0, _) = chart.backend_coord(&(0.0, 0.0));
        let (_, y) = chart.backend_coord(&(0.0, bands.centre(i, 0)));
        root.draw(&Text::new(row.name.clone(), (12, y - 7), name.clone())).map_err(err(title))?;
        for (k, a) in r.agents.iter().enumerate() {
            let (_, y) = chart.backend_coord(&(0.0, bands.centre(i, k)));
            root.draw(&Text::new(crate::util::printable(a).into_owned(), (x0 - 8, y), agent.clone())).map_err(err(title))?;
        }
        if i > 0 {
            let y = bands.y(i as f64 * (bands.agents as f64 * BAR + GAP));
            chart.draw_series(std::iter::once(PathElement::new(vec![(0.0, y), (1.0, y)], RGBColor(200, 200, 200)))).map_err(err(title))?;
        }
    }
    Ok(chart)
}

fn not_played(chart: &mut Chart, bands: &Bands, row: usize, k: usize) -> anyhow::Result<()> {
    let style = (FONT, 12).into_font().style(FontStyle::Italic).color(&RGBColor(110, 110, 110)).pos(Pos::new(HPos::Left, VPos::Center));
    chart.draw_series(std::iter::once(Text::new("does not fit", (0.01, bands.centre(row, k)), style))).map_err(err("a cell not played"))?;
    Ok(())
}

fn legend(root: &DrawingArea<SVGBackend, Shift>, items: &[(String, RGBColor)], what: &str) -> anyhow::Result<()> {
    let mut x = LABELS;
    for (label, colour) in items {
        root.draw(&Rectangle::new([(x, 56), (x + 12, 68)], colour.filled())).map_err(err(what))?;
        root.draw(&Text::new(label.clone(), (x + 16, 62), (FONT, 13).into_font().color(&BLACK).pos(Pos::new(HPos::Left, VPos::Center)))).map_err(err(what))?;
        x += 16 + 8 * label.chars().count() as i32 + 22;
    }
    Ok(())
}

fn svg_height(bands: &Bands) -> u32 {
    (TOP as f64 + bands.height() + BOTTOM as f64 + 10.0).ceil() as u32
}

/// success.svg: per experiment, a bar per agent (its success rate) with the 95% Wilson
/// interval as a whisker, and the published rates as black ticks across the band.
pub fn success(r: &SuiteReport) -> anyhow::Result<String> {
    let bands = Bands { agents: r.agents.len(), rows: r.rows.len() };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, svg_height(&bands))).into_drawing_area();
        let mut chart = banded(&root, r, "Success rate per experiment and agent, with its 95% interval", "success rate")?;
        let e = || err("success.svg");
        for (i, row) in r.rows.iter().enumerate() {
            for (k, cell) in row.cells.iter().enumerate() {
                let (upper, lower) = bands.bar(i, k);
                match cell {
                    Cell::Played { report, interval } => {
                        let rate = report.metrics.success_rate;
                        chart.draw_series(std::iter::once(Rectangle::new([(0.0, upper), (rate, lower)], agent_colour(k).filled()))).map_err(e())?;
                        let (c, (lo, hi)) = (bands.centre(i, k), *interval);
                        let whisker = BLACK.stroke_width(1);
                        chart
                            .draw_series([
                                PathElement::new(vec![(lo, c), (hi, c)], whisker),
                                PathElement::new(vec![(lo, upper - 2.0), (lo, lower + 2.0)], whisker),
                                PathElement::new(vec![(hi, upper - 2.0), (hi, lower + 2.0)], whisker),
                            ])
                            .map_err(e())?;
                        let label = format!("{rate:.2}");
                        let style = (FONT, 11).into_font().color(&BLACK).pos(Pos::new(HPos::Left, VPos::Center));
                        // The value right of the whisker, or left of the bar's end where the whisker reaches the edge.
                        let x = if hi < 0.93 { hi + 0.008 } else { lo - 0.045 };
                        chart.draw_series(std::iter::once(Text::new(label, (x, c), style))).map_err(e())?;
                    }
                    Cell::DoesNotFit { .. } => not_played(&mut chart, &bands, i, k)?,
                }
            }
            let (band_top, band_bottom) = (bands.bar(i, 0).0 + 2.0, bands.bar(i, bands.agents - 1).1 - 2.0);
            for p in &row.published {
                chart
                    .draw_series(std::iter::once(PathElement::new(vec![(p.success, band_top), (p.success, band_bottom)], BLACK.stroke_width(3))))
                    .map_err(e())?;
                // The label right of the tick, or left of it near the right edge.
                let (x, h) = if p.success > 0.85 { (p.success - 0.004, HPos::Right) } else { (p.success + 0.004, HPos::Left) };
                let style = (FONT, 10).into_font().color(&BLACK).pos(Pos::new(h, VPos::Bottom));
                chart.draw_series(std::iter::once(Text::new(format!("published {}", p.agent), (x, band_top + 1.0), style))).map_err(e())?;
            }
        }
        let mut items: Vec<(String, RGBColor)> = r.agents.iter().enumerate().map(|(k, a)| (crate::util::printable(a).into_owned(), agent_colour(k))).collect();
        items.push(("published".into(), BLACK));
        legend(&root, &items, "success.svg")?;
        root.present().map_err(e())?;
    }
    Ok(svg)
}

/// outcomes.svg: per experiment, a stacked bar per agent: the shares of its episodes that
/// succeeded, lost the goal, a clutter item or the gripper off the table, or ran out of time.
pub fn outcomes(r: &SuiteReport) -> anyhow::Result<String> {
    let bands = Bands { agents: r.agents.len(), rows: r.rows.len() };
    let kinds = r.endings();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, svg_height(&bands))).into_drawing_area();
        let mut chart = banded(&root, r, "How the episodes ended, per experiment and agent", "share of episodes")?;
        let e = || err("outcomes.svg");
        for (i, row) in r.rows.iter().enumerate() {
            for (k, cell) in row.cells.iter().enumerate() {
                let (upper, lower) = bands.bar(i, k);
                match cell {
                    Cell::Played { report, .. } => {
                        let mut x = 0.0;
                        for kind in &kinds {
                            let share = kind.share(&report.episodes);
                            if share > 0.0 {
                                chart
                                    .draw_series(std::iter::once(Rectangle::new([(x, upper), (x + share, lower)], ending_colour(*kind).filled())))
                                    .map_err(e())?;
                                x += share;
                            }
                        }
                    }
                    Cell::DoesNotFit { .. } => not_played(&mut chart, &bands, i, k)?,
                }
            }
        }
        let items: Vec<(String, RGBColor)> = kinds.iter().map(|k| (k.name().to_string(), ending_colour(*k))).collect();
        legend(&root, &items, "outcomes.svg")?;
        root.present().map_err(e())?;
    }
    Ok(svg)
}

/// The bins of lengths.svg for one experiment: `bins` equal bins from 0 to `top`, each the
/// share of a cell's episodes whose length falls in it.
pub fn histogram(lengths: impl Iterator<Item = u32>, top: u32, bins: usize) -> Vec<f64> {
    let mut h = vec![0usize; bins];
    let mut n = 0usize;
    for l in lengths {
        let b = ((l as f64 / top as f64) * bins as f64) as usize;
        h[b.min(bins - 1)] += 1;
        n += 1;
    }
    h.into_iter().map(|c| if n == 0 { 0.0 } else { c as f64 / n as f64 }).collect()
}

/// lengths.svg: one panel per experiment, three to a row; in each, every agent's
/// episode-length histogram (share of episodes per bin) as a step line of its colour.
pub fn lengths(r: &SuiteReport) -> anyhow::Result<String> {
    const BINS: usize = 20;
    const COLS: usize = 3;
    const PANEL: u32 = 250;
    let panels = r.rows.len().max(1);
    let rows = panels.div_ceil(COLS);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, TOP as u32 + rows as u32 * PANEL + 10)).into_drawing_area();
        let e = || err("lengths.svg");
        root.fill(&WHITE).map_err(e())?;
        root.draw(&Text::new("Episode lengths per experiment and agent", (12, 10), (FONT, 20).into_font().style(FontStyle::Bold).color(&BLACK))).map_err(e())?;
        root.draw(&Text::new(subtitle(r) + "; share of episodes per bin", (12, 36), (FONT, 14).into_font().color(&RGBColor(80, 80, 80)))).map_err(e())?;
        let items: Vec<(String, RGBColor)> = r.agents.iter().enumerate().map(|(k, a)| (crate::util::printable(a).into_owned(), agent_colour(k))).collect();
        let mut x = 12;
        for (label, colour) in &items {
            root.draw(&PathElement::new(vec![(x, 62), (x + 18, 62)], colour.stroke_width(3))).map_err(e())?;
            root.draw(&Text::new(label.clone(), (x + 22, 62), (FONT, 13).into_font().color(&BLACK).pos(Pos::new(HPos::Left, VPos::Center)))).map_err(e())?;
            x += 22 + 8 * label.chars().count() as i32 + 22;
        }
        let body = root.margin(TOP as u32, 10, 6, 0);
        let areas = body.split_evenly((rows, COLS));
        for (row, area) in r.rows.iter().zip(&areas) {
            let played: Vec<(usize, &crate::eval::report::AgentReport)> =
                row.cells.iter().enumerate().filter_map(|(k, c)| if let Cell::Played { report, .. } = c { Some((k, report)) } else { None }).collect();
            // The x range: the longest episode of the row, up to a multiple of 50 steps.
            let longest = played.iter().flat_map(|(_, a)| a.episodes.iter().map(|e| e.length)).max().unwrap_or(1);
            let top = longest.div_ceil(50).max(1) * 50;
            let hists: Vec<(usize, Vec<f64>)> = played.iter().map(|(k, a)| (*k, histogram(a.episodes.iter().map(|e| e.length), top, BINS))).collect();
            let ymax = hists.iter().flat_map(|(_, h)| h.iter().copied()).fold(0.0f64, f64::max);
            let ymax = ((ymax * 10.0).ceil() / 10.0).clamp(0.1, 1.0);
            let mut chart = ChartBuilder::on(area)
                .caption(&row.name, (FONT, 14).into_font().style(FontStyle::Bold))
                .margin(8)
                .margin_right(22)
                .x_label_area_size(34)
                .y_label_area_size(52)
                .build_cartesian_2d(0.0..top as f64, 0.0..ymax)
                .map_err(e())?;
            chart
                .configure_mesh()
                .x_labels(6)
                .y_labels(6)
                .max_light_lines(1)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.1}"))
                .x_desc("episode length (steps)")
                .y_desc("share of episodes")
                .label_style((FONT, 11))
                .axis_desc_style((FONT, 11))
                .light_line_style(RGBColor(240, 240, 240))
                .bold_line_style(RGBColor(220, 220, 220))
                .draw()
                .map_err(e())?;
            let width = top as f64 / BINS as f64;
            // Each agent's line shifted by 2 pixels from the next, so that equal histograms
            // (two policies that play a fixed layout alike) show side by side, not one hidden.
            let px = top as f64 / chart.plotting_area().dim_in_pixel().0.max(1) as f64;
            for (k, h) in &hists {
                let dx = (*k as f64 - (r.agents.len() as f64 - 1.0) / 2.0) * 2.0 * px;
                let mut pts = Vec::with_capacity(2 * BINS + 2);
                pts.push((dx, 0.0));
                for (b, v) in h.iter().enumerate() {
                    pts.push((b as f64 * width + dx, *v));
                    pts.push(((b + 1) as f64 * width + dx, *v));
                }
                pts.push((top as f64 + dx, 0.0));
                chart.draw_series(std::iter::once(PathElement::new(pts, agent_colour(*k).stroke_width(2)))).map_err(e())?;
            }
            if played.len() < row.cells.len() {
                let style = (FONT, 11).into_font().style(FontStyle::Italic).color(&RGBColor(110, 110, 110)).pos(Pos::new(HPos::Right, VPos::Top));
                let names: Vec<String> = row
                    .cells
                    .iter()
                    .zip(&r.agents)
                    .filter(|(c, _)| matches!(c, Cell::DoesNotFit { .. }))
                    .map(|(_, a)| crate::util::printable(a).into_owned())
                    .collect();
                chart.draw_series(std::iter::once(Text::new(format!("does not fit: {}", names.join(", ")), (top as f64, ymax), style))).map_err(e())?;
            }
        }
        root.present().map_err(e())?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_histogram_counts_every_episode_once_with_the_last_bin_closed() {
        let h = histogram([0, 9, 10, 99, 100].into_iter(), 100, 10);
        assert_eq!(h.len(), 10);
        assert!((h.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(h[0], 0.4);
        assert_eq!(h[1], 0.2);
        assert_eq!(h[9], 0.4);
    }
}
