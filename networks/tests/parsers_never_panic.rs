//! Random mutations of a valid demand CSV, of a valid .net.xml and of an additional file of
//! signal programs (bytes flipped, inserted, deleted, lines duplicated) never make the parsers,
//! the import or the placing of points on the lanes panic: each either reads the input or
//! returns an error naming the file.
use networks::geo::LaneMap;
use networks::import::{import_net, ImportConfig};
use networks::net_file::NetFile;
use networks::DemandGroup;
use proptest::prelude::*;
use std::path::Path;

const CSV: &str =
    "origin_edge,dest_edge,veh_per_hour\nnp1_nt1,nt5_np6,10.5\nnp2_nt2,nt10_np12,0\nnp3_nt3,nt15_np13,250.25\n";

const NET: &str = r#"<?xml version="1.0"?>
<net version="1.20">
  <location netOffset="-372770.12,-4843872.33" projParameter="+proj=utm +zone=32 +ellps=WGS84"/>
  <edge id=":c_0" function="internal"><lane id=":c_0_0" index="0" speed="5" length="3.5" shape="98,0 102,0"/></edge>
  <edge id="a" from="w" to="c"><lane id="a_0" index="0" speed="13.9" length="100.0" shape="0,-1.6 98,-1.6"/></edge>
  <edge id="d" from="n" to="c"><lane id="d_0" index="0" speed="13.9" length="100.0"/></edge>
  <edge id="b" from="c" to="e"><lane id="b_0" index="0" speed="13.9" length="80.0" shape="102,-1.6 180,-1.6"/></edge>
  <edge id="f" from="c" to="s"><lane id="f_0" index="0" speed="13.9" length="80.0"/></edge>
  <tlLogic id="c" type="static" programID="0" offset="0">
    <phase duration="30" state="Gr"/><phase duration="3" state="yr"/><phase duration="30" state="rG"/>
  </tlLogic>
  <junction id="w" type="dead_end" x="0.0" y="0.0" incLanes="" intLanes=""/>
  <junction id="n" type="dead_end" x="100.0" y="100.0" incLanes="" intLanes=""/>
  <junction id="e" type="dead_end" x="180.0" y="0.0" incLanes="b_0" intLanes=""/>
  <junction id="s" type="dead_end" x="100.0" y="-80.0" incLanes="f_0" intLanes=""/>
  <junction id="c" type="traffic_light" x="100.0" y="0.0" incLanes="a_0 d_0" intLanes=":c_0_0"/>
  <connection from="a" to="b" fromLane="0" toLane="0" tl="c" linkIndex="0" dir="s" state="O"/>
  <connection from="d" to="f" fromLane="0" toLane="0" tl="c" linkIndex="1" dir="s" state="O"/>
  <connection from=":c_0" to="b" fromLane="0" toLane="0" dir="s" state="M"/>
</net>"#;

#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, u8),
    Delete(usize, usize),
    DuplicateLine(usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Insert(i, b)),
        (any::<usize>(), 1usize..40).prop_map(|(i, n)| Edit::Delete(i, n)),
        any::<usize>().prop_map(Edit::DuplicateLine),
    ];
    proptest::collection::vec(edit, 1..6)
}

fn mutate(text: &str, edits: &[Edit]) -> Vec<u8> {
    let mut b = text.as_bytes().to_vec();
    for e in edits {
        if b.is_empty() {
            break;
        }
        match *e {
            Edit::Flip(i, x) => {
                let i = i % b.len();
                b[i] ^= x | 1;
            }
            Edit::Insert(i, x) => b.insert(i % (b.len() + 1), x),
            Edit::Delete(i, n) => {
                let i = i % b.len();
                let end = (i + n).min(b.len());
                b.drain(i..end);
            }
            Edit::DuplicateLine(i) => {
                let lines: Vec<&[u8]> = b.split(|c| *c == b'\n').collect();
                let k = i % lines.len();
                let mut out: Vec<u8> = Vec::new();
                for (j, l) in lines.iter().enumerate() {
                    out.extend_from_slice(l);
                    out.push(b'\n');
                    if j == k {
                        out.extend_from_slice(l);
                        out.push(b'\n');
                    }
                }
                b = out;
            }
        }
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn mutated_demand_csvs_are_read_or_refused(e in edits()) {
        let bytes = mutate(CSV, &e);
        let path = Path::new("mutated/Uniform.csv");
        match DemandGroup::parse_csv(&bytes, path) {
            Ok(g) => prop_assert!(g.pairs.iter().all(|p| p.veh_per_hour.is_finite() && p.veh_per_hour >= 0.0)),
            Err(err) => prop_assert!(err.to_string().contains("Uniform.csv"), "{err}"),
        }
    }

    #[test]
    fn mutated_networks_are_read_or_refused(e in edits()) {
        let bytes = mutate(NET, &e);
        let text = String::from_utf8_lossy(&bytes);
        let path = Path::new("mutated/m.net.xml");
        match NetFile::parse(&text, path) {
            // Whatever reads as a network goes through the import without panicking.
            Ok(net) => { let _ = import_net(net, &ImportConfig::default()); }
            Err(err) => prop_assert!(err.to_string().contains("m.net.xml"), "{err}"),
        }
        // And placing points on its lanes (shapes, projection) reads or refuses it too.
        if let Ok(lanes) = LaneMap::parse(&text) {
            let _ = lanes.nearest_edge([50.0, 0.0], networks::geo::MAP_MATCH_M);
            let _ = lanes.to_xy([7.42, 43.74]).map(|xy| lanes.nearest_edge(xy, networks::geo::MAP_MATCH_M));
        }
    }

    #[test]
    fn mutated_signal_program_files_are_read_or_refused(e in edits()) {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("m.add.xml");
        std::fs::write(&file, mutate(&programs_file(), &e)).unwrap();
        match networks::signal_programs::read(std::slice::from_ref(&file)) {
            Ok(added) => {
                let mut net = NetFile::parse(NET, Path::new("m.net.xml")).unwrap();
                if let Err(err) = added.add_to(&mut net) {
                    prop_assert!(err.to_string().contains("m.add.xml"), "{err}");
                }
            }
            Err(err) => prop_assert!(err.to_string().contains("m.add.xml"), "{err}"),
        }
    }
}

/// The network's own program under another id, as a configuration's additional file.
fn programs_file() -> String {
    let (from, to) = (NET.find("<tlLogic").expect("a program"), NET.find("</tlLogic>").expect("its end") + 10);
    format!("<additional>\n  {}\n</additional>\n", NET[from..to].replacen(r#"programID="0""#, r#"programID="plan""#, 1))
}

#[test]
fn the_unmutated_inputs_are_valid() {
    DemandGroup::parse_csv(CSV.as_bytes(), Path::new("Uniform.csv")).unwrap();
    let net = NetFile::parse(NET, Path::new("m.net.xml")).unwrap();
    import_net(net, &ImportConfig::default()).unwrap();
    let lanes = LaneMap::parse(NET).unwrap();
    assert_eq!(lanes.nearest_edge([50.0, 0.0], networks::geo::MAP_MATCH_M).map(|e| e.0), Some("a"));
    assert_eq!(
        lanes.nearest_edge([100.0, 0.5], networks::geo::MAP_MATCH_M).map(|e| e.0),
        Some("b"),
        "the internal lane leads onto b"
    );
    assert!(lanes.to_xy([7.42, 43.74]).is_ok());
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("m.add.xml"), programs_file()).unwrap();
    let added = networks::signal_programs::read(&[dir.path().join("m.add.xml")]).unwrap();
    let mut net = NetFile::parse(NET, Path::new("m.net.xml")).unwrap();
    added.add_to(&mut net).unwrap();
    assert_eq!(net.tl_logics.len(), 2);
}
