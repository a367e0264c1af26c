//! What a job's folder says about it: the job script writes `exit-status` when the command
//! ends, and a finished command leaves its `report.json`.
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::time::{Duration, SystemTime};

#[derive(Debug, Clone, PartialEq)]
pub enum JobState {
    /// Exit status 0 and a report.
    Done,
    /// Ended with this status; the last line of its log says why.
    Failed {
        status: String,
        last_line: String,
    },
    /// Started (a log) but not ended: running, or stopped without a word (killed, a node lost).
    Started,
    NotStarted,
}

impl JobState {
    pub fn of(dir: &Path) -> JobState {
        let log = dir.join("job.log");
        match std::fs::read_to_string(dir.join("exit-status")) {
            Ok(s) if s.trim() == "0" && dir.join("report.json").is_file() => JobState::Done,
            Ok(s) => {
                let status = s.trim().to_string();
                let last_line =
                    if status == "0" { "exited 0 without writing report.json".into() } else { last_line(&log) };
                JobState::Failed { status, last_line }
            }
            Err(_) if log.exists() => JobState::Started,
            Err(_) => JobState::NotStarted,
        }
    }

    pub fn word(&self) -> &'static str {
        match self {
            JobState::Done => "done",
            JobState::Failed { .. } => "failed",
            JobState::Started => "started",
            JobState::NotStarted => "pending",
        }
    }
}

/// The last line of a failed job's log that says something: the host's `error: ...` paragraph
/// where there is one, else its last line.
pub fn last_line(log: &Path) -> String {
    let lines = tail_lines(log);
    lines
        .iter()
        .rev()
        .find(|l| l.starts_with("error:"))
        .or(lines.last())
        .map(|l| l.chars().take(400).collect())
        .unwrap_or_else(|| "(no output)".into())
}

/// What a job that has not ended said last: its log's last line (the host's progress line while
/// it runs) and how long ago the log was written, so that a job that stalled, or died without a
/// word, reads as old news. None when the log is missing or empty.
pub fn progress(dir: &Path, now: SystemTime) -> Option<String> {
    let log = dir.join("job.log");
    let line: String = tail_lines(&log).pop()?.chars().take(300).collect();
    let age = std::fs::metadata(&log).and_then(|m| m.modified()).ok().and_then(|t| now.duration_since(t).ok());
    Some(match age {
        Some(age) => format!("{line} (log written {} ago)", ago(age)),
        None => line,
    })
}

/// The non-empty lines at the end of a log, trimmed. Only the end is read: a job's log grows for
/// hours, and what it says about the job's state (progress, the error) is at its end. Carriage
/// returns count as line ends, as a terminal shows them.
pub fn tail_lines(path: &Path) -> Vec<String> {
    const TAIL: u64 = 64 * 1024;
    let read = || -> std::io::Result<Vec<u8>> {
        let mut file = std::fs::File::open(path)?;
        let len = file.metadata()?.len();
        file.seek(SeekFrom::Start(len.saturating_sub(TAIL)))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)?;
        Ok(bytes)
    };
    let bytes = read().unwrap_or_default();
    String::from_utf8_lossy(&bytes)
        .split(['\n', '\r'])
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect()
}

/// `42 s`, `3 min 05 s`, `2 h 07 min`.
fn ago(d: Duration) -> String {
    let s = d.as_secs();
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_follow_the_files() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path();
        assert_eq!(JobState::of(p), JobState::NotStarted);
        std::fs::write(p.join("job.log"), "working\n").unwrap();
        assert_eq!(JobState::of(p), JobState::Started);
        std::fs::write(p.join("job.log"), "error: no such plugin `x`\nCaused by: y\n\n").unwrap();
        std::fs::write(p.join("exit-status"), "1\n").unwrap();
        assert_eq!(
            JobState::of(p),
            JobState::Failed { status: "1".into(), last_line: "error: no such plugin `x`".into() }
        );
        std::fs::write(p.join("exit-status"), "0\n").unwrap();
        assert!(matches!(JobState::of(p), JobState::Failed { last_line, .. } if last_line.contains("without writing")));
        std::fs::write(p.join("report.json"), "{}").unwrap();
        assert_eq!(JobState::of(p), JobState::Done);
        // Hours of progress lines before the error: the error is still the line shown.
        let mut log = "[stage 1/5] episode 1/60\r".repeat(10_000);
        log.push_str("\nerror: SUMO failed\nCaused by: x\n");
        std::fs::write(p.join("job.log"), log).unwrap();
        assert_eq!(last_line(&p.join("job.log")), "error: SUMO failed");
    }

    #[test]
    fn progress_is_the_logs_last_line_and_its_age() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path();
        assert_eq!(progress(p, SystemTime::now()), None);
        // A long log (more than the tail that is read) whose progress lines end in \r or \n.
        let mut log = "x".repeat(100_000);
        log.push_str("\n[stage 1/5] episode 1/60 running\r[stage 1/5] episode 2/60 running, eta 1h37m\r\n\n");
        std::fs::write(p.join("job.log"), &log).unwrap();
        let written = std::fs::metadata(p.join("job.log")).unwrap().modified().unwrap();
        assert_eq!(
            progress(p, written + Duration::from_secs(75)).as_deref(),
            Some("[stage 1/5] episode 2/60 running, eta 1h37m (log written 1 min 15 s ago)")
        );
        assert!(progress(p, written + Duration::from_secs(2 * 3600 + 7 * 60 + 5))
            .unwrap()
            .ends_with("(log written 2 h 07 min ago)"));
        assert!(progress(p, written + Duration::from_secs(9)).unwrap().ends_with("(log written 9 s ago)"));
        // A clock behind the file's time gives the line alone.
        assert_eq!(
            progress(p, written - Duration::from_secs(5)).as_deref(),
            Some("[stage 1/5] episode 2/60 running, eta 1h37m")
        );
        // A line cut in the middle of a multi-byte character by the tail is still read.
        let mut log = "é".repeat(40_000);
        log.push_str("\nlast words\n");
        std::fs::write(p.join("job.log"), &log).unwrap();
        assert!(progress(p, SystemTime::now()).unwrap().starts_with("last words"));
        std::fs::write(p.join("job.log"), "\n \r\n").unwrap();
        assert_eq!(progress(p, SystemTime::now()), None);
    }
}
