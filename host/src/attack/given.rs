//! Mixtures an attack measures in its final stage beside its search's finalists: written on
//! the command line (`--mixture`), or the worst mixtures an earlier attack found
//! (`--mixture-from`), so a worst case found for one controller, or under one seed, can be
//! measured on others.
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::path::Path;

use super::{Mixture, SCHEMA};

/// A mixture for the final stage: its row's name, kind (`estimator` or `given`) and weights.
#[derive(Debug, Clone, PartialEq)]
pub struct GivenMixture {
    pub name: String,
    pub kind: &'static str,
    pub mixture: Mixture,
    /// The set of finalists this row is one of (a CB-WCE's costliest episodes): the report
    /// gives each controller the worst of the set, as it gives the worst of a search's.
    pub finalist_of: Option<String>,
    /// The folder it was read from (a phase folder, an earlier attack), as its name writes
    /// it: the report shortens it where the folders are told apart by their last components.
    pub source: Option<String>,
}

impl GivenMixture {
    /// A mixture read from a CB-WCE's phase folder.
    pub fn estimator(name: String, weights: Vec<f64>, dir: &Path) -> GivenMixture {
        let source = Some(dir.display().to_string());
        GivenMixture { name, kind: "estimator", mixture: vec![weights], finalist_of: None, source }
    }

    /// One of a CB-WCE's costliest episodes: the weights its windows ran, one set per window;
    /// `set` is the folder it was read from.
    pub fn estimator_finalist(name: String, set: String, schedule: Mixture) -> GivenMixture {
        GivenMixture { name, kind: "estimator", mixture: schedule, source: Some(set.clone()), finalist_of: Some(set) }
    }

    /// Refuses what is not a mixture this attack can run: a point of the simplex of `k`
    /// groups in each window, one window or as many as the attack's episodes have.
    pub fn check(&self, k: usize, windows: usize) -> Result<()> {
        if self.mixture.is_empty() || (self.mixture.len() != 1 && self.mixture.len() != windows) {
            bail!(
                "{}: {} windows of weights, but this attack's episodes have {windows} (give one mixture, or one per window)",
                self.name,
                self.mixture.len()
            );
        }
        for w in &self.mixture {
            if w.len() != k
                || (w.iter().sum::<f64>() - 1.0).abs() > 1e-6
                || w.iter().any(|x| !x.is_finite() || *x < 0.0)
            {
                bail!(
                    "{}: {} weights summing to {}, not a point of the {k}-group simplex",
                    self.name,
                    w.len(),
                    w.iter().sum::<f64>()
                );
            }
        }
        Ok(())
    }
}

/// `--mixture [NAME=]SPEC`. SPEC lists the weights of the training groups in their order
/// (`0.5,0.5,0,…`), or by name (`E_to_W:1,W_to_E:1`, the others 0); `|` separates windows.
/// Weights are non-negative and scaled to sum to 1 in each window.
pub fn parse(arg: &str, groups: &[String]) -> Result<GivenMixture> {
    let ctx = || format!("--mixture {arg:?}");
    let (name, spec) = match arg.split_once('=') {
        Some((n, s)) if !n.trim().is_empty() => (n.trim().to_string(), s),
        Some((_, s)) => (s.trim().to_string(), s),
        None => (arg.trim().to_string(), arg),
    };
    let mixture = spec.split('|').map(|w| window(w, groups)).collect::<Result<Mixture>>().with_context(ctx)?;
    Ok(GivenMixture { name, kind: "given", mixture, finalist_of: None, source: None })
}

fn window(text: &str, groups: &[String]) -> Result<Vec<f64>> {
    let items: Vec<&str> = text.split(',').map(str::trim).collect();
    let number = |s: &str| -> Result<f64> {
        let x: f64 = s.parse().with_context(|| format!("{s:?} is not a number"))?;
        if !x.is_finite() || x < 0.0 {
            bail!("weight {s} is not a non-negative number");
        }
        Ok(x)
    };
    let mut w = vec![0.0; groups.len()];
    if items.iter().any(|s| s.contains(':')) {
        for item in &items {
            let Some((g, x)) = item.rsplit_once(':') else {
                bail!("{item:?}: write every weight as GROUP:WEIGHT, or none (then all {} in order)", groups.len());
            };
            let Some(i) = groups.iter().position(|n| n == g.trim()) else {
                bail!("{:?} is not a training group of this network ({})", g.trim(), groups.join(", "));
            };
            w[i] += number(x.trim())?;
        }
    } else {
        if items.len() != groups.len() {
            bail!("{} weights for {} training groups ({})", items.len(), groups.len(), groups.join(", "));
        }
        for (slot, s) in w.iter_mut().zip(&items) {
            *slot = number(s)?;
        }
    }
    let sum: f64 = w.iter().sum();
    if sum <= 0.0 {
        bail!("the weights sum to 0");
    }
    Ok(w.into_iter().map(|x| x / sum).collect())
}

/// What `--mixture-from` reads of an attack.json.
#[derive(Deserialize)]
struct Found {
    schema: String,
    network: String,
    groups: Vec<String>,
    controllers: Vec<FoundController>,
    final_rows: Vec<FoundRow>,
}

#[derive(Deserialize)]
struct FoundController {
    label: String,
    worst_found: Option<usize>,
}

#[derive(Deserialize)]
struct FoundRow {
    mixture: Mixture,
}

/// `--mixture-from DIR`: the worst mixture found for each controller by the attack written in
/// DIR (its attack.json), which must have searched the same training groups.
pub fn worst_found_in(dir: &Path, groups: &[String]) -> Result<Vec<GivenMixture>> {
    let path = dir.join("attack.json");
    let ctx = || format!("--mixture-from {}", dir.display());
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display())).with_context(ctx)?;
    let found: Found = serde_json::from_str(&text)
        .with_context(|| format!("{}: not an attack's report", path.display()))
        .with_context(ctx)?;
    if found.schema != SCHEMA {
        bail!("--mixture-from {}: schema {:?}, this build reads {SCHEMA:?}", dir.display(), found.schema);
    }
    if found.groups != groups {
        bail!(
            "--mixture-from {}: that attack mixed the training groups of network {} ({}), not this network's ({})",
            dir.display(),
            found.network,
            found.groups.join(", "),
            groups.join(", ")
        );
    }
    let mut out: Vec<GivenMixture> = Vec::new();
    for c in &found.controllers {
        let Some(row) = c.worst_found else { continue };
        let Some(r) = found.final_rows.get(row) else {
            bail!("--mixture-from {}: `{}`'s worst row {row} is not in its final stage", dir.display(), c.label);
        };
        let name = format!("worst found for {} ({})", c.label, dir.display());
        // Controllers of one attack can share a worst case: one row.
        match out.iter_mut().find(|g| g.mixture == r.mixture) {
            Some(g) => g.name = format!("{}, {name}", g.name),
            None => out.push(GivenMixture {
                name,
                kind: "given",
                mixture: r.mixture.clone(),
                finalist_of: None,
                source: Some(dir.display().to_string()),
            }),
        }
    }
    if out.is_empty() {
        bail!(
            "--mixture-from {}: that attack searched nothing (--no-search), so it found no worst mixture",
            dir.display()
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn groups() -> Vec<String> {
        ["a", "b", "c"].iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn weights_in_order_or_by_name_are_scaled_onto_the_simplex() {
        let m = parse("half=1,1,0", &groups()).unwrap();
        assert_eq!((m.name.as_str(), m.kind), ("half", "given"));
        assert_eq!(m.mixture, vec![vec![0.5, 0.5, 0.0]]);
        // Unnamed: the spec names the row; by name, the others are 0; repeated names add.
        let m = parse("c:3, a:1", &groups()).unwrap();
        assert_eq!(m.name, "c:3, a:1");
        assert_eq!(m.mixture, vec![vec![0.25, 0.0, 0.75]]);
        assert_eq!(parse("b:1,b:1", &groups()).unwrap().mixture, vec![vec![0.0, 1.0, 0.0]]);
        // One mixture per window.
        let m = parse("w=1,0,0|0,0,2", &groups()).unwrap();
        assert_eq!(m.mixture, vec![vec![1.0, 0.0, 0.0], vec![0.0, 0.0, 1.0]]);
        assert!(m.check(3, 2).is_ok());
        let e = m.check(3, 6).unwrap_err().to_string();
        assert!(e.contains("2 windows of weights, but this attack's episodes have 6"), "{e}");
        assert!(m.check(3, 1).is_err());
    }

    #[test]
    fn what_is_not_a_mixture_is_refused_with_its_reason() {
        let err = |s: &str| format!("{:#}", parse(s, &groups()).unwrap_err());
        assert!(err("1,1").contains("2 weights for 3 training groups (a, b, c)"), "{}", err("1,1"));
        assert!(err("d:1").contains("\"d\" is not a training group of this network (a, b, c)"));
        assert!(err("a:1,0.5").contains("write every weight as GROUP:WEIGHT"));
        assert!(err("1,-1,1").contains("weight -1 is not a non-negative number"));
        assert!(err("x=1,y,0").contains("\"y\" is not a number"));
        assert!(err("0,0,0").contains("sum to 0"));
        assert!(err("1,0,NaN").contains("not a non-negative number"));
        assert!(err("1,0,0|").starts_with("--mixture \"1,0,0|\""));
        // A mixture from a file is checked the same way.
        let off = GivenMixture::estimator("e".into(), vec![0.5, 0.6, 0.0], Path::new("p"));
        assert!(off.check(3, 1).unwrap_err().to_string().contains("summing to 1.1"));
    }

    fn attack_json(dir: &Path, groups: &[&str], worst: &[Option<usize>]) {
        let controllers: Vec<serde_json::Value> = worst
            .iter()
            .enumerate()
            .map(|(i, w)| serde_json::json!({"label": format!("c{i}"), "worst_found": w}))
            .collect();
        let rows = serde_json::json!([
            {"name": "x", "mixture": [[0.2, 0.8]]},
            {"name": "y", "mixture": [[1.0, 0.0], [0.0, 1.0]]},
        ]);
        let v = serde_json::json!({"schema": SCHEMA, "network": "n", "groups": groups,
            "controllers": controllers, "final_rows": rows});
        std::fs::write(dir.join("attack.json"), v.to_string()).unwrap();
    }

    #[test]
    fn an_earlier_attack_gives_each_controllers_worst_find_once() {
        let dir = tempfile::tempdir().unwrap();
        let g: Vec<String> = vec!["a".into(), "b".into()];
        attack_json(dir.path(), &["a", "b"], &[Some(1), None, Some(0), Some(1)]);
        let m = worst_found_in(dir.path(), &g).unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].mixture, vec![vec![1.0, 0.0], vec![0.0, 1.0]]);
        let d = dir.path().display();
        assert_eq!(m[0].name, format!("worst found for c0 ({d}), worst found for c3 ({d})"));
        assert_eq!(
            (m[1].name.clone(), m[1].mixture.clone()),
            (format!("worst found for c2 ({d})"), vec![vec![0.2, 0.8]])
        );

        let err = |g: &[String]| format!("{:#}", worst_found_in(dir.path(), g).unwrap_err());
        attack_json(dir.path(), &["a", "c"], &[Some(0)]);
        assert!(err(&g).contains("network n (a, c), not this network's (a, b)"), "{}", err(&g));
        attack_json(dir.path(), &["a", "b"], &[None]);
        assert!(err(&g).contains("searched nothing"));
        attack_json(dir.path(), &["a", "b"], &[Some(5)]);
        assert!(err(&g).contains("`c0`'s worst row 5 is not in its final stage"));
        std::fs::write(dir.path().join("attack.json"), "{}").unwrap();
        assert!(err(&g).contains("not an attack's report"));
        let empty = tempfile::tempdir().unwrap();
        let e = format!("{:#}", worst_found_in(empty.path(), &g).unwrap_err());
        assert!(e.starts_with(&format!("--mixture-from {}: reading", empty.path().display())), "{e}");
    }
}
