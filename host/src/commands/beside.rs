//! A phase trained by a second `host` process while this one trains others.
//!
//! `host run` trains the random-mixture ablation this way beside Phases II–III when the machine
//! has the cores for both: the two branches start from Phase I and from nothing else. The phase
//! is prepared here first, so a bad setting fails before anything runs and the folder holds its
//! phase.json; the second process then runs `host train --resume DIR`, which reads that spec
//! back: the seeds, schedule and checkpoints are those this process would have used, so the
//! results do not depend on where the phase ran.
use anyhow::{bail, Context, Result};
use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use super::progress::{Stage, WaitProgress};
use host::sweep::state;

/// How often the waiting leader looks at the second process.
const POLL: Duration = Duration::from_millis(250);

/// A phase running in a second process; stopped when dropped before it ended.
pub struct Beside {
    child: Option<Child>,
    dir: PathBuf,
    log: PathBuf,
    stage: Stage,
}

/// Where the second process writes: `<dir>.log` beside the phase folder (appended to on a rerun).
pub fn log_path(dir: &Path) -> PathBuf {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "phase".into());
    dir.with_file_name(format!("{name}.log"))
}

impl Beside {
    /// Starts `host train --resume dir` (a folder [`host::phases::prepare`] has written) in a
    /// second process that dies with this one.
    pub fn start(dir: &Path, step_timeout: Duration, stage: Stage) -> Result<Beside> {
        let log = log_path(dir);
        let mut file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .with_context(|| format!("opening {}", log.display()))?;
        let (mut cmd, exe) = host::worker::own_binary();
        cmd.arg("train")
            .arg("--resume")
            .arg(dir)
            .arg("--step-timeout")
            .arg(step_timeout.as_secs().to_string())
            .stdin(Stdio::null())
            .stdout(file.try_clone().with_context(|| format!("opening {}", log.display()))?)
            .stderr(file.try_clone().with_context(|| format!("opening {}", log.display()))?);
        die_with_parent(&mut cmd);
        let child =
            cmd.spawn().with_context(|| format!("starting {} train --resume {}", exe.display(), dir.display()))?;
        // A header, so that the log of a rerun says where each attempt begins.
        let _ = writeln!(
            file,
            "--- host train --resume {} (process {}), started by host run (process {})",
            dir.display(),
            child.id(),
            std::process::id()
        );
        eprintln!(
            "[{}] trains beside the next stages in process {} (its log: {}; --workers 1 runs it after them)",
            stage.label(),
            child.id(),
            log.display()
        );
        Ok(Beside { child: Some(child), dir: dir.to_path_buf(), log, stage })
    }

    /// Waits for the phase to end, showing its last progress line; its folder when it succeeded,
    /// else an error with its last words.
    pub fn wait(mut self) -> Result<PathBuf> {
        let Some(mut child) = self.child.take() else {
            bail!("{} is not running", self.stage.what);
        };
        let mut shown = WaitProgress::new(&self.stage);
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break s,
                Ok(None) => {
                    shown.line(&last_progress(&self.log));
                    std::thread::sleep(POLL);
                }
                Err(e) => {
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(e).context(format!("waiting for {}", self.stage.what));
                }
            }
        };
        shown.finish();
        if !status.success() {
            let said = state::last_line(&self.log);
            let said = said.strip_prefix("error: ").unwrap_or(&said);
            bail!(
                "{}, trained in a second process, ended with {status}: {said}\n(its log: {}; rerunning the command resumes it from its last checkpoint, or `host train --resume {}` alone)",
                self.stage.what,
                self.log.display(),
                self.dir.display()
            );
        }
        // Its summary line ("… episodes 1..60: mean queue …") for this command's own output.
        if let Some(summary) = state::tail_lines(&self.log).iter().rev().find(|l| l.contains("output in ")) {
            eprintln!("{summary}");
        }
        Ok(self.dir.clone())
    }
}

impl Drop for Beside {
    /// This command failed or was stopped first: the second process stops too (its checkpoints
    /// are written atomically, so the phase resumes from the last one on a rerun).
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
                eprintln!(
                    "[{}] stopped at its last checkpoint; rerunning the command resumes it (its log: {})",
                    self.stage.label(),
                    self.log.display()
                );
            }
            let _ = child.wait();
        }
    }
}

/// The second process gets SIGKILL when this one ends, however it ends, so that no phase goes
/// on writing a folder that a rerun would resume at the same time.
fn die_with_parent(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: prctl and getppid are async-signal-safe; the closure allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have ended between fork and prctl.
            if libc::getppid() != parent {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
}

/// The second process's last progress line, without its own `[stage 1/1 · …]` label.
fn last_progress(log: &Path) -> String {
    let lines = state::tail_lines(log);
    let Some(line) = lines.iter().rev().find(|l| l.starts_with('[')) else {
        return "starting".into();
    };
    let rest = line.split_once("] ").map_or(line.as_str(), |(_, rest)| rest);
    rest.chars().take(300).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_sits_beside_the_phase_folder() {
        assert_eq!(
            log_path(Path::new("out/run/ablation-random-mixture")),
            Path::new("out/run/ablation-random-mixture.log")
        );
        assert_eq!(log_path(Path::new("ab")), Path::new("ab.log"));
    }

    #[test]
    fn the_last_progress_line_loses_its_own_stage_label() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("ab.log");
        assert_eq!(last_progress(&log), "starting");
        std::fs::write(
            &log,
            "--- host train --resume ab (process 7)\n[stage 1/1 · ablation (random-mixture) of `ppo`] episode 3/60: queue 41.2, elapsed 1m\nsome warning\n",
        )
        .unwrap();
        assert_eq!(last_progress(&log), "episode 3/60: queue 41.2, elapsed 1m");
    }
}
