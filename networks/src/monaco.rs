//! The paper's Monaco network (environment.md §2, §3.3–3.4): 28 signal programs over 30
//! junctions of a MoST sub-network, each with its own phase set.
//!
//! The files are GPLv3-derived data and are not part of the project: `networks/monaco/fetch.sh`
//! downloads them into `<data dir>/monaco` (default `~/.cache/drmarl/data`, `$DRMARL_DATA_DIR`
//! moves it). The network goes through the same import as any `.net.xml`; the authors'
//! `controllers.csv` then gives each agent its action set and neighbour list (their hand-made,
//! asymmetric map is kept as given), and checks that the import found the same 28 programs.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::directional::GROUP_NAMES;
use crate::import::{import, real_network_settings, ImportConfig};
use crate::{BuildContext, DemandGroup, Layout, NetworkEntry, NetworkError, Scenario, SignalSpec};

/// Files the scenario needs inside the Monaco folder.
pub const NET_FILE: &str = "most.net.xml";
pub const CONTROLLERS: &str = "controllers.csv";
pub const DEMAND_DIR: &str = "demand";

/// One row of `controllers.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    pub id: String,
    pub phase_key: String,
    pub phases: Vec<String>,
    pub neighbours: Vec<String>,
    /// Incoming lanes in observation order (environment.md Appendix A).
    pub incoming_lanes: Vec<String>,
}

/// The Monaco folder under a data directory.
pub fn data_folder(data_dir: &Path) -> PathBuf {
    data_dir.join("monaco")
}

fn missing(dir: &Path, what: &str) -> NetworkError {
    NetworkError::Data(format!(
        "Monaco data not found: {} is missing {what}. Download it with networks/monaco/fetch.sh {} \
         (or point $DRMARL_DATA_DIR at a folder holding monaco/)",
        dir.display(),
        dir.parent().map_or_else(|| dir.display().to_string(), |p| p.display().to_string())
    ))
}

/// Reads `controllers.csv` (header `controller,phase_key,n_actions,phases,neighbors,incoming_lanes`).
pub fn read_controllers(path: &Path) -> Result<Vec<Controller>, NetworkError> {
    let bad = |line: u64, msg: String| NetworkError::Demand { path: path.to_path_buf(), line, msg };
    let mut reader =
        csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(path).map_err(|e| bad(0, e.to_string()))?;
    let headers = reader.headers().map_err(|e| bad(1, e.to_string()))?.clone();
    let expected = ["controller", "phase_key", "n_actions", "phases", "neighbors", "incoming_lanes"];
    if headers.iter().collect::<Vec<_>>() != expected {
        return Err(bad(
            1,
            format!("header is {:?}, expected {}", headers.iter().collect::<Vec<_>>(), expected.join(",")),
        ));
    }
    let mut out = Vec::new();
    for (i, rec) in reader.records().enumerate() {
        let line = i as u64 + 2;
        let rec = rec.map_err(|e| bad(line, e.to_string()))?;
        let field = |k: usize| rec.get(k).unwrap_or("").to_string();
        let words = |k: usize| field(k).split_whitespace().map(str::to_string).collect::<Vec<_>>();
        let phases = words(3);
        let n: usize = field(2).parse().map_err(|_| bad(line, format!("n_actions {:?} is not a count", field(2))))?;
        if n != phases.len() || n == 0 {
            return Err(bad(line, format!("n_actions is {n} but {} phases are listed", phases.len())));
        }
        out.push(Controller {
            id: field(0),
            phase_key: field(1),
            phases,
            neighbours: words(4),
            incoming_lanes: words(5),
        });
    }
    Ok(out)
}

/// The Monaco scenario from the folder `dir` (holding most.net.xml, controllers.csv, demand/).
pub fn build_from(dir: &Path) -> Result<Scenario, NetworkError> {
    let net_file = dir.join(NET_FILE);
    for (path, what) in
        [(&net_file, NET_FILE), (&dir.join(CONTROLLERS), CONTROLLERS), (&dir.join(DEMAND_DIR), "demand/")]
    {
        if !path.exists() {
            return Err(missing(dir, what));
        }
    }
    let imp = import(&net_file, &ImportConfig::default())?;
    let controllers = read_controllers(&dir.join(CONTROLLERS))?;
    let links: BTreeMap<&str, usize> = imp.signals.iter().map(|s| (s.id.as_str(), s.links)).collect();
    let data_err = |msg: String| NetworkError::Data(format!("{}: {msg}", dir.join(CONTROLLERS).display()));
    let mut signals = Vec::new();
    for c in &controllers {
        let n_links = *links
            .get(c.id.as_str())
            .ok_or_else(|| data_err(format!("controller {} is not a traffic light of {NET_FILE}", c.id)))?;
        if let Some(p) = c.phases.iter().find(|p| p.len() != n_links) {
            return Err(data_err(format!("phase {p:?} of controller {} does not match its {n_links} links", c.id)));
        }
        signals.push(SignalSpec {
            id: c.id.clone(),
            phases: c.phases.clone(),
            neighbours: c.neighbours.clone(),
            grid_pos: None,
            idle_links: imp.signals.iter().find(|s| s.id == c.id).map(|s| s.idle_links.clone()).unwrap_or_default(),
        });
    }
    if let Some(s) = imp.signals.iter().find(|s| !controllers.iter().any(|c| c.id == s.id)) {
        return Err(data_err(format!("traffic light {} of {NET_FILE} has no row", s.id)));
    }
    let (observation, reward, vehicle_type, time_to_teleport) = real_network_settings();
    let mut scenario = Scenario {
        name: "monaco".into(),
        net_file,
        layout: Layout::General,
        signals,
        left_alone: imp.left_alone,
        signal_programs: None,
        observation,
        reward,
        vehicle_type,
        time_to_teleport,
        training_groups: GROUP_NAMES
            .iter()
            .map(|n| DemandGroup { name: n.to_string(), ..Default::default() })
            .collect(),
        unseen_groups: Vec::new(),
        dropped_groups: Vec::new(),
        import_notes: Vec::new(),
        demand_left_out: Vec::new(),
    };
    scenario.load_demand_dir(&dir.join(DEMAND_DIR))?;
    Ok(scenario)
}

/// The Monaco scenario from the data directory of `ctx`.
pub fn build(ctx: &BuildContext) -> Result<Scenario, NetworkError> {
    build_from(&data_folder(&ctx.data_dir))
}

inventory::submit! {
    NetworkEntry {
        name: "monaco",
        description: "the paper's Monaco network (28 signal programs, 2-6 phases each; data fetched by networks/monaco/fetch.sh)",
        build,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_data_names_the_folder_and_the_fix() {
        let dir = tempfile::tempdir().unwrap();
        let err = build_from(&dir.path().join("monaco")).unwrap_err().to_string();
        assert!(err.contains("missing most.net.xml") && err.contains("fetch.sh"), "{err}");
    }

    #[test]
    fn controller_rows_are_checked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.csv");
        std::fs::write(
            &p,
            "controller,phase_key,n_actions,phases,neighbors,incoming_lanes\na,2.0,2,Gr rG,b c,x_0 y_1\n",
        )
        .unwrap();
        let c = read_controllers(&p).unwrap();
        assert_eq!(c[0].phases, ["Gr", "rG"]);
        assert_eq!(c[0].neighbours, ["b", "c"]);
        assert_eq!(c[0].incoming_lanes, ["x_0", "y_1"]);
        std::fs::write(&p, "controller,phase_key,n_actions,phases,neighbors,incoming_lanes\na,2.0,3,Gr rG,b,x_0\n")
            .unwrap();
        assert!(read_controllers(&p).unwrap_err().to_string().contains("n_actions is 3 but 2 phases"));
    }
}
