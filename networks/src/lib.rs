//! Scenario definitions: which SUMO network, which signals act as agents with which phases and
//! neighbours, how observations and rewards are measured there, and which demand groups drive it.
//!
//! Built-in networks register themselves in an [`inventory`] registry ([`NetworkEntry`]), so the
//! host finds `--network grid5x5` without a hand-kept list; a new network is one `submit!` away.
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

pub mod demand;
pub mod directional;
pub mod geo;
pub mod grid5x5;
pub mod import;
pub mod monaco;
pub mod net_file;
pub mod places;
pub mod route_file;
pub mod signal_programs;
pub mod topology;

pub use demand::{DemandGroup, EdgeName, OdRate};

/// Errors while building a scenario.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    #[error("{path}: {cause}")]
    Io { path: PathBuf, cause: std::io::Error },
    #[error("netconvert failed on {config}: {message}")]
    Netconvert { config: PathBuf, message: String },
    /// `line` 0: the file as a whole.
    #[error("{path}{}: {msg}", at_line(*line))]
    Demand { path: PathBuf, line: u64, msg: String },
    /// A demand file whose vehicles are none of them cars (bicycles, pedestrians only).
    #[error("{path}: {}", no_cars(why))]
    NoCars { path: PathBuf, why: String },
    #[error("demand directory {dir}: {msg}")]
    DemandDir { dir: PathBuf, msg: String },
    #[error("unknown network {name:?}; built-in networks: {known}, or the path of a SUMO .net.xml file")]
    Unknown { name: String, known: String },
    #[error(transparent)]
    Import(#[from] import::ImportError),
    #[error("{0}")]
    Data(String),
}

/// Why a demand file is no group: it has no cars, with what it has instead (`why`, may be empty).
pub fn no_cars(why: &str) -> String {
    if why.is_empty() {
        "no vehicles, trips or flows of cars".into()
    } else {
        format!("no vehicles, trips or flows of cars: {why}")
    }
}

fn at_line(line: u64) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(", line {line}")
    }
}

/// How per-lane observations are measured and normalised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationConfig {
    /// Vehicles count toward wave and queue when within this many metres of the stop line;
    /// `None` counts the whole lane.
    pub zone_m: Option<f64>,
    /// Whether agents observe the lead vehicle's waiting time (the grid does, Monaco does not).
    pub wait: bool,
    /// `cumulative` (accumulated waiting time of the lead vehicle, the paper's "cumulative
    /// delay") or `current` (seconds since it last moved).
    pub wait_kind: WaitMetric,
    /// How far back (s) SUMO accumulates waiting time (`--waiting-time-memory`); SUMO's default
    /// is 100 s, so a vehicle's cumulative wait counts its halts of the last 100 s.
    pub wait_memory_s: f64,
    pub wave_norm: f64,
    pub wave_clip: f64,
    pub wait_norm: f64,
    pub wait_clip: f64,
    /// A vehicle slower than this (m/s) counts as halting; SUMO's lane definition is 0.1.
    pub halt_speed: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WaitMetric {
    Cumulative,
    Current,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        ObservationConfig {
            zone_m: Some(50.0),
            wait: true,
            wait_kind: WaitMetric::Cumulative,
            wait_memory_s: 100.0,
            wave_norm: 5.0,
            wave_clip: 2.0,
            wait_norm: 100.0,
            wait_clip: 2.0,
            halt_speed: 0.1,
        }
    }
}

/// The local reward r_i = −Σ_l (min(queue_l, cap) + wait_coef · wait_l).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    pub wait_coef: f64,
    /// Per-lane cap on the queue term (Monaco: 10); `None` leaves it uncapped.
    pub queue_cap: Option<f64>,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig { wait_coef: 0.2, queue_cap: None }
    }
}

/// The vehicle type every inserted vehicle uses (derived from SUMO's default passenger car).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleTypeSpec {
    pub id: String,
    pub length: f64,
    pub accel: f64,
    pub decel: f64,
    pub speed_dev: Option<f64>,
}

/// A signal that becomes an agent.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSpec {
    /// The SUMO traffic-light id.
    pub id: String,
    /// The action set as SUMO state strings, one per action; their length is the light's number
    /// of controlled links.
    pub phases: Vec<String>,
    /// Neighbour signal ids, in the order agents see them.
    pub neighbours: Vec<String>,
    /// (row, column) when the network is a grid; row 0 is the south row.
    pub grid_pos: Option<(u32, u32)>,
    /// Link indices no vehicle of drmarl's can use: a pedestrian crossing's, or one from a lane
    /// that admits no passenger cars (bike, bus or tram lanes; every vehicle here is a car).
    /// Left out of the agent's lanes and of its plugins' state strings.
    pub idle_links: Vec<usize>,
}

/// Shape of the network, for estimators that read it as an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    Grid { rows: u32, cols: u32 },
    General,
}

/// Everything the host needs to turn a SUMO network into an environment.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub net_file: PathBuf,
    pub layout: Layout,
    /// Agents in their stable order.
    pub signals: Vec<SignalSpec>,
    /// Signal programs of the network that are not agents, with the reason (they run their own
    /// program).
    pub left_alone: Vec<(String, String)>,
    /// Programs a SUMO configuration's additional files add to the network's lights, given to
    /// every SUMO the scenario starts.
    pub signal_programs: Option<signal_programs::SignalPrograms>,
    pub observation: ObservationConfig,
    pub reward: RewardConfig,
    pub vehicle_type: VehicleTypeSpec,
    /// SUMO's `--time-to-teleport` (s).
    pub time_to_teleport: f64,
    /// The K training groups, in the order windows use them (paper group 1..K).
    pub training_groups: Vec<DemandGroup>,
    /// Groups seen only at evaluation (the paper's group 12).
    pub unseen_groups: Vec<DemandGroup>,
    /// Generated demand groups the network cannot carry, left out with the reason (an
    /// imported one-way network has no S_to_N, say).
    pub dropped_groups: Vec<(String, String)>,
    /// What an import chose that the user may want to change: how generated demand chose its
    /// entries and exits, where the network needed something other than the fringe rules (a
    /// closed network's boundary); agents the neighbour rule left without neighbours.
    pub import_notes: Vec<String>,
    /// What the route files of `--demand-dir` hold that their groups leave out (vehicles of
    /// classes other than cars), per group: (group, description).
    pub demand_left_out: Vec<(String, String)>,
}

/// The environment settings a user may override with `--env-config` (TOML with the tables
/// `[observation]` and `[reward]`; omitted fields keep the network's values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    pub observation: ObservationConfig,
    pub reward: RewardConfig,
}

impl Scenario {
    /// The scenario's current settings as an [`EnvConfig`].
    pub fn env_config(&self) -> EnvConfig {
        EnvConfig { observation: self.observation.clone(), reward: self.reward.clone() }
    }

    /// Applies TOML overrides to the observation and reward settings; fields not given keep
    /// their values, unknown fields are errors.
    pub fn apply_env_config(&mut self, text: &str) -> Result<(), String> {
        fn merge(base: &mut toml::Value, over: toml::Value) {
            match (base, over) {
                (toml::Value::Table(b), toml::Value::Table(o)) => {
                    for (k, v) in o {
                        match b.get_mut(&k) {
                            Some(slot) => merge(slot, v),
                            None => {
                                b.insert(k, v);
                            }
                        }
                    }
                }
                (slot, v) => *slot = v,
            }
        }
        let over: toml::Value = toml::from_str(text).map_err(|e| e.message().to_string())?;
        let mut base = toml::Value::try_from(self.env_config()).map_err(|e| e.to_string())?;
        merge(&mut base, over);
        let cfg: EnvConfig = base.try_into().map_err(|e: toml::de::Error| e.message().to_string())?;
        let o = &cfg.observation;
        let positive = [o.wave_norm, o.wave_clip, o.wait_norm, o.wait_clip, o.halt_speed, o.wait_memory_s];
        let bad = |v: f64| !v.is_finite() || v <= 0.0;
        if positive.iter().any(|v| bad(*v)) || o.zone_m.is_some_and(bad) {
            return Err("norms, clips, halt_speed, wait_memory_s and zone_m must be positive".into());
        }
        let r = &cfg.reward;
        if !r.wait_coef.is_finite() || r.wait_coef < 0.0 {
            return Err(format!("reward.wait_coef = {} must be a finite number >= 0", r.wait_coef));
        }
        if r.queue_cap.is_some_and(bad) {
            return Err("reward.queue_cap must be a positive finite number".into());
        }
        self.observation = cfg.observation;
        self.reward = cfg.reward;
        Ok(())
    }

    /// Training groups followed by unseen groups: the evaluation set.
    pub fn evaluation_groups(&self) -> impl Iterator<Item = &DemandGroup> {
        self.training_groups.iter().chain(self.unseen_groups.iter())
    }

    /// Replaces the demand groups with the files of `dir`: CSVs of constant rates and SUMO route
    /// files (`<name>.rou.xml`, `<name>.trips.xml`: rates per window, [`route_file`]). The
    /// training groups are those a `groups.toml` names (in that order, [`DEMAND_MANIFEST`]),
    /// else one per training group name of the scenario (the authors' layout), else, when the
    /// folder has none of those names, every file, sorted by name; every other file is an unseen
    /// group.
    pub fn load_demand_dir(&mut self, dir: &Path) -> Result<(), NetworkError> {
        let bad = |msg: String| NetworkError::DemandDir { dir: dir.to_path_buf(), msg };
        let entries = std::fs::read_dir(dir).map_err(|e| bad(e.to_string()))?;
        let mut files: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        files.sort();
        // Vehicle types the folder's additional files define hold for its route files, as
        // for SUMO given them with `-a` (a configuration names its own).
        let mut types = route_file::VehicleTypes::builtin();
        let mut places = route_file::Places::of_network(&self.net_file);
        let additional: Vec<PathBuf> = files.iter().filter(|p| route_file::is_additional(p)).cloned().collect();
        for p in &additional {
            types.read_file(p)?;
            places.read_tazs(p)?;
        }
        files.retain(|p| route_file::group_name(p).is_some());
        // Route files a .sumocfg of the folder names belong to that group, not to one of their own.
        let mut named = Vec::new();
        for p in files.iter().filter(|p| p.extension().is_some_and(|x| x == "sumocfg")) {
            named.extend(route_file::sumocfg_route_files(p)?.iter().filter_map(|f| f.canonicalize().ok()));
        }
        files.retain(|p| !p.canonicalize().is_ok_and(|c| named.contains(&c)));
        // Vehicles in an additional file no configuration names would, for SUMO given the file
        // with -a, join every run: no group of their own. They are left out, and said so.
        let mut dropped = Vec::new();
        for p in &additional {
            if !p.canonicalize().is_ok_and(|c| named.contains(&c)) && route_file::holds_vehicles(p)? {
                let name = p.file_name().unwrap_or_default().to_string_lossy().into_owned();
                let rename = name.replace(".add.xml", ".rou.xml").replace(".taz.xml", ".rou.xml");
                dropped.push((
                    name,
                    format!(
                        "its vehicles are not read: an additional file gives the folder's route files their \
                         vehicle types and zones; rename it {rename} to make its vehicles a group, or name it \
                         among a .sumocfg's additional files"
                    ),
                ));
            }
        }
        let stem = |p: &PathBuf| route_file::group_name(p).unwrap_or_default();
        for (i, p) in files.iter().enumerate() {
            if let Some(q) = files[..i].iter().find(|q| stem(q) == stem(p)) {
                return Err(bad(format!("{} and {} are both group {:?}", q.display(), p.display(), stem(p))));
            }
        }
        let mut left_out = Vec::new();
        let mut read = |p: &Path| -> Result<DemandGroup, NetworkError> {
            let (group, left) = if p.extension().is_some_and(|x| x == "csv") {
                (DemandGroup::read_csv(p)?, route_file::LeftOut::default())
            } else if p.extension().is_some_and(|x| x == "sumocfg") {
                route_file::read_sumocfg(p, &places)?
            } else {
                route_file::read(p, &types, &mut places)?
            };
            if let Some(d) = left.describe() {
                left_out.push((group.name.clone(), d));
            }
            Ok(group)
        };
        let manifest = dir.join(DEMAND_MANIFEST);
        // Whether the training groups are named (by groups.toml or the scenario's names): a
        // named group must have cars; a file nobody named that has none (a published folder's
        // bicycles or pedestrians) is left out with the reason.
        let scenario_names = self.training_groups.iter().any(|g| files.iter().any(|p| stem(p) == g.name));
        let named = manifest.exists() || scenario_names;
        let names: Vec<String> = if manifest.exists() {
            #[derive(Deserialize)]
            #[serde(deny_unknown_fields)]
            struct Manifest {
                training: Vec<String>,
            }
            let text = std::fs::read_to_string(&manifest).map_err(|e| bad(format!("{DEMAND_MANIFEST}: {e}")))?;
            let m: Manifest = toml::from_str(&text).map_err(|e| bad(format!("{DEMAND_MANIFEST}: {}", e.message())))?;
            if m.training.is_empty() {
                return Err(bad(format!("{DEMAND_MANIFEST} names no training group")));
            }
            for (i, n) in m.training.iter().enumerate() {
                if m.training[..i].contains(n) {
                    return Err(bad(format!("{DEMAND_MANIFEST} names training group {n:?} twice")));
                }
            }
            m.training
        } else if scenario_names {
            self.training_groups.iter().map(|g| g.name.clone()).collect()
        } else {
            files.iter().map(stem).collect()
        };
        if names.is_empty() {
            return Err(bad("no demand group: the folder has no .csv, .rou.xml or .trips.xml file".into()));
        }
        let mut training = Vec::new();
        let mut keep = |read: Result<DemandGroup, NetworkError>, name: &str, into: &mut Vec<DemandGroup>, may_drop| {
            match read {
                Ok(g) => into.push(g),
                Err(NetworkError::NoCars { why, .. }) if may_drop => dropped.push((name.to_string(), no_cars(&why))),
                Err(e) => return Err(e),
            }
            Ok(())
        };
        for name in &names {
            let Some(path) = files.iter().find(|p| stem(p) == *name) else {
                return Err(bad(format!(
                    "missing {name}.csv (or {name}.rou.xml; needed for training group {name:?}; a {DEMAND_MANIFEST} \
                     with training = [\"a\", \"b\"] names other training groups)"
                )));
            };
            keep(read(path), name, &mut training, !named)?;
        }
        let mut unseen = Vec::new();
        for path in files.iter().filter(|p| !names.contains(&stem(p))) {
            keep(read(path), &stem(path), &mut unseen, true)?;
        }
        if training.is_empty() {
            let why: Vec<String> = dropped.iter().map(|(n, w)| format!("{n}: {w}")).collect();
            return Err(bad(format!("no training group holds cars: {}", why.join("; "))));
        }
        self.training_groups = training;
        self.unseen_groups = unseen;
        self.dropped_groups = dropped;
        self.demand_left_out = left_out;
        Ok(())
    }
}

/// The optional file of a `--demand-dir` folder naming its training groups:
/// `training = ["peak", "offpeak"]` (file stems, in window order).
pub const DEMAND_MANIFEST: &str = "groups.toml";

/// What building a scenario may use.
#[derive(Debug, Clone)]
pub struct BuildContext {
    /// Where generated files are cached (one sub-folder per network and definition hash).
    pub cache_dir: PathBuf,
    /// The `netconvert` binary.
    pub netconvert: PathBuf,
    /// Where downloaded data lives (Monaco in `<data_dir>/monaco`).
    pub data_dir: PathBuf,
}

/// A built-in network, registered with `inventory::submit!`.
pub struct NetworkEntry {
    pub name: &'static str,
    pub description: &'static str,
    pub build: fn(&BuildContext) -> Result<Scenario, NetworkError>,
}

inventory::collect!(NetworkEntry);

/// All built-in networks, sorted by name.
pub fn builtin_networks() -> Vec<&'static NetworkEntry> {
    let mut v: Vec<_> = inventory::iter::<NetworkEntry>.into_iter().collect();
    v.sort_by_key(|e| e.name);
    v
}

/// Builds the built-in network called `name`.
pub fn build_builtin(name: &str, ctx: &BuildContext) -> Result<Scenario, NetworkError> {
    match builtin_networks().into_iter().find(|e| e.name == name) {
        Some(e) => (e.build)(ctx),
        None => Err(NetworkError::Unknown {
            name: name.to_string(),
            known: builtin_networks().iter().map(|e| e.name).collect::<Vec<_>>().join(", "),
        }),
    }
}

/// Writes a file through a temporary file in the same folder and a rename, so readers never see
/// a half-written file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario {
            name: "t".into(),
            net_file: PathBuf::new(),
            layout: Layout::General,
            signals: Vec::new(),
            left_alone: Vec::new(),
            signal_programs: None,
            dropped_groups: Vec::new(),
            import_notes: Vec::new(),
            demand_left_out: Vec::new(),
            observation: ObservationConfig::default(),
            reward: RewardConfig::default(),
            vehicle_type: VehicleTypeSpec { id: "v".into(), length: 5.0, accel: 5.0, decel: 10.0, speed_dev: None },
            time_to_teleport: 600.0,
            training_groups: Vec::new(),
            unseen_groups: Vec::new(),
        }
    }

    #[test]
    fn a_demand_folder_s_additional_files_type_its_route_files() {
        // The bicycle type lives in an additional file beside the routes, as SUMO's `-a` would
        // load it: its 10 vehicles are left out, the 20 cars stay (120 veh/h in the window).
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("types.add.xml"), r#"<additional><vType id="bike" vClass="bicycle"/></additional>"#)
            .unwrap();
        std::fs::write(
            d.join("am.rou.xml"),
            r#"<routes><flow id="b" end="600" number="10" type="bike" from="a" to="b"/>
<flow id="c" end="600" number="20" from="a" to="b"/></routes>"#,
        )
        .unwrap();
        let mut s = scenario();
        s.load_demand_dir(d).unwrap();
        let names: Vec<&str> = s.training_groups.iter().map(|g| g.name.as_str()).collect();
        assert_eq!(names, ["am"], "the additional file is no group");
        assert_eq!(s.training_groups[0].profile, [vec![120.0]]);
        assert_eq!(
            s.demand_left_out,
            [("am".into(), "10 vehicles of class bicycle left out (drmarl simulates cars only)".into())]
        );
        // Without it, the type is unknown and counts as a car.
        std::fs::remove_file(d.join("types.add.xml")).unwrap();
        s.load_demand_dir(d).unwrap();
        assert_eq!(s.training_groups[0].profile, [vec![180.0]]);
    }

    #[test]
    fn a_file_nobody_named_that_has_no_cars_is_left_out_with_the_reason() {
        // A published folder: the cars' trips beside the bicycles' and the pedestrians'.
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let write = |name: &str, text: &str| std::fs::write(d.join(name), text).unwrap();
        write("cars.trips.xml", r#"<routes><trip id="c" depart="1" from="a" to="b"/></routes>"#);
        write(
            "bikes.trips.xml",
            r#"<routes><vType id="bike" vClass="bicycle"/><trip id="b" depart="1" type="bike" from="a" to="b"/></routes>"#,
        );
        write("walks.rou.xml", r#"<routes><person id="p" depart="1"><walk edges="a b"/></person></routes>"#);
        let mut s = scenario();
        s.load_demand_dir(d).unwrap();
        let names: Vec<&str> = s.training_groups.iter().map(|g| g.name.as_str()).collect();
        assert_eq!(names, ["cars"]);
        let dropped: Vec<(&str, &str)> = s.dropped_groups.iter().map(|(n, w)| (n.as_str(), w.as_str())).collect();
        assert_eq!(
            dropped,
            [
                ("bikes", "no vehicles, trips or flows of cars: 1 vehicles of class bicycle left out (drmarl simulates cars only)"),
                ("walks", "no vehicles, trips or flows of cars"),
            ]
        );
        // A group groups.toml names must have cars.
        write(DEMAND_MANIFEST, "training = [\"cars\", \"bikes\"]\n");
        let err = s.load_demand_dir(d).unwrap_err().to_string();
        assert!(
            err.contains("bikes.trips.xml: no vehicles, trips or flows of cars: 1 vehicles of class bicycle"),
            "{err}"
        );
        // Nothing with cars at all.
        std::fs::remove_file(d.join(DEMAND_MANIFEST)).unwrap();
        std::fs::remove_file(d.join("cars.trips.xml")).unwrap();
        let err = s.load_demand_dir(d).unwrap_err().to_string();
        assert!(err.contains("no training group holds cars: bikes: no vehicles"), "{err}");
    }

    #[test]
    fn vehicles_in_an_additional_file_are_read_where_sumo_would_give_them_a_run() {
        // types.add.xml defines the cars' type and a flow beside it. Given with -a to every group
        // (the folder's rule), its flow would join them all: left out, with the reason. Named
        // among a configuration's additional files, SUMO loads the flow with that run: read.
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let write = |name: &str, text: &str| std::fs::write(d.join(name), text).unwrap();
        write(
            "types.add.xml",
            r#"<additional><vType id="auto" vClass="passenger"/><flow id="f" begin="0" end="600" vehsPerHour="120" type="auto" from="b" to="a"/></additional>"#,
        );
        write("cars.trips.xml", r#"<routes><trip id="c" depart="1" type="auto" from="a" to="b"/></routes>"#);
        let mut s = scenario();
        s.load_demand_dir(d).unwrap();
        let names: Vec<&str> = s.training_groups.iter().map(|g| g.name.as_str()).collect();
        assert_eq!(names, ["cars"], "the type the additional file defines holds for the route file");
        assert_eq!(s.training_groups[0].total(), 6.0, "one trip in a 600 s window");
        assert_eq!(s.dropped_groups.len(), 1, "{:?}", s.dropped_groups);
        let (name, why) = &s.dropped_groups[0];
        assert_eq!(name, "types.add.xml");
        assert!(why.contains("its vehicles are not read") && why.contains("types.rou.xml"), "{why}");
        // The same files in a configuration: the flow is the configuration's, the trip too.
        std::fs::remove_file(d.join("cars.trips.xml")).unwrap();
        let sub = d.join("cfg");
        std::fs::create_dir(&sub).unwrap();
        std::fs::rename(d.join("types.add.xml"), sub.join("types.add.xml")).unwrap();
        std::fs::write(
            sub.join("cars.trips.xml"),
            r#"<routes><trip id="c" depart="1" type="auto" from="a" to="b"/></routes>"#,
        )
        .unwrap();
        std::fs::write(
            sub.join("city.sumocfg"),
            r#"<configuration><input><route-files value="cars.trips.xml"/><additional-files value="types.add.xml"/></input></configuration>"#,
        )
        .unwrap();
        s.load_demand_dir(&sub).unwrap();
        let g = &s.training_groups[0];
        assert_eq!(g.name, "city");
        let pairs: Vec<(&str, &str, f64)> =
            g.pairs.iter().map(|p| (p.origin.as_str(), p.dest.as_str(), p.veh_per_hour)).collect();
        assert_eq!(pairs, [("b", "a", 120.0), ("a", "b", 6.0)]);
        assert!(s.dropped_groups.is_empty(), "{:?}", s.dropped_groups);
    }

    #[test]
    fn env_config_overrides_only_what_it_names() {
        let mut s = scenario();
        s.apply_env_config("[reward]\nwait_coef = 0.0\n[observation]\nzone_m = 30.0\n").unwrap();
        assert_eq!(s.reward.wait_coef, 0.0);
        assert_eq!(s.observation.zone_m, Some(30.0));
        assert_eq!(s.observation.wave_norm, 5.0, "untouched fields keep their values");
        assert!(s.apply_env_config("[reward]\nwait_coefficient = 1.0\n").unwrap_err().contains("wait_coefficient"));
        assert!(s.apply_env_config("[observation]\nwave_norm = -1.0\n").is_err());
        assert!(s.apply_env_config("[observation]\nwait_kind = \"sometimes\"\n").is_err());
        assert!(s.apply_env_config("[reward]\nwait_coef = inf\n").unwrap_err().contains("wait_coef = inf"));
        assert!(s.apply_env_config("[observation]\nwave_norm = nan\n").is_err());
    }
}
