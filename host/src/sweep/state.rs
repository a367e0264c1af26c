//! What a job's folder says about it: the job script writes `exit-status` when the command
//! ends, and a finished command leaves its `report.json`.
use std::path::Path;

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

/// The last line of a log that says something (the host's `error: ...` paragraph, usually).
pub fn last_line(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    lines
        .iter()
        .rev()
        .find(|l| l.starts_with("error:"))
        .or(lines.last())
        .map(|l| l.chars().take(400).collect())
        .unwrap_or_else(|| "(no output)".into())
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
    }
}
