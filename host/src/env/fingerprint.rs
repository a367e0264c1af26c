//! A fingerprint of what an environment simulates, so a run resumed from its folder is known to
//! continue on the same network, signal programs and demand, not on files edited in between.
//!
//! - The network: its XML elements and their attributes in file order, without comments or
//!   layout (netconvert writes the date into a comment, so a regenerated grid keeps its print).
//! - The programs a configuration adds (the file SUMO is given).
//! - The demand: every pair and every group's rates and time profile, as the bits of the
//!   numbers the episodes sample from.
//! - The agents: ids and action state strings (the plugin sees nothing else of the programs).
use quick_xml::events::Event;
use sha2::Digest;

use super::{EnvError, TrafficEnv};

impl TrafficEnv {
    /// SHA-256 (hex) over what the module comment lists.
    pub fn fingerprint(&self) -> Result<String, EnvError> {
        let sc = &self.scenario;
        let bad = |message: String| EnvError::Network { network: sc.name.clone(), message };
        let mut h = sha2::Sha256::new();
        let mut put = |tag: &str, bytes: &[u8]| {
            h.update(tag.as_bytes());
            h.update((bytes.len() as u64).to_le_bytes());
            h.update(bytes);
        };
        let text = networks::net_file::read_text(&sc.net_file).map_err(|e| bad(e.to_string()))?;
        let mut reader = quick_xml::Reader::from_str(&text);
        loop {
            match reader.read_event() {
                Ok(Event::Eof) => break,
                Ok(Event::Start(e) | Event::Empty(e)) => put("<", &e),
                Ok(Event::End(e)) => put(">", &e),
                Ok(_) => {}
                Err(e) => return Err(bad(format!("{}: malformed XML: {e}", sc.net_file.display()))),
            }
        }
        if let Some(p) = &sc.signal_programs {
            let bytes = std::fs::read(&p.file).map_err(|e| bad(format!("{}: {e}", p.file.display())))?;
            put("programs", &bytes);
        }
        let d = &self.demand;
        for (o, t) in &d.pairs {
            put("pair", o.as_bytes());
            put("to", t.as_bytes());
        }
        let bits = |v: &[f64]| v.iter().flat_map(|x| x.to_bits().to_le_bytes()).collect::<Vec<u8>>();
        for (k, name) in d.group_names.iter().enumerate() {
            put("group", name.as_bytes());
            put("rates", &bits(&d.rates[k]));
            for w in d.profiles.get(k).into_iter().flatten() {
                put("window", &bits(w));
            }
        }
        for a in &self.agents {
            put("agent", a.id.as_bytes());
            for p in &a.phases {
                put("phase", p.as_bytes());
            }
        }
        Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
    }
}

/// The first 12 hex digits of a fingerprint, to name it in a message.
pub fn short(fingerprint: &str) -> &str {
    fingerprint.get(..12).unwrap_or(fingerprint)
}
