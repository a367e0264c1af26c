//! One sink for heterogeneous run records (episode summaries, group results, run metadata).
//!
//! Records of different types go through one `&mut dyn RecordSink`; erased-serde lets the sink
//! serialise them without knowing their types. [`JsonlSink`] writes one JSON object per line,
//! `{"kind": ..., "data": ...}`, flushed per record so a crash keeps what was done.
use std::io::Write;
use std::path::Path;

/// A record type: serialisable and named.
pub trait Record: erased_serde::Serialize {
    fn kind(&self) -> &'static str;
}

pub trait RecordSink {
    fn write(&mut self, record: &dyn Record) -> std::io::Result<()>;
}

/// Appends records to a JSON-lines file.
pub struct JsonlSink {
    file: std::io::BufWriter<std::fs::File>,
}

impl JsonlSink {
    pub fn create(path: &Path) -> std::io::Result<JsonlSink> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        Ok(JsonlSink { file: std::io::BufWriter::new(std::fs::File::create(path)?) })
    }

    /// Appends to an existing log (a resumed run), or creates it.
    pub fn append(path: &Path) -> std::io::Result<JsonlSink> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let file = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
        Ok(JsonlSink { file: std::io::BufWriter::new(file) })
    }
}

struct Tagged<'a> {
    kind: &'static str,
    data: &'a dyn erased_serde::Serialize,
}

impl serde::Serialize for Tagged<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(2))?;
        m.serialize_entry("kind", self.kind)?;
        m.serialize_entry("data", self.data)?;
        m.end()
    }
}

impl RecordSink for JsonlSink {
    fn write(&mut self, record: &dyn Record) -> std::io::Result<()> {
        let line = serde_json::to_string(&Tagged { kind: record.kind(), data: record })?;
        writeln!(self.file, "{line}")?;
        self.file.flush()
    }
}

/// Keeps records as JSON values (tests, and callers that post-process).
#[derive(Default)]
pub struct MemorySink {
    pub records: Vec<serde_json::Value>,
}

impl RecordSink for MemorySink {
    fn write(&mut self, record: &dyn Record) -> std::io::Result<()> {
        self.records.push(serde_json::to_value(Tagged { kind: record.kind(), data: record })?);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize)]
    struct A {
        x: u32,
    }
    impl Record for A {
        fn kind(&self) -> &'static str {
            "a"
        }
    }
    #[derive(serde::Serialize)]
    struct B(String);
    impl Record for B {
        fn kind(&self) -> &'static str {
            "b"
        }
    }

    #[test]
    fn different_record_types_share_one_sink() {
        let mut sink = MemorySink::default();
        let records: Vec<Box<dyn Record>> = vec![Box::new(A { x: 3 }), Box::new(B("hi".into()))];
        for r in &records {
            sink.write(r.as_ref()).unwrap();
        }
        assert_eq!(sink.records[0], serde_json::json!({"kind": "a", "data": {"x": 3}}));
        assert_eq!(sink.records[1], serde_json::json!({"kind": "b", "data": "hi"}));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.jsonl");
        let mut j = JsonlSink::create(&path).unwrap();
        j.write(&A { x: 1 }).unwrap();
        j.write(&B("x".into())).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap().lines().count(), 2);
    }
}
