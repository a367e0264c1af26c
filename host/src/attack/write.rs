//! The attack's files: attack.json, attack.md, search.csv, final.csv and two figures (the
//! worst mixture found as bars over the groups; the search curve), through temporary files.
use anyhow::{anyhow, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

use super::{AttackReport, FinalRow};
use crate::checkpoint::write_text;
use crate::plots::{bar_span, colours, err, figure, font, group_slots_chart, legend, LEGEND_W};

pub fn write(r: &mut AttackReport, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    match figures(r, out) {
        Ok(f) => r.figures = f,
        Err(e) => r.figures_note = Some(format!("{e:#}")),
    }
    write_text(&out.join("attack.json"), &(serde_json::to_string_pretty(r)? + "\n"))?;
    write_text(&out.join("search.csv"), &search_csv(r))?;
    write_text(&out.join("final.csv"), &final_csv(r))?;
    write_text(&out.join("attack.md"), &markdown(r))
}

fn weights_text(m: &[Vec<f64>]) -> String {
    m.iter().map(|w| w.iter().map(|x| format!("{x:.4}")).collect::<Vec<_>>().join(" ")).collect::<Vec<_>>().join(" | ")
}

fn search_csv(r: &AttackReport) -> String {
    let mut out = String::from("controller,generation,candidate,queue,speed,waiting_vh,weights\n");
    for c in &r.controllers {
        for t in &c.trials {
            let _ = writeln!(
                out,
                "\"{}\",{},{},{},{},{},{}",
                c.label.replace('"', "\"\""),
                t.generation,
                t.candidate,
                t.cost.queue,
                t.cost.speed,
                t.cost.waiting_vh,
                weights_text(&t.mixture)
            );
        }
    }
    out
}

fn final_csv(r: &AttackReport) -> String {
    let mut out = String::from("demand,kind,controller,queue,speed,waiting_vh,weights\n");
    for row in &r.final_rows {
        for (c, cost) in r.controllers.iter().zip(&row.cost) {
            let _ = writeln!(
                out,
                "\"{}\",{},\"{}\",{},{},{},{}",
                row.name.replace('"', "\"\""),
                row.kind,
                c.label.replace('"', "\"\""),
                cost.queue,
                cost.speed,
                cost.waiting_vh,
                weights_text(&row.mixture)
            );
        }
    }
    out
}

/// The largest weights of a mixture, e.g. "N_to_S 0.62, W_to_E 0.21, …".
fn top_weights(r: &AttackReport, row: &FinalRow) -> String {
    if row.mixture.len() != 1 {
        return format!("{} windows, see attack.json", row.mixture.len());
    }
    let mut w: Vec<(usize, f64)> = row.mixture[0].iter().copied().enumerate().collect();
    w.sort_by(|a, b| b.1.total_cmp(&a.1));
    w.iter().take(3).map(|(i, x)| format!("{} {x:.2}", r.groups[*i])).collect::<Vec<_>>().join(", ")
}

fn markdown(r: &AttackReport) -> String {
    let mut m = String::new();
    let b = &r.budget;
    let _ = writeln!(m, "# Attack over the demand simplex: {}\n", r.network);
    if b.name == "smoke" {
        let _ = writeln!(m, "The smoke budget checks that things run; its numbers are not results.\n");
    }
    if b.generations == 0 {
        let _ = write!(
            m,
            "No search (`--no-search`): the given mixtures beside the uniform mixture and the groups, ranked by {}, \
             {} s episodes.",
            r.objective.label(),
            b.horizon_s,
        );
    } else {
        let _ = write!(
            m,
            "Optimiser {:?}, maximising {}: {} generations × {} candidates of {} s per controller ({} search episodes), one mixture {}; \
             every candidate of a generation on the same seeds.",
            r.optimiser,
            r.objective.label(),
            b.generations,
            b.population,
            b.horizon_s,
            b.episodes(),
            if b.per_window { "per window" } else { "held over the episode" },
        );
    }
    let held_out =
        r.final_seed.map_or(String::new(), |f| format!(", the final stage's held-out seeds those of master seed {f}"));
    let _ = writeln!(
        m,
        " Final stage: {} rollout(s) of each demand below on held-out seeds shared by every controller. Master seed {}{held_out}.\n",
        b.final_rollouts,
        r.seed,
    );
    let labels: Vec<&str> = r.controllers.iter().map(|c| c.label.as_str()).collect();
    // The CB-WCE's and the given mixtures stand beside the search's worst find; a set of
    // finalists (a CB-WCE's costliest episodes) stands as the worst of it, as the search does.
    let estimators: Vec<&FinalRow> = r
        .final_rows
        .iter()
        .filter(|x| (x.kind == "estimator" || x.kind == "given") && x.finalist_of.is_none())
        .collect();
    let sets: Vec<(&str, usize)> = r
        .controllers
        .first()
        .map_or(Vec::new(), |c| c.estimator_worst.iter().map(|s| (s.of.as_str(), s.rows)).collect());
    let uniform = r.final_rows.iter().find(|x| x.kind == "uniform");
    let folders = Folders::of(&r.final_rows);
    let (o, what) = (r.objective, r.objective.name());
    let _ = writeln!(m, "## Worst cases\n\nRanked by {}.\n", o.label());
    let mut est_head: String = estimators.iter().map(|e| format!(" {}: {what} |", folders.shorten(&e.name))).collect();
    for (of, n) in &sets {
        let _ = write!(est_head, " worst of CB-WCE's {n} costliest episodes ({}): {what} |", folders.shorten(of));
    }
    let _ = writeln!(
        m,
        "| controller | worst mixture found: {what} | its largest weights | uniform mixture: {what} |{est_head} worst single group: {what} | found / group |"
    );
    let _ = writeln!(m, "|---|---|---|---|{}---|---|", "---|".repeat(estimators.len() + sets.len()));
    for (ci, c) in r.controllers.iter().enumerate() {
        let g = &r.final_rows[c.worst_group];
        let mut est: String = estimators.iter().map(|e| format!(" {:.2} |", o.of(&e.cost[ci]))).collect();
        for s in &c.estimator_worst {
            let _ = write!(est, " {:.2} (#{}) |", o.of(&r.final_rows[s.row].cost[ci]), s.pick);
        }
        let (found, weights, ratio) = match c.worst_found.map(|f| &r.final_rows[f]) {
            Some(f) => (
                format!("{:.2}", o.of(&f.cost[ci])),
                top_weights(r, f),
                format!("{:.2}", o.of(&f.cost[ci]) / o.of(&g.cost[ci]).max(1e-9)),
            ),
            None => ("no search".into(), "".into(), "".into()),
        };
        let _ = writeln!(
            m,
            "| {} | {found} | {weights} | {:.2} |{est} {:.2} ({}) | {ratio} |",
            c.label,
            uniform.map_or(f64::NAN, |u| o.of(&u.cost[ci])),
            o.of(&g.cost[ci]),
            g.name,
        );
    }
    let _ = write!(m, "{}", folders.legend());
    let _ = writeln!(m, "\n## Final stage: queue (vehicles) / speed (m/s) / waiting (vehicle-hours)\n");
    let _ = writeln!(m, "| demand | {} |", labels.join(" | "));
    let _ = writeln!(m, "|---|{}", "---|".repeat(labels.len()));
    for row in &r.final_rows {
        let cells: Vec<String> =
            row.cost.iter().map(|c| format!("{:.2} / {:.2} / {:.1}", c.queue, c.speed, c.waiting_vh)).collect();
        let _ = writeln!(m, "| {} | {} |", folders.shorten(&row.name), cells.join(" | "));
    }
    for f in &r.figures {
        let _ = writeln!(m, "\n![{}]({})", f.title, f.png);
    }
    if let Some(note) = &r.figures_note {
        let _ = writeln!(m, "\nNo figures: {note}");
    }
    m
}

/// The folders the report's rows were read from, each with the fewest last path components
/// that tell it from the others, so that table headers stay short (attack.json keeps the
/// names whole).
struct Folders {
    /// (as the rows' names write it, its short form), for the folders that rows name in
    /// parentheses and that a shorter form tells apart.
    short: Vec<(String, String)>,
}

impl Folders {
    fn of(rows: &[FinalRow]) -> Folders {
        let mut full: Vec<&str> = Vec::new();
        for row in rows {
            if let Some(s) = row.source.as_deref() {
                if !full.contains(&s) && row.name.contains(&format!("({s})")) {
                    full.push(s);
                }
            }
        }
        let parts: Vec<Vec<String>> = full
            .iter()
            .map(|f| {
                Path::new(f)
                    .components()
                    .filter_map(|c| match c {
                        std::path::Component::Normal(x) => Some(x.to_string_lossy().into_owned()),
                        _ => None,
                    })
                    .collect()
            })
            .collect();
        let tail = |p: &[String], n: usize| p[p.len().saturating_sub(n)..].join("/");
        let short = full
            .iter()
            .zip(&parts)
            .map(|(f, p)| {
                // The shortest tail no other folder ends in; the whole name where none is.
                let unique = (1..=p.len())
                    .find(|&n| parts.iter().zip(&full).all(|(q, g)| g == f || tail(q, n) != tail(p, n)))
                    .map(|n| tail(p, n));
                (f.to_string(), unique.unwrap_or_else(|| f.to_string()))
            })
            .filter(|(f, s)| f != s)
            .collect();
        Folders { short }
    }

    /// `text` with each "(folder)" in its short form; a set's name (a bare folder) likewise.
    fn shorten(&self, text: &str) -> String {
        if let Some((_, s)) = self.short.iter().find(|(f, _)| f == text) {
            return s.clone();
        }
        self.short.iter().fold(text.to_string(), |t, (f, s)| t.replace(&format!("({f})"), &format!("({s})")))
    }

    /// Where each short name points, under the table that uses them.
    fn legend(&self) -> String {
        if self.short.is_empty() {
            return String::new();
        }
        let items: Vec<String> = self.short.iter().map(|(f, s)| format!("`{s}` is `{f}`")).collect();
        format!("\nFolders: {}.\n", items.join("; "))
    }
}

fn figures(r: &AttackReport, dir: &Path) -> Result<Vec<crate::report::Figure>> {
    font().map_err(|e| anyhow!("{e}"))?;
    if r.controllers.iter().all(|c| c.trials.is_empty()) {
        // Nothing searched, nothing found: the tables say it all.
        return Ok(Vec::new());
    }
    let k = r.groups.len() as u32;
    let n = r.controllers.len() as u32;
    Ok(vec![
        figure(
            dir,
            "attack_worst_mixture",
            "the worst mixture found, per controller".into(),
            (200 + (30 + 12 * n) * k + LEGEND_W, 460),
            |a| mixture_bars(a, r),
            |a| mixture_bars(a, r),
        )?,
        figure(
            dir,
            "attack_search",
            format!("the search: {} per episode and best so far", r.objective.name()),
            (900 + LEGEND_W, 420),
            |a| search_curve(a, r),
            |a| search_curve(a, r),
        )?,
    ])
}

fn mixture_bars<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, r: &AttackReport) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let width = root.dim_in_pixel().0;
    let (plot, side) = root.split_horizontally(width.saturating_sub(LEGEND_W));
    let k = r.groups.len();
    let n = r.controllers.len().max(1);
    // A mixture that varies per window is shown as its mean over windows.
    let mean = |row: &FinalRow| -> Vec<f64> {
        let w = row.mixture.len().max(1) as f64;
        (0..k).map(|g| row.mixture.iter().map(|x| x[g]).sum::<f64>() / w).collect()
    };
    let caption = format!("worst mixture found ({})", r.network);
    let mut chart = group_slots_chart(&plot, &caption, k, 1.05, ("training group", "weight"))?;
    let palette = colours(n);
    for (ci, c) in r.controllers.iter().enumerate() {
        let Some(found) = c.worst_found else { continue };
        let w = mean(&r.final_rows[found]);
        chart
            .draw_series(w.iter().enumerate().map(|(g, v)| {
                let (x0, x1) = bar_span(g, ci, n);
                Rectangle::new([(x0, 0.0), (x1, *v)], palette[ci].mix(0.8).filled())
            }))
            .map_err(err)?;
    }
    legend(&side, r.controllers.iter().zip(&palette).map(|(c, p)| (c.label.as_str(), *p)))?;
    root.present().map_err(err)?;
    Ok(())
}

fn search_curve<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, r: &AttackReport) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let width = root.dim_in_pixel().0;
    let (plot, side) = root.split_horizontally(width.saturating_sub(LEGEND_W));
    let episodes = r.controllers.iter().map(|c| c.trials.len()).max().unwrap_or(1).max(2);
    let o = r.objective;
    let hi = r.controllers.iter().flat_map(|c| c.trials.iter().map(|t| o.of(&t.cost))).fold(0.0, f64::max) * 1.1 + 1e-3;
    let mut chart = ChartBuilder::on(&plot)
        .caption(format!("search ({:?}, {})", r.optimiser, r.network), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(1.0..episodes as f64, 0.0..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("search episode")
        .y_desc(o.label())
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    let palette = colours(r.controllers.len().max(1));
    for (ci, c) in r.controllers.iter().enumerate() {
        let colour = palette[ci];
        chart
            .draw_series(
                c.trials
                    .iter()
                    .enumerate()
                    .map(|(i, t)| Circle::new(((i + 1) as f64, o.of(&t.cost)), 3, colour.mix(0.5).filled())),
            )
            .map_err(err)?;
        let mut best = f64::NEG_INFINITY;
        let line: Vec<(f64, f64)> = c
            .trials
            .iter()
            .enumerate()
            .map(|(i, t)| {
                best = best.max(o.of(&t.cost));
                ((i + 1) as f64, best)
            })
            .collect();
        chart.draw_series(LineSeries::new(line, colour.stroke_width(2))).map_err(err)?;
    }
    legend(&side, r.controllers.iter().zip(&palette).map(|(c, p)| (c.label.as_str(), *p)))?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(name: &str, source: Option<&str>) -> FinalRow {
        FinalRow {
            name: name.into(),
            kind: "estimator",
            mixture: Vec::new(),
            cost: Vec::new(),
            finalist_of: None,
            source: source.map(str::to_string),
        }
    }

    #[test]
    fn folders_are_shortened_to_the_last_components_that_tell_them_apart() {
        let rows = [
            row("uniform mixture", None),
            row("CB-WCE mean mixture (/runs/a/phase2)", Some("/runs/a/phase2")),
            row("CB-WCE mean mixture (/runs/b/phase2)", Some("/runs/b/phase2")),
            row("CB-WCE costliest episode #1: episode 3 (/runs/b/phase2)", Some("/runs/b/phase2")),
            row("CB-WCE mean mixture (/runs/b/phase2-seed7)", Some("/runs/b/phase2-seed7")),
            // Named without its folder (host run's rows): nothing to shorten.
            row("CB-WCE mean mixture, Phase II", Some("/runs/c/phase2")),
            // A bare relative name is already as short as it gets.
            row("CB-WCE mean mixture (p3)", Some("p3")),
        ];
        let f = Folders::of(&rows);
        assert_eq!(f.shorten("CB-WCE mean mixture (/runs/a/phase2)"), "CB-WCE mean mixture (a/phase2)");
        assert_eq!(
            f.shorten("CB-WCE costliest episode #1: episode 3 (/runs/b/phase2)"),
            "CB-WCE costliest episode #1: episode 3 (b/phase2)"
        );
        // One folder's name is the start of another's: each keeps its own short form.
        assert_eq!(f.shorten("CB-WCE mean mixture (/runs/b/phase2-seed7)"), "CB-WCE mean mixture (phase2-seed7)");
        assert_eq!(f.shorten("/runs/b/phase2"), "b/phase2");
        assert_eq!(f.shorten("CB-WCE mean mixture (p3)"), "CB-WCE mean mixture (p3)");
        assert_eq!(f.shorten("uniform mixture"), "uniform mixture");
        let legend = f.legend();
        assert!(legend.contains("`a/phase2` is `/runs/a/phase2`"), "{legend}");
        assert!(legend.contains("`phase2-seed7` is `/runs/b/phase2-seed7`"), "{legend}");
        assert!(!legend.contains("/runs/c/phase2") && !legend.contains("`p3`"), "{legend}");
        // One folder alone is told apart by its last component.
        let one = Folders::of(&rows[1..2]);
        assert_eq!(one.shorten("CB-WCE mean mixture (/runs/a/phase2)"), "CB-WCE mean mixture (phase2)");
        assert!(Folders::of(&rows[..1]).legend().is_empty());
    }
}
