//! The aggregate's files: aggregate.json, aggregate.md, arms.csv, paired.csv and the figures,
//! each through a temporary file and a rename.
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::Path;

use super::stats::{Diff, Stat};
use super::{Aggregate, JSON, MARKDOWN};
use crate::checkpoint::write_text;

pub fn write(agg: &mut Aggregate, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    match super::figures::write(agg, out) {
        Ok(f) => agg.figures = f,
        Err(e) => agg.figures_note = Some(format!("{e:#}")),
    }
    write_text(&out.join(JSON), &(serde_json::to_string_pretty(agg)? + "\n"))?;
    write_text(&out.join("arms.csv"), &arms_csv(agg))?;
    write_text(&out.join("paired.csv"), &paired_csv(agg))?;
    write_text(&out.join(MARKDOWN), &markdown(agg))
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn scenario_name(s: &super::Scenario) -> String {
    format!("{} · {}", s.network, s.budget_name)
}

fn arms_csv(agg: &Aggregate) -> String {
    let mut out = String::from("scenario,arm,metric,group,seeds,mean,ci_lo,ci_hi\n");
    for s in &agg.scenarios {
        for a in &s.arms {
            let mut row = |metric: &str, group: &str, st: &Stat| {
                let _ = writeln!(
                    out,
                    "{},{},{metric},{},{},{},{},{}",
                    csv_field(&scenario_name(s)),
                    csv_field(&a.name),
                    csv_field(group),
                    st.n,
                    st.mean,
                    st.ci_lo,
                    st.ci_hi
                );
            };
            row("average_queue", "", &a.average_queue);
            row("worst_queue", "", &a.worst_queue);
            row("average_speed", "", &a.average_speed);
            row("worst_speed", "", &a.worst_speed);
            for g in &a.groups {
                row("queue", &g.name, &g.queue);
                row("speed", &g.name, &g.speed);
            }
        }
    }
    out
}

fn paired_csv(agg: &Aggregate) -> String {
    let mut out = String::from("scenario,a,b,metric,group,seeds,mean_diff,ci_lo,ci_hi,a_lower\n");
    for s in &agg.scenarios {
        for p in &s.paired {
            let mut row = |metric: &str, group: &str, d: &Diff| {
                let _ = writeln!(
                    out,
                    "{},{},{},{metric},{},{},{},{},{},{}",
                    csv_field(&scenario_name(s)),
                    csv_field(&p.a),
                    csv_field(&p.b),
                    csv_field(group),
                    d.stat.n,
                    d.stat.mean,
                    d.stat.ci_lo,
                    d.stat.ci_hi,
                    d.a_lower
                );
            };
            row("average_queue", "", &p.average_queue);
            row("worst_queue", "", &p.worst_queue);
            row("average_speed", "", &p.average_speed);
            row("worst_speed", "", &p.worst_speed);
            for g in &p.groups {
                row("queue", &g.name, &g.queue);
            }
        }
    }
    out
}

/// `12.3 [11.0, 13.5]`, or the mean alone for one seed.
fn stat(s: &Stat, digits: usize) -> String {
    if s.n < 2 {
        format!("{:.digits$}", s.mean)
    } else {
        format!("{:.digits$} [{:.digits$}, {:.digits$}]", s.mean, s.ci_lo, s.ci_hi)
    }
}

fn diff(d: &Diff, digits: usize) -> String {
    let mark = if d.excludes_zero() { " ✱" } else { "" };
    format!(
        "{:+.digits$}{}{mark}",
        d.stat.mean,
        if d.stat.n < 2 { String::new() } else { format!(" [{:+.digits$}, {:+.digits$}]", d.stat.ci_lo, d.stat.ci_hi) }
    )
}

fn markdown(agg: &Aggregate) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "# Results over seeds\n");
    let _ = writeln!(
        m,
        "Mean over seeds with its 95 % confidence interval [low, high]: {} ({} resamples, bootstrap seed {}). \
         Queue in vehicles (lower is better), speed in m/s (higher is better); \"worst\" is the worst group of each \
         seed, averaged over seeds. One seed gives no interval.\n",
        agg.method, agg.resamples, agg.bootstrap_seed
    );
    for (k, s) in agg.scenarios.iter().enumerate() {
        let _ = writeln!(m, "## {} ({} groups)\n", scenario_name(s), s.groups.len());
        if s.budget_name == "smoke" {
            let _ = writeln!(m, "The smoke budget checks that things run; its numbers are not results.\n");
        }
        let _ = writeln!(m, "| arm | seeds | average queue | worst queue | average speed | worst speed |");
        let _ = writeln!(m, "|---|---|---|---|---|---|");
        for a in &s.arms {
            let seeds: Vec<String> = a.seeds.iter().map(u64::to_string).collect();
            let _ = writeln!(
                m,
                "| {} | {} ({}) | {} | {} | {} | {} |",
                a.name,
                a.seeds.len(),
                seeds.join(", "),
                stat(&a.average_queue, 2),
                stat(&a.worst_queue, 2),
                stat(&a.average_speed, 3),
                stat(&a.worst_speed, 3)
            );
        }
        let _ = writeln!(m, "\n### Queue per group\n");
        let header: Vec<&str> = s.arms.iter().map(|a| a.name.as_str()).collect();
        let _ = writeln!(m, "| group | {} |", header.join(" | "));
        let _ = writeln!(m, "|---|{}", "---|".repeat(header.len()));
        for (g, name) in s.groups.iter().enumerate() {
            let cells: Vec<String> = s.arms.iter().map(|a| stat(&a.groups[g].queue, 2)).collect();
            let unseen = if s.unseen.get(g) == Some(&true) { " (unseen)" } else { "" };
            let _ = writeln!(m, "| {} {name}{unseen} | {} |", g + 1, cells.join(" | "));
        }
        if !s.paired.is_empty() {
            let _ = writeln!(m, "\n### Paired differences, A − B on the seeds both have\n");
            let _ = writeln!(
                m,
                "Negative queue differences favour A. ✱: the interval leaves out 0. \"A lower\": in how many seeds A's \
                 average queue was below B's.\n"
            );
            let _ =
                writeln!(m, "| A − B | seeds | average queue | worst queue | average speed | worst speed | A lower |");
            let _ = writeln!(m, "|---|---|---|---|---|---|---|");
            for p in &s.paired {
                let _ = writeln!(
                    m,
                    "| {} − {} | {} | {} | {} | {} | {} | {}/{} |",
                    p.a,
                    p.b,
                    p.seeds.len(),
                    diff(&p.average_queue, 2),
                    diff(&p.worst_queue, 2),
                    diff(&p.average_speed, 3),
                    diff(&p.worst_speed, 3),
                    p.average_queue.a_lower,
                    p.seeds.len()
                );
            }
        }
        let figs: Vec<&crate::report::Figure> =
            agg.figures.iter().filter(|f| f.png.starts_with(&format!("plots/s{}_", k + 1))).collect();
        if !figs.is_empty() {
            let _ = writeln!(m);
            for f in figs {
                let _ = writeln!(m, "![{}]({})", f.title, f.png);
            }
        }
        let _ = writeln!(m);
    }
    if let Some(note) = &agg.figures_note {
        let _ = writeln!(m, "No figures: {note}\n");
    }
    if !agg.missing.is_empty() {
        let _ = writeln!(m, "## Jobs without a result ({})\n", agg.missing.len());
        for x in &agg.missing {
            let _ = writeln!(m, "- {}: {} — {}", x.job, x.state, x.reason);
        }
        let _ = writeln!(m);
    }
    m
}
