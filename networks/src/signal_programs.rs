//! Signal programs a SUMO configuration loads from its additional files (`<tlLogic>` elements
//! of a `tls.add.xml`, a netconvert `.tll.xml`), as SUMO loads them:
//! - each adds a program to a light of the network; a light the network has no program for, or
//!   a program id the light already has, is an error (SUMO: "No initial signal plan loaded",
//!   "Another logic with id … exists");
//! - the program loaded last is the one a light runs, so a light that is no agent runs it;
//! - a state shorter than the light's links is an error, a longer one is cut to them (SUMO warns
//!   of the unused states and ignores them).
//!
//! The programs go to SUMO as one additional file holding only them, copied verbatim: the
//! configuration's own files may also hold vehicles (which drmarl inserts itself), detectors
//! (which write output files) or points of interest, none of which an episode should load.
use quick_xml::events::Event;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::net_file::{attr, read_text, NetFile, NetFileError, TlLogic};

/// The programs of a configuration's additional files, in loading order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AddedPrograms {
    /// Each program with the file it came from.
    pub programs: Vec<(TlLogic, PathBuf)>,
    /// A SUMO additional file holding exactly these `<tlLogic>` elements.
    pub xml: String,
    /// Files whose `<WAUT>` program switches are not loaded: the host sets every agent's state
    /// itself, and a switch would hand an agent's light back to a program mid-episode.
    pub wauts: Vec<PathBuf>,
}

/// Where a scenario's added programs live for SUMO, and where they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalPrograms {
    /// The additional file SUMO is given (`-a`), written by [`AddedPrograms::write_to`].
    pub file: PathBuf,
    /// The configuration's files that held them.
    pub sources: Vec<PathBuf>,
    /// How many programs, of how many lights.
    pub programs: usize,
    pub lights: usize,
    /// As [`AddedPrograms::wauts`].
    pub wauts: Vec<PathBuf>,
}

/// Reads the `<tlLogic>` elements of `files` (plain or gzip-compressed XML of any root).
pub fn read(files: &[PathBuf]) -> Result<AddedPrograms, NetFileError> {
    let mut out = AddedPrograms { xml: String::from("<additional>\n"), ..Default::default() };
    for path in files {
        let bad = |msg: String| NetFileError { path: path.clone(), msg };
        if !path.exists() {
            return Err(bad("this additional file of the configuration does not exist".into()));
        }
        let text = read_text(path)?;
        let mut reader = quick_xml::Reader::from_str(&text);
        // The program being read, and the byte where its element starts.
        let mut open: Option<(TlLogic, usize)> = None;
        let mut waut = false;
        loop {
            let before = reader.buffer_position() as usize;
            let event = reader
                .read_event()
                .map_err(|e| bad(format!("malformed XML at byte {}: {e}", reader.error_position())))?;
            let after = reader.buffer_position() as usize;
            let empty = matches!(event, Event::Empty(_));
            match event {
                Event::Eof => break,
                Event::Start(e) | Event::Empty(e) if e.name().as_ref() == b"tlLogic" => {
                    let id = attr(&e, b"id").ok_or_else(|| bad("<tlLogic> without an id attribute".into()))?;
                    let program_id = attr(&e, b"programID").unwrap_or_default();
                    let kind = attr(&e, b"type").unwrap_or_else(|| "static".into());
                    let logic = TlLogic { id, program_id, kind, phases: Vec::new() };
                    if empty {
                        out.xml.push_str(&text[before..after]);
                        out.xml.push('\n');
                        out.programs.push((logic, path.clone()));
                    } else {
                        open = Some((logic, before));
                    }
                }
                Event::Start(e) | Event::Empty(e) => match e.name().as_ref() {
                    b"phase" => {
                        if let Some((logic, _)) = open.as_mut() {
                            let state = attr(&e, b"state").ok_or_else(|| {
                                bad(format!("a <phase> of traffic light {} has no state attribute", logic.id))
                            })?;
                            logic.phases.push(state);
                        }
                    }
                    b"WAUT" => waut = true,
                    _ => {}
                },
                Event::End(e) if e.name().as_ref() == b"tlLogic" => {
                    if let Some((logic, start)) = open.take() {
                        out.xml.push_str(&text[start..after]);
                        out.xml.push('\n');
                        out.programs.push((logic, path.clone()));
                    }
                }
                _ => {}
            }
        }
        if waut {
            out.wauts.push(path.clone());
        }
    }
    out.xml.push_str("</additional>\n");
    Ok(out)
}

impl AddedPrograms {
    /// Checks the programs against `net` as SUMO does and adds them to its `tl_logics`, after
    /// the network's own (the greens of every program of a light are its actions, the
    /// network's first).
    pub fn add_to(&self, net: &mut NetFile) -> Result<(), NetFileError> {
        let links = net.signal_links();
        let mut known: BTreeSet<(String, String)> =
            net.tl_logics.iter().map(|l| (l.id.clone(), l.program_id.clone())).collect();
        let mut added = Vec::new();
        for (logic, path) in &self.programs {
            let bad = |msg: String| NetFileError { path: path.clone(), msg };
            let what = format!("program {:?} of traffic light {}", logic.program_id, logic.id);
            if !net.tl_logics.iter().any(|l| l.id == logic.id) {
                return Err(bad(format!(
                    "{what}: the network {} has no program for this light, so SUMO would not load it (a \
                     program in an additional file adds to a light the network defines)",
                    net.path.display()
                )));
            }
            if !known.insert((logic.id.clone(), logic.program_id.clone())) {
                return Err(bad(format!(
                    "{what}: the light already has a program of that id (SUMO refuses a second; give this \
                     one another programID)"
                )));
            }
            let Some(first) = logic.phases.first() else {
                return Err(bad(format!("{what} has no phases")));
            };
            if let Some((k, s)) = logic.phases.iter().enumerate().find(|(_, s)| s.len() != first.len()) {
                return Err(bad(format!(
                    "{what}: phase {k} has {} states where phase 0 has {} (every phase of a program has one \
                     state per link)",
                    s.len(),
                    first.len()
                )));
            }
            let n = links.get(logic.id.as_str()).copied().unwrap_or(0);
            if first.len() < n {
                return Err(bad(format!(
                    "{what}: its phases have {} states but the light controls {n} links",
                    first.len()
                )));
            }
            // A light no connection names has no links to cut to; the import refuses it.
            let phases =
                logic.phases.iter().map(|s| if n == 0 { s.clone() } else { s.chars().take(n).collect() }).collect();
            added.push(TlLogic { phases, ..logic.clone() });
        }
        net.tl_logics.extend(added);
        Ok(())
    }

    /// Writes [`AddedPrograms::xml`] into `dir` under a name its content decides (so every
    /// process of a run, and every run of the same programs, shares one file; written
    /// atomically); `None` when there are no programs.
    pub fn write_to(&self, dir: &Path, name: &str) -> std::io::Result<Option<SignalPrograms>> {
        if self.programs.is_empty() {
            return Ok(None);
        }
        let file = dir.join(format!("{name}-{:016x}.add.xml", crate::grid5x5::fnv1a(&[self.xml.as_bytes()])));
        if std::fs::read(&file).ok().as_deref() != Some(self.xml.as_bytes()) {
            crate::write_atomic(&file, self.xml.as_bytes())?;
        }
        let mut sources: Vec<PathBuf> = Vec::new();
        for (_, p) in &self.programs {
            if !sources.contains(p) {
                sources.push(p.clone());
            }
        }
        let lights: BTreeSet<&str> = self.programs.iter().map(|(l, _)| l.id.as_str()).collect();
        Ok(Some(SignalPrograms {
            file,
            sources,
            programs: self.programs.len(),
            lights: lights.len(),
            wauts: self.wauts.clone(),
        }))
    }
}

/// What each light runs when SUMO is left to it (the `network-program` baseline), counted by
/// program type: of its programs in the network file and then in the added files, in loading
/// order, the one loaded last.
pub fn running_kinds<'a>(
    net: &'a [TlLogic],
    added: impl IntoIterator<Item = &'a TlLogic>,
) -> std::collections::BTreeMap<&'a str, usize> {
    let mut last: std::collections::HashMap<&str, &str> = std::collections::HashMap::new();
    for logic in net.iter().chain(added) {
        last.insert(&logic.id, &logic.kind);
    }
    let mut kinds = std::collections::BTreeMap::new();
    for kind in last.into_values() {
        *kinds.entry(kind).or_insert(0) += 1;
    }
    kinds
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_light_runs_the_type_of_its_program_loaded_last() {
        let logic = |id: &str, program: &str, kind: &str| TlLogic {
            id: id.into(),
            program_id: program.into(),
            kind: kind.into(),
            phases: vec!["G".into()],
        };
        let net = [logic("a", "0", "static"), logic("b", "0", "static"), logic("b", "night", "actuated")];
        let added = [logic("a", "x", "actuated"), logic("a", "y", "delay_based")];
        let kinds = running_kinds(&net, &added);
        assert_eq!(kinds.into_iter().collect::<Vec<_>>(), [("actuated", 1), ("delay_based", 1)]);
        assert_eq!(running_kinds(&net[..1], []).into_iter().collect::<Vec<_>>(), [("static", 1)]);
        // The type is read from the files, `static` where it is left out.
        let text = NET.replace(r#" type="static""#, "");
        let parsed = NetFile::parse(&text, Path::new("n.net.xml")).unwrap();
        assert_eq!(parsed.tl_logics[0].kind, "static");
        let parsed = NetFile::parse(&NET.replace("static", "actuated"), Path::new("n.net.xml")).unwrap();
        assert_eq!(parsed.tl_logics[0].kind, "actuated");
    }

    const NET: &str = r#"<net>
  <edge id="a" from="w" to="c"><lane id="a_0" index="0" speed="13.9" length="100"/></edge>
  <edge id="b" from="n" to="c"><lane id="b_0" index="0" speed="13.9" length="100"/></edge>
  <edge id="o" from="c" to="e"><lane id="o_0" index="0" speed="13.9" length="100"/></edge>
  <tlLogic id="c" type="static" programID="0" offset="0">
    <phase duration="30" state="Gr"/><phase duration="3" state="yr"/><phase duration="30" state="rG"/>
  </tlLogic>
  <connection from="a" to="o" fromLane="0" toLane="0" tl="c" linkIndex="0"/>
  <connection from="b" to="o" fromLane="0" toLane="0" tl="c" linkIndex="1"/>
</net>"#;

    fn files(dir: &Path, texts: &[&str]) -> Vec<PathBuf> {
        texts
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let p = dir.join(format!("p{i}.add.xml"));
                std::fs::write(&p, t).unwrap();
                p
            })
            .collect()
    }

    fn net() -> NetFile {
        NetFile::parse(NET, Path::new("t.net.xml")).unwrap()
    }

    #[test]
    fn programs_are_copied_verbatim_and_nothing_else_of_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let logic = r#"<tlLogic id="c" type="actuated" programID="plan" offset="5">
        <param key="max-gap" value="3"/>
        <phase duration="20" minDur="5" maxDur="40" state="Gr" name="west"/>
        <phase duration="20" state="rG"/>
    </tlLogic>"#;
        let text = format!(
            r#"<additional><vehicle id="v" depart="0" route="r"/><e1Detector id="d" lane="a_0" pos="5" file="out.xml"/>
    {logic}<WAUT refTime="0" id="w" startProg="0"><wautSwitch time="100" to="plan"/></WAUT></additional>"#
        );
        let read = read(&files(dir.path(), &[&text])).unwrap();
        assert_eq!(read.xml, format!("<additional>\n{logic}\n</additional>\n"));
        assert_eq!(read.programs.len(), 1);
        assert_eq!(read.programs[0].0.phases, ["Gr", "rG"]);
        assert_eq!(read.wauts.len(), 1, "the WAUT is named, not loaded");
    }

    #[test]
    fn programs_add_to_the_network_s_lights_as_sumo_loads_them() {
        let dir = tempfile::tempdir().unwrap();
        let ok = r#"<tlLogics><tlLogic id="c" programID="night"><phase duration="9" state="GGr"/><phase duration="9" state="rrG"/></tlLogic></tlLogics>"#;
        let mut n = net();
        read(&files(dir.path(), &[ok])).unwrap().add_to(&mut n).unwrap();
        let night = &n.tl_logics[1];
        assert_eq!(
            (night.program_id.as_str(), &night.phases[..]),
            ("night", &["GG".to_string(), "rr".to_string()][..])
        );

        let err = |text: &str| {
            let p = read(&files(dir.path(), &[text])).unwrap();
            p.add_to(&mut net()).unwrap_err().to_string()
        };
        let e = err(r#"<add><tlLogic id="nowhere" programID="x"><phase duration="9" state="Gr"/></tlLogic></add>"#);
        assert!(e.contains("p0.add.xml") && e.contains("has no program for this light"), "{e}");
        let e = err(r#"<add><tlLogic id="c" programID="0"><phase duration="9" state="Gr"/></tlLogic></add>"#);
        assert!(e.contains("already has a program of that id"), "{e}");
        let e = err(r#"<add><tlLogic id="c" programID="x"><phase duration="9" state="G"/></tlLogic></add>"#);
        assert!(e.contains("1 states but the light controls 2 links"), "{e}");
        let e = err(
            r#"<add><tlLogic id="c" programID="x"><phase duration="9" state="Gr"/><phase duration="9" state="Grr"/></tlLogic></add>"#,
        );
        assert!(e.contains("phase 1 has 3 states where phase 0 has 2"), "{e}");
        let e = err(r#"<add><tlLogic id="c" programID="x"/></add>"#);
        assert!(e.contains("has no phases"), "{e}");

        // Two files giving one light programs of the same id clash as well.
        let a = r#"<add><tlLogic id="c" programID="x"><phase duration="9" state="Gr"/></tlLogic></add>"#;
        let both = read(&files(dir.path(), &[a, a])).unwrap();
        let e = both.add_to(&mut net()).unwrap_err().to_string();
        assert!(e.contains("p1.add.xml") && e.contains("already has"), "{e}");

        let missing = read(&[dir.path().join("gone.add.xml")]).unwrap_err().to_string();
        assert!(missing.contains("gone.add.xml") && missing.contains("does not exist"), "{missing}");
    }

    #[test]
    fn the_file_sumo_gets_is_named_by_its_content() {
        let dir = tempfile::tempdir().unwrap();
        let a = r#"<add><tlLogic id="c" programID="x"><phase duration="9" state="Gr"/></tlLogic></add>"#;
        let b = r#"<add><tlLogic id="c" programID="y"><phase duration="9" state="Gr"/></tlLogic></add>"#;
        let pa = read(&files(dir.path(), &[a])).unwrap().write_to(&dir.path().join("out"), "s").unwrap().unwrap();
        let pa2 = read(&files(dir.path(), &[a])).unwrap().write_to(&dir.path().join("out"), "s").unwrap().unwrap();
        let pb = read(&files(dir.path(), &[b])).unwrap().write_to(&dir.path().join("out"), "s").unwrap().unwrap();
        assert_eq!(pa.file, pa2.file);
        assert_ne!(pa.file, pb.file);
        assert!(std::fs::read_to_string(&pb.file).unwrap().contains(r#"programID="y""#));
        assert_eq!((pa.programs, pa.lights), (1, 1));
        assert!(read(&[]).unwrap().write_to(dir.path(), "s").unwrap().is_none());
    }
}
