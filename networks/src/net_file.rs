//! The parts of a SUMO `.net.xml` file the import needs: junctions with their positions, road
//! edges with their lanes and who may drive on them, lane-to-lane connections with the signal
//! and link index that control them, and the signal programs.
use quick_xml::events::{BytesStart, Event};
use std::path::{Path, PathBuf};

/// A junction (node) of the network.
#[derive(Debug, Clone, PartialEq)]
pub struct Junction {
    pub id: String,
    /// SUMO's junction type: `traffic_light`, `priority`, `dead_end`, `internal`, …
    pub kind: String,
    pub x: f64,
    pub y: f64,
    /// SUMO marks it `fringe="outer"`: the network's boundary, where traffic enters and leaves.
    pub outer_fringe: bool,
}

/// A lane of a road edge.
#[derive(Debug, Clone, PartialEq)]
pub struct Lane {
    pub id: String,
    pub length: f64,
    /// Its speed limit (m/s).
    pub speed: f64,
    /// Whether passenger cars may use it (`allow` / `disallow`).
    pub passenger: bool,
}

/// A road edge (internal, crossing and walking-area edges are not kept).
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub id: String,
    pub from: String,
    pub to: String,
    pub lanes: Vec<Lane>,
}

impl Edge {
    /// Whether any lane admits passenger cars.
    pub fn passenger(&self) -> bool {
        self.lanes.iter().any(|l| l.passenger)
    }
}

/// A connection between lanes: of two road edges, or, where `from` starts with `:`, out of an
/// internal lane (walking areas to crossings; these still hold link indices of a signal).
#[derive(Debug, Clone, PartialEq)]
pub struct Connection {
    pub from: String,
    pub to: String,
    pub from_lane: usize,
    pub to_lane: usize,
    /// The signal controlling it and its index in the signal's state string.
    pub tl: Option<(String, usize)>,
    /// The internal lane a vehicle crosses the junction on (its first part when split).
    pub via: Option<String>,
    /// SUMO's direction (`s`, `l`, `r`, `t` for a turnaround, …) and link state (upper case: the
    /// link has priority), as the file writes them.
    pub dir: Option<String>,
    pub state: Option<String>,
}

/// One signal program (`tlLogic`).
#[derive(Debug, Clone, PartialEq)]
pub struct TlLogic {
    pub id: String,
    pub program_id: String,
    /// SUMO's program type: `static` (the default), `actuated`, `delay_based`, `NEMA`, …
    pub kind: String,
    /// The phase state strings in program order.
    pub phases: Vec<String>,
}

/// A parsed network file.
#[derive(Debug, Clone, Default)]
pub struct NetFile {
    pub path: PathBuf,
    pub junctions: Vec<Junction>,
    pub edges: Vec<Edge>,
    pub connections: Vec<Connection>,
    pub tl_logics: Vec<TlLogic>,
    /// The lanes of internal edges (through junctions), for the time a turn takes.
    pub internal_lanes: Vec<Lane>,
}

/// Why a network file could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {msg}")]
pub struct NetFileError {
    pub path: PathBuf,
    pub msg: String,
}

/// The unescaped value of attribute `name` (the raw text when it does not unescape).
pub(crate) fn attr(e: &BytesStart, name: &[u8]) -> Option<String> {
    e.attributes().flatten().find(|a| a.key.as_ref() == name).map(|a| {
        a.unescape_value().map(|v| v.into_owned()).unwrap_or_else(|_| String::from_utf8_lossy(&a.value).into())
    })
}

/// Whether a lane with these `allow` / `disallow` attributes admits passenger cars. SUMO's
/// default is "everything", so a lane with neither attribute does.
pub(crate) fn admits_passenger(allow: Option<&str>, disallow: Option<&str>) -> bool {
    let has = |list: &str| list.split_whitespace().any(|c| c == "passenger" || c == "all");
    match (allow, disallow) {
        (Some(a), _) => has(a),
        (None, Some(d)) => !has(d),
        (None, None) => true,
    }
}

/// The text of a network file, gunzipped when it is gzip-compressed (SUMO reads both;
/// `.net.xml.gz` is common).
pub fn read_text(path: &Path) -> Result<String, NetFileError> {
    let bad = |msg: String| NetFileError { path: path.to_path_buf(), msg };
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let bytes = if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut out = Vec::new();
        std::io::Read::read_to_end(&mut flate2::read::MultiGzDecoder::new(&bytes[..]), &mut out)
            .map_err(|e| bad(format!("gzip-compressed, but it does not decompress: {e}")))?;
        out
    } else {
        bytes
    };
    String::from_utf8(bytes).map_err(|e| {
        bad(format!(
            "not UTF-8 text at byte {} (a SUMO network is XML, plain or gzip-compressed)",
            e.utf8_error().valid_up_to()
        ))
    })
}

impl NetFile {
    /// Reads `path` ([`read_text`]). Errors name the file and, for malformed XML, the byte
    /// position.
    pub fn read(path: &Path) -> Result<NetFile, NetFileError> {
        Self::parse(&read_text(path)?, path)
    }

    /// Parses the text of a network file; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<NetFile, NetFileError> {
        let bad = |msg: String| NetFileError { path: path.to_path_buf(), msg };
        let mut reader = quick_xml::Reader::from_str(text);
        let mut net = NetFile { path: path.to_path_buf(), ..Default::default() };
        // The edge whose lanes follow, or `None` inside a non-road edge; whether that is an
        // internal one.
        let mut edge: Option<Edge> = None;
        let mut internal = false;
        let mut logic: Option<TlLogic> = None;
        let mut saw_net = false;
        loop {
            let event = reader
                .read_event()
                .map_err(|e| bad(format!("malformed XML at byte {}: {e}", reader.error_position())))?;
            match event {
                Event::Eof => break,
                Event::Start(e) | Event::Empty(e) => {
                    let need = |name: &[u8]| {
                        attr(&e, name).ok_or_else(|| {
                            bad(format!(
                                "<{}> without a {} attribute",
                                String::from_utf8_lossy(e.name().as_ref()),
                                String::from_utf8_lossy(name)
                            ))
                        })
                    };
                    let number = |name: &[u8]| -> Result<f64, NetFileError> {
                        let v = need(name)?;
                        v.parse::<f64>()
                            .map_err(|_| bad(format!("{} = {v:?} is not a number", String::from_utf8_lossy(name))))
                    };
                    match e.name().as_ref() {
                        b"net" => saw_net = true,
                        b"junction" => {
                            let kind = attr(&e, b"type").unwrap_or_default();
                            if kind != "internal" {
                                let outer_fringe = attr(&e, b"fringe").is_some_and(|f| f == "outer");
                                net.junctions.push(Junction {
                                    outer_fringe,
                                    id: need(b"id")?,
                                    kind,
                                    x: number(b"x")?,
                                    y: number(b"y")?,
                                });
                            }
                        }
                        b"edge" => {
                            if let Some(done) = edge.take() {
                                net.edges.push(done);
                            }
                            let function = attr(&e, b"function");
                            internal = function.as_deref() == Some("internal");
                            if function.is_none_or(|f| f == "normal") {
                                edge = Some(Edge {
                                    id: need(b"id")?,
                                    from: need(b"from")?,
                                    to: need(b"to")?,
                                    lanes: Vec::new(),
                                });
                            }
                        }
                        b"lane" if internal => {
                            // Only a turn's time needs them: one without its numbers counts none.
                            let value = |name: &[u8]| attr(&e, name).and_then(|v| v.parse::<f64>().ok());
                            if let (Some(id), Some(length), Some(speed)) =
                                (attr(&e, b"id"), value(b"length"), value(b"speed"))
                            {
                                net.internal_lanes.push(Lane { id, length, speed, passenger: true });
                            }
                        }
                        b"lane" => {
                            if let Some(ed) = edge.as_mut() {
                                let passenger =
                                    admits_passenger(attr(&e, b"allow").as_deref(), attr(&e, b"disallow").as_deref());
                                // SUMO writes every lane's speed; 13.89 m/s is its default.
                                let speed = match attr(&e, b"speed") {
                                    Some(_) => number(b"speed")?,
                                    None => 13.89,
                                };
                                ed.lanes.push(Lane { id: need(b"id")?, length: number(b"length")?, speed, passenger });
                            }
                        }
                        b"connection" => {
                            let from = need(b"from")?;
                            let lane = |name: &[u8]| -> Result<usize, NetFileError> {
                                let v = need(name)?;
                                v.parse().map_err(|_| bad(format!("connection from {from}: {v:?} is not a lane index")))
                            };
                            // linkIndex -1 (valid SUMO): the link is not controlled by the signal.
                            let tl = match (attr(&e, b"tl"), attr(&e, b"linkIndex")) {
                                (Some(tl), Some(i)) => {
                                    let k: i64 = i
                                        .parse()
                                        .map_err(|_| bad(format!("connection from {from}: bad linkIndex {i:?}")))?;
                                    match usize::try_from(k) {
                                        Ok(k) => Some((tl, k)),
                                        Err(_) if k == -1 => None,
                                        Err(_) => {
                                            return Err(bad(format!("connection from {from}: bad linkIndex {i:?}")))
                                        }
                                    }
                                }
                                _ => None,
                            };
                            net.connections.push(Connection {
                                to: need(b"to")?,
                                from_lane: lane(b"fromLane")?,
                                to_lane: lane(b"toLane")?,
                                from,
                                tl,
                                via: attr(&e, b"via"),
                                dir: attr(&e, b"dir"),
                                state: attr(&e, b"state"),
                            });
                        }
                        b"tlLogic" => {
                            logic = Some(TlLogic {
                                id: need(b"id")?,
                                program_id: attr(&e, b"programID").unwrap_or_default(),
                                kind: attr(&e, b"type").unwrap_or_else(|| "static".into()),
                                phases: Vec::new(),
                            });
                        }
                        b"phase" => {
                            if let Some(l) = logic.as_mut() {
                                l.phases.push(need(b"state")?);
                            }
                        }
                        _ => {}
                    }
                }
                Event::End(e) => match e.name().as_ref() {
                    b"edge" => {
                        internal = false;
                        if let Some(done) = edge.take() {
                            net.edges.push(done);
                        }
                    }
                    b"tlLogic" => {
                        if let Some(done) = logic.take() {
                            net.tl_logics.push(done);
                        }
                    }
                    _ => {}
                },
                _ => {}
            }
        }
        if !saw_net {
            return Err(bad("not a SUMO network file (no <net> element)".into()));
        }
        Ok(net)
    }

    /// How many links each signal controls: one past the highest link index its connections
    /// name (as SUMO sizes its state strings).
    pub fn signal_links(&self) -> std::collections::BTreeMap<&str, usize> {
        let mut links = std::collections::BTreeMap::new();
        for (tl, i) in self.connections.iter().filter_map(|c| c.tl.as_ref()) {
            let n: &mut usize = links.entry(tl.as_str()).or_default();
            *n = (*n).max(i + 1);
        }
        links
    }

    pub fn junction(&self, id: &str) -> Option<&Junction> {
        self.junctions.iter().find(|j| j.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NET: &str = r#"<?xml version="1.0"?>
<net version="1.20">
  <edge id=":c_0" function="internal"><lane id=":c_0_0" index="0" speed="5" length="3.5"/></edge>
  <edge id="a" from="w" to="c"><lane id="a_0" index="0" allow="pedestrian" speed="2" length="1.5"/>
    <lane id="a_1" index="1" speed="13.9" length="100.0"/></edge>
  <edge id="b" from="c" to="e"><lane id="b_0" index="0" disallow="passenger" speed="13.9" length="80.0"/></edge>
  <edge id="cr" function="crossing" crossingEdges="a"><lane id="cr_0" index="0" length="4" speed="1"/></edge>
  <tlLogic id="c" type="static" programID="0" offset="0">
    <phase duration="30" state="Gr"/><phase duration="3" state="yr"/><phase duration="30" state="rG"/>
  </tlLogic>
  <junction id="w" type="dead_end" x="0.0" y="0.0" incLanes="" intLanes=""/>
  <junction id="c" type="traffic_light" x="100.0" y="0.0" incLanes="a_0 a_1" intLanes=":c_0_0"/>
  <junction id=":c_0_0" type="internal" x="100.0" y="0.0" incLanes="" intLanes=""/>
  <connection from="a" to="b" fromLane="1" toLane="0" via=":c_0_0" tl="c" linkIndex="1" dir="s" state="O"/>
  <connection from=":c_0" to="b" fromLane="0" toLane="0" dir="s" state="M"/>
</net>"#;

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.net.xml");
        std::fs::write(&p, text).unwrap();
        (dir, p)
    }

    #[test]
    fn reads_roads_lanes_connections_and_programs() {
        let (_d, p) = write(NET);
        let net = NetFile::read(&p).unwrap();
        assert_eq!(
            net.edges.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(),
            ["a", "b"],
            "internal and crossing edges dropped"
        );
        assert_eq!(net.edges[0].lanes.len(), 2);
        assert!(!net.edges[0].lanes[0].passenger && net.edges[0].lanes[1].passenger);
        assert!(!net.edges[1].passenger(), "disallow=passenger");
        assert_eq!(net.junctions.len(), 2, "internal junctions dropped");
        assert_eq!(net.junction("c").map(|j| (j.x, j.kind.as_str())), Some((100.0, "traffic_light")));
        assert_eq!(net.connections.len(), 2);
        assert_eq!(net.connections[0].tl, Some(("c".into(), 1)));
        assert_eq!(net.connections[1].tl, None);
        assert_eq!(net.tl_logics[0].phases, ["Gr", "yr", "rG"]);
    }

    #[test]
    fn malformed_files_name_the_problem() {
        let (_d, p) = write("<net><edge id=\"a\" from=\"x\"></edge></net>");
        assert!(NetFile::read(&p).unwrap_err().to_string().contains("without a to attribute"));
        let (_d, p) = write("<routes/>");
        assert!(NetFile::read(&p).unwrap_err().to_string().contains("no <net> element"));
        let (_d, p) = write("<net><junction id=\"j\" x=\"1\" y=\"one\"/></net>");
        assert!(NetFile::read(&p).unwrap_err().to_string().contains("\"one\" is not a number"));
        let err = NetFile::read(Path::new("/nonexistent/x.net.xml")).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/x.net.xml"), "{err}");
    }

    #[test]
    fn gzip_compressed_files_read_as_the_plain_ones() {
        use std::io::Write;
        let (d, plain) = write(NET);
        let gz = d.path().join("t.net.xml.gz");
        let mut enc =
            flate2::write::GzEncoder::new(std::fs::File::create(&gz).unwrap(), flate2::Compression::default());
        enc.write_all(NET.as_bytes()).unwrap();
        enc.finish().unwrap();
        let (a, b) = (NetFile::read(&plain).unwrap(), NetFile::read(&gz).unwrap());
        assert_eq!(
            (a.edges.len(), a.connections.len(), a.tl_logics.len()),
            (b.edges.len(), b.connections.len(), b.tl_logics.len())
        );
        assert_eq!(read_text(&gz).unwrap(), NET);
        // A gzip header over damaged data, and bytes that are not text, say which.
        std::fs::write(&gz, [0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 3, 0xff, 0xff]).unwrap();
        assert!(NetFile::read(&gz).unwrap_err().to_string().contains("does not decompress"));
        std::fs::write(&plain, [b'<', 0xff, 0xfe, b'>']).unwrap();
        assert!(NetFile::read(&plain).unwrap_err().to_string().contains("not UTF-8 text at byte 1"));
    }

    #[test]
    fn the_outer_fringe_mark_is_read() {
        let (_d, p) = write(
            &NET.replace(r#"<junction id="w" type="dead_end""#, r#"<junction id="w" type="dead_end" fringe="outer""#),
        );
        let net = NetFile::read(&p).unwrap();
        assert!(net.junction("w").unwrap().outer_fringe && !net.junction("c").unwrap().outer_fringe);
    }

    #[test]
    fn link_index_minus_one_is_an_uncontrolled_link() {
        let text = NET.replace(r#"tl="c" linkIndex="1""#, r#"tl="c" linkIndex="-1""#);
        let (_d, p) = write(&text);
        assert_eq!(NetFile::read(&p).unwrap().connections[0].tl, None);
        let (_d, p) = write(&NET.replace(r#"linkIndex="1""#, r#"linkIndex="-2""#));
        assert!(NetFile::read(&p).unwrap_err().to_string().contains("bad linkIndex \"-2\""));
    }
}
