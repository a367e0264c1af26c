//! Demand groups: constant Poisson rates λ(o, d) in vehicles per hour per origin–destination
//! edge pair, read from and written to the CSV format `origin_edge,dest_edge,veh_per_hour`.
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::NetworkError;

/// One origin–destination pair and its rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdRate {
    #[serde(rename = "origin_edge")]
    pub origin: String,
    #[serde(rename = "dest_edge")]
    pub dest: String,
    pub veh_per_hour: f64,
}

/// A named demand group.
#[derive(Debug, Clone, PartialEq)]
pub struct DemandGroup {
    pub name: String,
    pub pairs: Vec<OdRate>,
}

impl DemandGroup {
    /// Sum of all rates (veh/h).
    pub fn total(&self) -> f64 {
        self.pairs.iter().map(|p| p.veh_per_hour).sum()
    }

    /// Reads a group from a CSV file; the group is named after the file stem.
    pub fn read_csv(path: &Path) -> Result<DemandGroup, NetworkError> {
        let bad = |line: u64, msg: String| NetworkError::Demand { path: path.to_path_buf(), line, msg };
        let mut reader =
            csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(path).map_err(|e| bad(0, e.to_string()))?;
        let headers = reader.headers().map_err(|e| bad(1, e.to_string()))?.clone();
        let expected = ["origin_edge", "dest_edge", "veh_per_hour"];
        if headers.iter().collect::<Vec<_>>() != expected {
            return Err(bad(
                1,
                format!("header is {:?}, expected {}", headers.iter().collect::<Vec<_>>(), expected.join(",")),
            ));
        }
        let mut pairs = Vec::new();
        for record in reader.deserialize::<OdRate>() {
            let line = pairs.len() as u64 + 2;
            let od = record.map_err(|e| bad(line, e.to_string()))?;
            if !od.veh_per_hour.is_finite() || od.veh_per_hour < 0.0 {
                return Err(bad(line, format!("rate {} is not a finite non-negative number", od.veh_per_hour)));
            }
            if od.origin.is_empty() || od.dest.is_empty() {
                return Err(bad(line, "empty edge id".into()));
            }
            pairs.push(od);
        }
        let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(DemandGroup { name, pairs })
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
