//! The report's figures, each as SVG and PNG: heatmaps of queue and speed (groups × controllers,
//! unseen groups marked, with a colour bar), box plots over groups, the worst-case group's queue
//! and speed over time (mean over rollouts with the min–max band, or a note that one rollout has
//! none), and for a DR run the learning curves of every phase and the estimator's weights per
//! group. Legends sit beside the data, never on it.
//!
//! Text needs a TrueType font: DejaVu Sans from the usual system folders, or the file named by
//! `DRMARL_FONT`. Without one the figures are skipped and the report says so.
use anyhow::{anyhow, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

use crate::report::{Figure, Learning, LearningCurve, Report};

const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/local/share/fonts/DejaVuSans.ttf",
];

/// Registers a font for plotters once; `Err` says why there is none.
pub(crate) fn font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<String> =
            std::env::var("DRMARL_FONT").ok().into_iter().chain(FONT_PATHS.iter().map(|s| s.to_string())).collect();
        for p in &candidates {
            if let Ok(bytes) = std::fs::read(p) {
                // plotters keeps a 'static reference; the font lives as long as the process.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err(format!("no TrueType font found (looked at {}; set DRMARL_FONT to a .ttf file)", candidates.join(", ")))
    })
    .clone()
}

pub(crate) fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing: {e:?}")
}

/// A colour between `lo` (t = 0) and `hi` (t = 1).
fn blend(lo: RGBColor, hi: RGBColor, t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let mix = |a: u8, b: u8| (f64::from(a) + (f64::from(b) - f64::from(a)) * t).round() as u8;
    RGBColor(mix(lo.0, hi.0), mix(lo.1, hi.1), mix(lo.2, hi.2))
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

#[derive(Clone, Copy)]
enum Metric {
    Queue,
    Speed,
}

impl Metric {
    fn name(self) -> &'static str {
        match self {
            Metric::Queue => "queue",
            Metric::Speed => "speed",
        }
    }
    fn unit(self) -> &'static str {
        match self {
            Metric::Queue => "queue (vehicles)",
            Metric::Speed => "speed (m/s)",
        }
    }
    fn value(self, g: &crate::eval::GroupResult) -> f64 {
        match self {
            Metric::Queue => g.queue,
            Metric::Speed => g.speed,
        }
    }
}

/// Light for good, dark for bad: a high queue, a low speed.
const HEAT_LIGHT: RGBColor = RGBColor(255, 247, 236);
const HEAT_DARK: RGBColor = RGBColor(179, 0, 0);

/// Where `v` falls between `lo` and `hi`, 0 = good, 1 = bad.
fn badness(metric: Metric, v: f64, lo: f64, hi: f64) -> f64 {
    let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
    match metric {
        Metric::Queue => t,
        Metric::Speed => 1.0 - t,
    }
}

/// The heatmap's scale: a vertical strip from `lo` to `hi` in the cells' colours, labelled.
fn colour_bar<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, metric: Metric, lo: f64, hi: f64) -> Result<()> {
    let (lo, hi) = if hi > lo { (lo, hi) } else { (lo - 0.5, hi + 0.5) };
    let mut chart = ChartBuilder::on(area)
        .margin_top(40)
        .margin_bottom(50)
        .margin_right(8)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..1.0, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(metric.unit())
        .y_labels(6)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    const STEPS: usize = 64;
    let step = (hi - lo) / STEPS as f64;
    chart
        .draw_series((0..STEPS).map(|i| {
            let (a, b) = (lo + step * i as f64, lo + step * (i + 1) as f64);
            let colour = blend(HEAT_LIGHT, HEAT_DARK, badness(metric, (a + b) / 2.0, lo, hi));
            Rectangle::new([(0.0, a), (1.0, b)], colour.filled())
        }))
        .map_err(err)?;
    Ok(())
}

/// A heatmap's cells: one column per controller, one row per group (group 1 at the top).
pub(crate) struct Heat {
    pub caption: String,
    pub columns: Vec<String>,
    /// Row labels, e.g. "3 S_to_N (unseen)".
    pub rows: Vec<String>,
    pub unseen: Vec<bool>,
    /// `values[column][row]`.
    pub values: Vec<Vec<f64>>,
}

impl Heat {
    fn of(report: &Report, metric: Metric) -> Heat {
        Heat {
            caption: format!("{} per group and controller ({})", metric.unit(), report.network),
            columns: report.controllers.iter().map(|c| c.label.clone()).collect(),
            rows: report
                .groups
                .iter()
                .map(|g| format!("{} {}{}", g.index, g.name, if g.unseen { " (unseen)" } else { "" }))
                .collect(),
            unseen: report.groups.iter().map(|g| g.unseen).collect(),
            values: report.controllers.iter().map(|c| c.groups.iter().map(|g| metric.value(g)).collect()).collect(),
        }
    }
}

fn heatmap<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, report: &Report, metric: Metric) -> Result<()> {
    heat_grid(root, &Heat::of(report, metric), metric)
}

/// A queue (`queue = true`) or speed heatmap of `h` in a figure of its own under `dir/plots`.
pub(crate) fn heat_figure(dir: &Path, name: &str, title: String, h: &Heat, queue: bool) -> Result<Figure> {
    let metric = if queue { Metric::Queue } else { Metric::Speed };
    let size = (320 + 150 * h.columns.len() as u32 + COLOUR_BAR_W, (90 + 34 * h.rows.len() as u32).max(300));
    figure(dir, name, title, size, |r| heat_grid(r, h, metric), |r| heat_grid(r, h, metric))
}

fn heat_grid<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, h: &Heat, metric: Metric) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let (nc, ng) = (h.columns.len() as i32, h.rows.len() as i32);
    let values: Vec<f64> = h.values.iter().flatten().copied().collect();
    let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
    let width = root.dim_in_pixel().0;
    let (cells, scale) = root.split_horizontally(width.saturating_sub(COLOUR_BAR_W));
    colour_bar(&scale, metric, lo, hi)?;
    let root = &cells;
    let mut chart = ChartBuilder::on(root)
        .caption(&h.caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(250)
        // A segmented range a..b has b − a + 1 segments.
        .build_cartesian_2d((0..nc - 1).into_segmented(), (0..ng - 1).into_segmented())
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(nc as usize)
        .y_labels(ng as usize)
        .x_label_formatter(&|v| match v {
            SegmentValue::CenterOf(i) => h.columns.get(*i as usize).cloned().unwrap_or_default(),
            _ => String::new(),
        })
        .y_label_formatter(&|v| match v {
            // Group 1 at the top.
            SegmentValue::CenterOf(i) => h.rows.get((ng - 1 - *i) as usize).cloned().unwrap_or_default(),
            _ => String::new(),
        })
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    for (ci, column) in h.values.iter().enumerate() {
        for (gi, &v) in column.iter().enumerate() {
            let t = badness(metric, v, lo, hi);
            let (x, y) = (ci as i32, ng - 1 - gi as i32);
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [
                        (SegmentValue::Exact(x), SegmentValue::Exact(y)),
                        (SegmentValue::Exact(x + 1), SegmentValue::Exact(y + 1)),
                    ],
                    blend(HEAT_LIGHT, HEAT_DARK, t).filled(),
                )))
                .map_err(err)?;
            let text_colour = if t > 0.55 { WHITE } else { BLACK };
            let unseen = h.unseen.get(gi).copied().unwrap_or(false);
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{v:.1}{}", if unseen { " *" } else { "" }),
                    (SegmentValue::CenterOf(x), SegmentValue::CenterOf(y)),
                    ("sans-serif", 14).into_font().color(&text_colour).pos(plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Center,
                        plotters::style::text_anchor::VPos::Center,
                    )),
                )))
                .map_err(err)?;
        }
    }
    cells.present().map_err(err)?;
    Ok(())
}

/// A chart with one slot per group along x (labelled 1, 2, …, n) and 0..`y_max` up, its axes
/// drawn: the frame of the grouped bar charts of the aggregate and the attack.
pub(crate) fn group_slots_chart<'a, DB: DrawingBackend + 'a>(
    area: &'a DrawingArea<DB, Shift>,
    caption: &str,
    n: usize,
    y_max: f64,
    (x_desc, y_desc): (&str, &str),
) -> Result<
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>,
> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..n as f64 - 0.5, 0.0..y_max)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < n {
                format!("{}", i as usize + 1)
            } else {
                String::new()
            }
        })
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// Bar `i` of `n` side by side in group slot `g`: its left and right x.
pub(crate) fn bar_span(g: usize, i: usize, n: usize) -> (f64, f64) {
    let slot = 0.8 / n.max(1) as f64;
    let x0 = g as f64 - 0.4 + slot * i as f64;
    (x0 + slot * 0.1, x0 + slot * 0.9)
}

/// The p-th percentile (0..=100) of sorted values, linearly interpolated.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let r = p / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (r.floor() as usize, r.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (r - lo as f64)
}

/// Box (quartiles), median line and whiskers to the smallest and largest group, every group as
/// a dot: with 12 values there are no outliers worth hiding behind Tukey fences.
fn boxplot<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, report: &Report, metric: Metric) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let nc = report.controllers.len();
    let hi = report.controllers.iter().flat_map(|c| c.groups.iter().map(|g| metric.value(g))).fold(0.0, f64::max) * 1.1
        + 1e-3;
    let controllers = &report.controllers;
    let mut chart = ChartBuilder::on(root)
        .caption(format!("{} over the {} groups", metric.unit(), report.groups.len()), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..nc as f64 - 0.5, 0.0..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(nc)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                controllers.get(i as usize).map(|c| c.label.clone()).unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(metric.unit())
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    for (i, c) in controllers.iter().enumerate() {
        let mut v: Vec<f64> = c.groups.iter().map(|g| metric.value(g)).collect();
        v.sort_by(f64::total_cmp);
        let (Some(&min), Some(&max)) = (v.first(), v.last()) else { continue };
        let (q1, med, q3) = (percentile(&v, 25.0), percentile(&v, 50.0), percentile(&v, 75.0));
        let x = i as f64;
        let colour = PALETTE[i % PALETTE.len()];
        let line = |a: (f64, f64), b: (f64, f64)| PathElement::new(vec![a, b], colour.stroke_width(2));
        chart
            .draw_series([
                line((x, min), (x, q1)),
                line((x, q3), (x, max)),
                line((x - 0.1, min), (x + 0.1, min)),
                line((x - 0.1, max), (x + 0.1, max)),
                line((x - 0.2, med), (x + 0.2, med)),
            ])
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Rectangle::new([(x - 0.2, q1), (x + 0.2, q3)], colour.stroke_width(2))))
            .map_err(err)?;
        chart.draw_series(v.iter().map(|y| Circle::new((x + 0.28, *y), 3, colour.mix(0.6).filled()))).map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The group whose queue is worst for the first controller (the baseline).
fn worst_group(report: &Report) -> Option<usize> {
    let c = report.controllers.first()?;
    c.groups.iter().enumerate().max_by(|a, b| a.1.queue.total_cmp(&b.1.queue)).map(|(i, _)| i)
}

fn timeseries<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    report: &Report,
    metric: Metric,
    gi: usize,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let width = root.dim_in_pixel().0;
    let (plot, side) = root.split_horizontally(width.saturating_sub(LEGEND_W));
    let colours: Vec<RGBColor> = (0..report.controllers.len()).map(|i| PALETTE[i % PALETTE.len()]).collect();
    legend(&side, report.controllers.iter().map(|c| c.label.as_str()).zip(colours.iter().copied()))?;
    let root = &plot;
    let g = &report.groups[gi];
    // With one rollout min = max = mean: there is no band to draw, and the caption says so.
    let band = report.budget.rollouts > 1;
    let pick = |p: &crate::eval::SeriesPoint| match metric {
        Metric::Queue => (p.queue_mean, p.queue_min, p.queue_max),
        Metric::Speed => (p.speed_mean, p.speed_min, p.speed_max),
    };
    let t_max =
        report.controllers.iter().flat_map(|c| c.groups[gi].series.last().map(|p| f64::from(p.t))).fold(1.0, f64::max);
    let y_max =
        report.controllers.iter().flat_map(|c| c.groups[gi].series.iter().map(|p| pick(p).2)).fold(0.0, f64::max)
            * 1.05
            + 1e-3;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "{} over time, group {} {} (worst for {}), {}",
                metric.name(),
                g.index,
                g.name,
                report.controllers[0].label,
                if band {
                    format!("mean and min-max band over {} rollouts", report.budget.rollouts)
                } else {
                    "one rollout, so no min-max band".to_string()
                }
            ),
            ("sans-serif", 17),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("simulation time (s)")
        .y_desc(metric.unit())
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    for (i, c) in report.controllers.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        // Every 10th second keeps the files small; the band still shows the spread.
        let pts: Vec<&crate::eval::SeriesPoint> = c.groups[gi].series.iter().step_by(10).collect();
        if band {
            let mut poly: Vec<(f64, f64)> = pts.iter().map(|p| (f64::from(p.t), pick(p).2)).collect();
            poly.extend(pts.iter().rev().map(|p| (f64::from(p.t), pick(p).1)));
            chart.draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.18).filled()))).map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(pts.iter().map(|p| (f64::from(p.t), pick(p).0)), colour.stroke_width(2)))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Width of the legend beside a line chart, and of a heatmap's colour bar.
pub(crate) const LEGEND_W: u32 = 220;
const COLOUR_BAR_W: u32 = 110;

/// A legend in its own area beside the chart, so it never covers a line: a short line in each
/// series' colour and its label, top to bottom.
pub(crate) fn legend<'a, DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: impl Iterator<Item = (&'a str, RGBColor)>,
) -> Result<()> {
    for (i, (label, colour)) in entries.enumerate() {
        let y = 50 + 22 * i as i32;
        area.draw(&PathElement::new(vec![(8, y), (30, y)], colour.stroke_width(3))).map_err(err)?;
        area.draw(&Text::new(label.to_string(), (36, y - 7), ("sans-serif", 13))).map_err(err)?;
    }
    Ok(())
}

/// `n` distinct colours: the palette, then evenly spaced hues.
pub(crate) fn colours(n: usize) -> Vec<RGBColor> {
    if n <= PALETTE.len() {
        return PALETTE[..n].to_vec();
    }
    (0..n)
        .map(|i| {
            let (r, g, b) = HSLColor(i as f64 / n as f64, 0.65, 0.45).rgb();
            RGBColor(r, g, b)
        })
        .collect()
}

/// One panel of a learning curve: `ys` per episode `xs`.
fn curve_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    xs: &[u64],
    series: &[(Vec<f64>, RGBColor)],
) -> Result<()> {
    let finite = || series.iter().flat_map(|(ys, _)| ys.iter().copied()).filter(|v| v.is_finite());
    let (lo, hi) = finite().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo.is_finite() && hi > lo {
        let pad = (hi - lo) * 0.05;
        (lo - pad, hi + pad)
    } else if lo.is_finite() {
        (lo - 0.5, lo + 0.5)
    } else {
        (0.0, 1.0)
    };
    let x_lo = xs.first().copied().unwrap_or(1) as f64;
    let x_hi = (xs.last().copied().unwrap_or(1) as f64).max(x_lo + 1.0);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 15))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x_lo..x_hi, lo..hi)
        .map_err(err)?;
    let episodes = xs.len().clamp(2, 10);
    chart
        .configure_mesh()
        .x_labels(episodes)
        // Episodes are whole numbers: no tick between two.
        .x_label_formatter(&|x| if (x - x.round()).abs() < 1e-9 { format!("{x:.0}") } else { String::new() })
        .x_desc("episode")
        .y_desc(y_desc)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    for (ys, colour) in series {
        let pts: Vec<(f64, f64)> =
            xs.iter().zip(ys).filter(|(_, y)| y.is_finite()).map(|(x, y)| (*x as f64, *y)).collect();
        if pts.len() == 1 {
            // One episode: a dot, as a line of one point draws nothing.
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, 3, colour.filled()))).map_err(err)?;
        } else {
            // A thick line that turns back within a pixel or two (a jagged curve of a thousand
            // episodes) gets a long mitre spike at each turn in the bitmap backend, which has no
            // mitre limit and drew spikes across neighbouring panels; such curves are drawn one
            // pixel wide.
            let width = if pts.len() * 2 > area.dim_in_pixel().0 as usize { 1 } else { 2 };
            chart.draw_series(LineSeries::new(pts, colour.stroke_width(width))).map_err(err)?;
        }
    }
    Ok(())
}

/// Queue and reward per episode, one row of panels per phase.
fn learning<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, l: &Learning) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((l.phases.len(), 2));
    for (i, p) in l.phases.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let q = format!("{}: mean queue per episode", p.phase);
        curve_panel(&panels[2 * i], &q, "queue (vehicles)", &p.episode, &[(p.queue.clone(), colour)])?;
        let r = format!("{}: mean reward per episode", p.phase);
        curve_panel(&panels[2 * i + 1], &r, "reward per agent and step", &p.episode, &[(p.reward.clone(), colour)])?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The mean weight of every group per episode, one panel per phase whose estimator mixes them.
fn weights<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, l: &Learning) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let width = root.dim_in_pixel().0;
    let (plots, side) = root.split_horizontally(width.saturating_sub(LEGEND_W));
    let cs = colours(l.groups.len());
    legend(&side, l.groups.iter().map(String::as_str).zip(cs.iter().copied()))?;
    let mixing: Vec<&LearningCurve> = l.phases.iter().filter(|p| p.mixes).collect();
    let panels = plots.split_evenly((mixing.len(), 1));
    for (p, area) in mixing.iter().zip(&panels) {
        let series: Vec<(Vec<f64>, RGBColor)> = (0..l.groups.len())
            .map(|k| (p.weights.iter().map(|w| w.get(k).copied().unwrap_or(f64::NAN)).collect(), cs[k]))
            .collect();
        let caption = format!("{}: mean weight of each group per episode", p.phase);
        curve_panel(area, &caption, "weight", &p.episode, &series)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Draws one figure to `<dir>/plots/<name>.svg` and `.png`.
pub(crate) fn figure(
    dir: &Path,
    name: &str,
    title: String,
    size: (u32, u32),
    draw_svg: impl Fn(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
    draw_png: impl Fn(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
) -> Result<Figure> {
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots)?;
    let svg = format!("plots/{name}.svg");
    let png = format!("plots/{name}.png");
    // Drawn to temporary names and renamed, so a report folder never holds half a figure.
    let tmp_svg = plots.join(format!(".{name}.svg.tmp"));
    let tmp_png = plots.join(format!(".{name}.tmp.png"));
    {
        let root = SVGBackend::new(&tmp_svg, size).into_drawing_area();
        draw_svg(&root)?;
    }
    {
        let root = BitMapBackend::new(&tmp_png, size).into_drawing_area();
        draw_png(&root)?;
    }
    std::fs::rename(&tmp_svg, dir.join(&svg))?;
    std::fs::rename(&tmp_png, dir.join(&png))?;
    Ok(Figure { title, svg, png })
}

/// Draws the figures of `report` (or records why there are none), then writes the report's
/// files into `dir`.
pub fn write_report(report: &mut Report, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| anyhow!("creating {}: {e}", dir.display()))?;
    match write_figures(report, dir) {
        Ok(f) => {
            report.figures = f;
            report.figures_note = None;
        }
        Err(e) => {
            report.figures = Vec::new();
            report.figures_note = Some(format!("{e:#}"));
        }
    }
    report.write(dir)
}

/// Writes every figure of `report` under `dir/plots`; `Err` names why none could be drawn.
pub fn write_figures(report: &Report, dir: &Path) -> Result<Vec<Figure>> {
    font().map_err(|e| anyhow!("{e}"))?;
    if report.controllers.is_empty() || report.groups.is_empty() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    let rows = report.groups.len() as u32;
    let cols = report.controllers.len() as u32;
    let hm = (320 + 150 * cols + COLOUR_BAR_W, (90 + 34 * rows).max(300));
    for m in [Metric::Queue, Metric::Speed] {
        out.push(figure(
            dir,
            &format!("heatmap_{}", m.name()),
            format!("{} heatmap", m.name()),
            hm,
            |r| heatmap(r, report, m),
            |r| heatmap(r, report, m),
        )?);
    }
    for m in [Metric::Queue, Metric::Speed] {
        let size = (200 + 160 * cols, 420);
        out.push(figure(
            dir,
            &format!("box_{}", m.name()),
            format!("{} over groups", m.name()),
            size,
            |r| boxplot(r, report, m),
            |r| boxplot(r, report, m),
        )?);
    }
    if let Some(gi) = worst_group(report) {
        if report.controllers.iter().all(|c| !c.groups[gi].series.is_empty()) {
            for m in [Metric::Queue, Metric::Speed] {
                out.push(figure(
                    dir,
                    &format!("worst_{}", m.name()),
                    format!("{} over time in the worst group ({})", m.name(), report.groups[gi].name),
                    (900 + LEGEND_W, 420),
                    |r| timeseries(r, report, m, gi),
                    |r| timeseries(r, report, m, gi),
                )?);
            }
        }
    }
    if let Some(l) = report.learning.as_ref().filter(|l| !l.phases.is_empty()) {
        let size = (1100, 260 * l.phases.len() as u32);
        out.push(figure(
            dir,
            "learning",
            "learning curves per phase".into(),
            size,
            |r| learning(r, l),
            |r| learning(r, l),
        )?);
        let mixing = l.phases.iter().filter(|p| p.mixes).count() as u32;
        if mixing > 0 && !l.groups.is_empty() {
            let size = (900 + LEGEND_W, 280 * mixing);
            out.push(figure(
                dir,
                "estimator_weights",
                "the estimator's mean weight per group over episodes".into(),
                size,
                |r| weights(r, l),
                |r| weights(r, l),
            )?);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{GroupResult, SeriesPoint};
    use crate::report::{ControllerReport, GroupInfo, PluginInfo, Report, SCHEMA};

    fn group(index: usize, queue: f64, unseen: bool) -> GroupResult {
        let series = (1..=60)
            .map(|t| SeriesPoint {
                t,
                queue_mean: queue,
                queue_min: queue - 1.0,
                queue_max: queue + 1.0,
                speed_mean: 5.0,
                speed_min: 4.0,
                speed_max: 6.0,
            })
            .collect();
        GroupResult { unseen, series, ..GroupResult::measured(index, queue, 10.0 / (1.0 + queue)) }
    }

    fn report() -> Report {
        let info = PluginInfo::blank();
        let a = ControllerReport::new(
            "base".into(),
            info.clone(),
            vec![group(1, 10.0, false), group(2, 40.0, false), group(3, 5.0, true)],
            1.0,
        );
        let b = ControllerReport::new(
            "dr".into(),
            info,
            vec![group(1, 8.0, false), group(2, 12.0, false), group(3, 6.0, true)],
            1.0,
        );
        Report {
            schema: SCHEMA,
            network: "net".into(),
            seed: 1,
            budget_name: "smoke".into(),
            budget: crate::eval::EvalBudget { rollouts: 1, horizon_s: 60 },
            host_version: "0",
            environment: String::new(),
            environment_settings: None,
            groups: (1..=3).map(|i| GroupInfo { index: i, name: format!("G{i}"), unseen: i == 3 }).collect(),
            unroutable_pairs: Vec::new(),
            dropped_groups: Vec::new(),
            agents: Vec::new(),
            controllers: vec![a, b],
            extra_pairings: Vec::new(),
            failed: Vec::new(),
            estimator: None,
            learning: None,
            figures: Vec::new(),
            figures_note: None,
        }
    }

    /// Every `<text x="…" …>content</text>` of an SVG: (x, trimmed content).
    fn texts(svg: &str) -> Vec<(f64, String)> {
        svg.split("<text ")
            .skip(1)
            .filter_map(|t| {
                let x = t.split("x=\"").nth(1)?.split('"').next()?.parse().ok()?;
                let body = t.split_once('>')?.1.split("</text>").next()?;
                Some((x, body.trim().to_string()))
            })
            .collect()
    }

    #[test]
    fn a_jagged_thousand_episode_curve_stays_inside_its_panel() {
        font().unwrap();
        let (w, h) = (900u32, 280u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        let xs: Vec<u64> = (1..=1000).collect();
        // Alternating between the extremes: a turn back at every episode.
        let ys: Vec<f64> = (0..1000).map(|i| if i % 2 == 0 { 0.02 } else { 0.22 }).collect();
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            curve_panel(&root, "c", "weight", &xs, &[(ys, RGBColor(255, 0, 0))]).unwrap();
            root.present().unwrap();
        }
        let red = |x: u32, y: u32| {
            let i = ((y * w + x) * 3) as usize;
            buf[i] > 200 && buf[i + 1] < 80 && buf[i + 2] < 80
        };
        // The chart has a 10-pixel margin on every side: nothing of the curve may reach it.
        for y in (0..10).chain(h - 10..h) {
            assert!((0..w).all(|x| !red(x, y)), "the curve reaches row {y}, outside its panel");
        }
        assert!((0..w).any(|x| (0..h).any(|y| red(x, y))), "the curve was drawn");
    }

    #[test]
    fn percentiles_by_hand() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 50.0), 3.0);
        assert_eq!(percentile(&v, 25.0), 2.0);
        assert_eq!(percentile(&[1.0, 2.0], 75.0), 1.75);
        assert!(percentile(&[], 50.0).is_nan());
    }

    #[test]
    fn figures_are_written_and_embedded() {
        if let Err(e) = font() {
            eprintln!("skipping: {e}");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let mut r = report();
        write_report(&mut r, dir.path()).unwrap();
        assert_eq!(r.figures.len(), 6, "{:?}", r.figures_note);
        for f in &r.figures {
            let png = std::fs::read(dir.path().join(&f.png)).unwrap();
            assert_eq!(&png[1..4], b"PNG");
            let svg = std::fs::read_to_string(dir.path().join(&f.svg)).unwrap();
            assert!(svg.starts_with("<svg") || svg.contains("<svg"));
        }
        let heat = std::fs::read_to_string(dir.path().join("plots/heatmap_queue.svg")).unwrap();
        assert!(heat.contains("G3 (unseen)") && heat.contains("40.0"), "labels and values are drawn");
        // The worst group of the baseline (G2) is the one plotted over time.
        assert!(r.figures.iter().any(|f| f.title.contains("(G2)")));
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        assert!(md.contains("![queue heatmap](plots/heatmap_queue.svg)"));
        // Worst-case queue 40 (G2) -> 12 (G2): -70 %.
        assert!(md.contains("worst-case queue 40.00 (G2) → 12.00 (G2) (-70.0 %)"), "{md}");
        assert!(!dir.path().join("plots/.heatmap_queue.svg.tmp").exists());
        // The heatmap carries its colour bar: 64 strips besides the 6 cells.
        assert!(heat.matches("<rect").count() >= 6 + 64, "no colour bar");
        // One rollout: the caption says there is no band, and none is drawn.
        let worst = std::fs::read_to_string(dir.path().join("plots/worst_queue.svg")).unwrap();
        assert!(worst.contains("one rollout, so no min-max band") && !worst.contains("<polygon"), "{worst}");
        // The legend is right of the plot area (900 px wide), not on the lines.
        let texts = texts(&worst);
        let (x, _) = texts.iter().find(|(_, t)| t == "base").expect("a legend entry");
        assert!(*x > 900.0, "legend at x = {x}");
        assert!(
            md.starts_with("**Smoke budget: these numbers only show that the pipeline runs; they are not results**")
        );
    }

    #[test]
    fn several_rollouts_draw_a_band_and_a_dr_run_draws_its_learning_curves() {
        if font().is_err() {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let mut r = report();
        r.budget = crate::eval::EvalBudget { rollouts: 3, horizon_s: 60 };
        r.budget_name = "quick".into();
        let curve = |phase: &str, mixes: bool, n: u64| LearningCurve {
            phase: phase.into(),
            mixes,
            episode: (1..=n).collect(),
            queue: (1..=n).map(|e| 50.0 / e as f64).collect(),
            reward: (1..=n).map(|e| -5.0 / e as f64).collect(),
            weights: (1..=n).map(|e| vec![0.5 + 0.01 * e as f64, 0.5 - 0.01 * e as f64]).collect(),
        };
        r.learning = Some(Learning {
            groups: vec!["G1".into(), "G2".into()],
            phases: vec![curve("Phase I (baseline)", false, 4), curve("Phase II (estimator)", true, 1)],
        });
        write_report(&mut r, dir.path()).unwrap();
        let names: Vec<&str> = r.figures.iter().map(|f| f.svg.as_str()).collect();
        assert!(names.contains(&"plots/learning.svg") && names.contains(&"plots/estimator_weights.svg"), "{names:?}");
        let worst = std::fs::read_to_string(dir.path().join("plots/worst_queue.svg")).unwrap();
        assert!(worst.contains("band over 3 rollouts") && worst.contains("<polygon"));
        let learning = std::fs::read_to_string(dir.path().join("plots/learning.svg")).unwrap();
        for caption in ["Phase I (baseline): mean queue per episode", "Phase II (estimator): mean reward per episode"] {
            assert!(learning.contains(caption), "{caption}");
        }
        let weights = std::fs::read_to_string(dir.path().join("plots/estimator_weights.svg")).unwrap();
        // Only the phase whose estimator mixes, one legend entry per group.
        assert!(weights.contains("Phase II (estimator): mean weight") && !weights.contains("Phase I (baseline)"));
        let legend: Vec<String> = texts(&weights).into_iter().filter(|(x, _)| *x > 900.0).map(|(_, t)| t).collect();
        assert_eq!(legend, ["G1", "G2"], "one legend entry per group, beside the panels");
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        assert!(md.starts_with("# Evaluation on net"), "not a smoke budget: {md}");
    }
}
