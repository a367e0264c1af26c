//! The aggregate's figures per scenario: the queue per group as bars of the seed mean with
//! their 95 % interval, one bar per arm, and the heatmap of the seed means.
use anyhow::{anyhow, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

use super::{Aggregate, Scenario};
use crate::plots::{bar_span, colours, err, figure, font, group_slots_chart, heat_figure, legend, Heat, LEGEND_W};
use crate::report::Figure;

pub fn write(agg: &Aggregate, dir: &Path) -> Result<Vec<Figure>> {
    font().map_err(|e| anyhow!("{e}"))?;
    let mut out = Vec::new();
    for (k, s) in agg.scenarios.iter().enumerate() {
        if s.arms.is_empty() || s.groups.is_empty() {
            continue;
        }
        let prefix = format!("s{}", k + 1);
        let width = 160 + (40 + 14 * s.arms.len() as u32) * s.groups.len() as u32 + LEGEND_W;
        out.push(figure(
            dir,
            &format!("{prefix}_queue_bars"),
            format!("queue per group, mean over seeds with 95 % CI ({} · {})", s.network, s.budget_name),
            (width.max(700), 460),
            |r| bars(r, s),
            |r| bars(r, s),
        )?);
        let heat = Heat {
            caption: format!("queue (vehicles), mean over seeds ({} · {})", s.network, s.budget_name),
            columns: s.arms.iter().map(|a| a.name.clone()).collect(),
            rows: s
                .groups
                .iter()
                .zip(&s.unseen)
                .enumerate()
                .map(|(i, (g, u))| format!("{} {g}{}", i + 1, if *u { " (unseen)" } else { "" }))
                .collect(),
            unseen: s.unseen.clone(),
            values: s.arms.iter().map(|a| a.groups.iter().map(|g| g.queue.mean).collect()).collect(),
        };
        out.push(heat_figure(
            dir,
            &format!("{prefix}_heatmap_queue"),
            format!("queue heatmap, mean over seeds ({} · {})", s.network, s.budget_name),
            &heat,
            true,
        )?);
    }
    Ok(out)
}

fn bars<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, s: &Scenario) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let width = root.dim_in_pixel().0;
    let (plot, side) = root.split_horizontally(width.saturating_sub(LEGEND_W));
    let (ng, na) = (s.groups.len(), s.arms.len());
    let hi = s.arms.iter().flat_map(|a| a.groups.iter().map(|g| g.queue.ci_hi.max(g.queue.mean))).fold(0.0, f64::max);
    let hi = hi * 1.1 + 1e-3;
    let caption = format!("queue per group ({} · {})", s.network, s.budget_name);
    let mut chart = group_slots_chart(&plot, &caption, ng, hi, ("demand group", "queue (vehicles)"))?;
    let palette = colours(na);
    for (ai, a) in s.arms.iter().enumerate() {
        let colour = palette[ai];
        for (gi, g) in a.groups.iter().enumerate() {
            let (x0, x1) = bar_span(gi, ai, na);
            let mid = (x0 + x1) / 2.0;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, 0.0), (x1, g.queue.mean)],
                    colour.mix(0.75).filled(),
                )))
                .map_err(err)?;
            if g.queue.n > 1 {
                let (lo, up) = (g.queue.ci_lo, g.queue.ci_hi);
                let w = (x1 - x0) * 0.3;
                chart
                    .draw_series([
                        PathElement::new(vec![(mid, lo), (mid, up)], BLACK.stroke_width(1)),
                        PathElement::new(vec![(mid - w, lo), (mid + w, lo)], BLACK.stroke_width(1)),
                        PathElement::new(vec![(mid - w, up), (mid + w, up)], BLACK.stroke_width(1)),
                    ])
                    .map_err(err)?;
            }
        }
    }
    legend(&side, s.arms.iter().zip(&palette).map(|(a, c)| (a.name.as_str(), *c)))?;
    root.present().map_err(err)?;
    Ok(())
}
