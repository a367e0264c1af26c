//! Demand groups: Poisson rates λ(o, d) in vehicles per hour per origin–destination edge pair,
//! constant (the CSV format `origin_edge,dest_edge,veh_per_hour`) or per 600 s window (from a
//! SUMO route file, `route_file`).
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

use crate::NetworkError;

/// The largest rate one pair may have (veh/h): several times what a lane can carry, so a real
/// demand file never meets it, while a typo (1e12) is refused before anything is allocated.
pub const MAX_PAIR_VEH_PER_HOUR: f64 = 20_000.0;
/// The largest total rate of a group (veh/h): a window of 600 s then samples at most about
/// 170 000 vehicles.
pub const MAX_GROUP_VEH_PER_HOUR: f64 = 1_000_000.0;

/// A road edge's id in a demand pair. Shared, not copied: the generated groups of a large
/// network hold every pair each (a 20 × 20 grid: 449 136 pairs in each of 11 groups), and a
/// clone of this is a reference count, where a `String` was a heap copy of the id.
#[derive(Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct EdgeName(Arc<str>);

impl EdgeName {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::ops::Deref for EdgeName {
    type Target = str;
    fn deref(&self) -> &str {
        &self.0
    }
}

impl std::borrow::Borrow<str> for EdgeName {
    fn borrow(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for EdgeName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::fmt::Debug for EdgeName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Debug::fmt(&*self.0, f)
    }
}

impl From<&str> for EdgeName {
    fn from(s: &str) -> Self {
        EdgeName(Arc::from(s))
    }
}

impl From<String> for EdgeName {
    fn from(s: String) -> Self {
        EdgeName(Arc::from(s))
    }
}

impl PartialEq<&str> for EdgeName {
    fn eq(&self, other: &&str) -> bool {
        &*self.0 == *other
    }
}

impl Serialize for EdgeName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.0)
    }
}

impl<'de> Deserialize<'de> for EdgeName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d).map(EdgeName::from)
    }
}

/// One origin–destination pair and its rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdRate {
    #[serde(rename = "origin_edge")]
    pub origin: EdgeName,
    #[serde(rename = "dest_edge")]
    pub dest: EdgeName,
    pub veh_per_hour: f64,
}

/// A named demand group.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DemandGroup {
    pub name: String,
    /// Each pair with its rate: constant, or the mean of `profile`.
    pub pairs: Vec<OdRate>,
    /// A time profile, when the demand varies: `profile[w][i]` is the rate (veh/h) of `pairs[i]`
    /// in the w-th 600 s window of an episode, repeating after the last. Empty: constant rates.
    pub profile: Vec<Vec<f64>>,
}

impl DemandGroup {
    /// Sum of all rates (veh/h).
    pub fn total(&self) -> f64 {
        self.pairs.iter().map(|p| p.veh_per_hour).sum()
    }

    /// Reads a group from a CSV file; the group is named after the file stem.
    pub fn read_csv(path: &Path) -> Result<DemandGroup, NetworkError> {
        let bytes = std::fs::read(path).map_err(|e| NetworkError::Demand {
            path: path.to_path_buf(),
            line: 0,
            msg: e.to_string(),
        })?;
        Self::parse_csv(&bytes, path)
    }

    /// Parses the bytes of a demand CSV; `path` names it (and the group) in errors.
    pub fn parse_csv(bytes: &[u8], path: &Path) -> Result<DemandGroup, NetworkError> {
        let bad = |line: u64, msg: String| NetworkError::Demand { path: path.to_path_buf(), line, msg };
        let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(bytes);
        let headers = reader.headers().map_err(|e| bad(1, e.to_string()))?.clone();
        let expected = ["origin_edge", "dest_edge", "veh_per_hour"];
        if headers.iter().collect::<Vec<_>>() != expected {
            return Err(bad(
                1,
                format!("header is {:?}, expected {}", headers.iter().collect::<Vec<_>>(), expected.join(",")),
            ));
        }
        let mut pairs: Vec<OdRate> = Vec::new();
        let mut seen: std::collections::HashMap<(EdgeName, EdgeName), u64> = std::collections::HashMap::new();
        let mut total = 0.0;
        for record in reader.deserialize::<OdRate>() {
            let line = pairs.len() as u64 + 2;
            let od = record.map_err(|e| bad(line, e.to_string()))?;
            if !od.veh_per_hour.is_finite() || od.veh_per_hour < 0.0 {
                return Err(bad(line, format!("rate {} is not a finite non-negative number", od.veh_per_hour)));
            }
            if od.veh_per_hour > MAX_PAIR_VEH_PER_HOUR {
                return Err(bad(
                    line,
                    format!(
                        "rate {} veh/h is above the limit of {MAX_PAIR_VEH_PER_HOUR} for one pair",
                        od.veh_per_hour
                    ),
                ));
            }
            if od.origin.is_empty() || od.dest.is_empty() {
                return Err(bad(line, "empty edge id".into()));
            }
            if let Some(first) = seen.insert((od.origin.clone(), od.dest.clone()), line) {
                return Err(bad(line, format!("pair {} -> {} is already on line {first}", od.origin, od.dest)));
            }
            total += od.veh_per_hour;
            if total > MAX_GROUP_VEH_PER_HOUR {
                return Err(bad(line, format!("the group's rates add up past {MAX_GROUP_VEH_PER_HOUR} veh/h")));
            }
            pairs.push(od);
        }
        let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(DemandGroup { name, pairs, profile: Vec::new() })
    }

    /// Writes the group as CSV (rates with four decimals, like the authors' files).
    pub fn write_csv(&self, path: &Path) -> Result<(), NetworkError> {
        let io = |e: std::io::Error| NetworkError::Io { path: path.to_path_buf(), cause: e };
        let mut text = String::from("origin_edge,dest_edge,veh_per_hour\n");
        for p in &self.pairs {
            text.push_str(&format!("{},{},{:.4}\n", p.origin, p.dest, p.veh_per_hour));
        }
        crate::write_atomic(path, text.as_bytes()).map_err(io)
    }
}
