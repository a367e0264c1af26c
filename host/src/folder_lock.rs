//! One command at a time per output folder.
//!
//! Two commands writing one folder (two shells, or a sweep started twice) would interleave
//! checkpoints, curves and reports that each expects to own. A command that writes a folder
//! holds an exclusive `flock` on `<folder>/.drmarl.lock` while it runs; a second one is refused
//! at once, naming the holder. The kernel drops the lock when the holder ends, however it ends
//! (SIGKILL included), so a lock never goes stale and resuming after a crash just works.
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

/// The lock file inside a locked folder.
pub const LOCK_FILE: &str = ".drmarl.lock";

#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error(
        "{} is in use by another drmarl command ({holder}); wait for it to end, or give another output folder",
        dir.display()
    )]
    Busy { dir: PathBuf, holder: String },
    #[error("{} is a file, not a folder: an output folder (--out) was expected there", .0.display())]
    NotAFolder(PathBuf),
    // The cause is part of the message, not a `source`: `{:#}` would print it twice.
    #[error("locking {}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
}

/// Held while a command writes its folder; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    dir: PathBuf,
}

impl FolderLock {
    /// Locks `dir` (created if missing) for this process, recording its pid, host and command
    /// line for whoever is refused next.
    pub fn acquire(dir: &Path) -> Result<FolderLock, LockError> {
        FolderLock::acquire_as(dir, &this_command())
    }

    /// [`FolderLock::acquire`], recording `what` as the command.
    pub fn acquire_as(dir: &Path, what: &str) -> Result<FolderLock, LockError> {
        let path = dir.join(LOCK_FILE);
        let io = |error| LockError::Io { path: path.clone(), error };
        if dir.exists() && !dir.is_dir() {
            return Err(LockError::NotAFolder(dir.to_path_buf()));
        }
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut file =
            OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io)?;
        let mut rc = try_flock(&file, libc::LOCK_EX);
        // `holder` probes with a shared lock held for an instant: a command starting in that
        // instant waits it out instead of being refused. A real holder holds for the whole run.
        for _ in 0..PROBE_RETRIES {
            if rc.as_ref().err().and_then(|e| e.raw_os_error()) != Some(libc::EWOULDBLOCK) {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
            rc = try_flock(&file, libc::LOCK_EX);
        }
        if let Err(err) = rc {
            return match err.raw_os_error() {
                Some(libc::EWOULDBLOCK) => Err(LockError::Busy { dir: dir.to_path_buf(), holder: record(&mut file) }),
                // A file system without locks (some network mounts): go on unguarded rather
                // than refuse to run at all.
                Some(libc::ENOLCK) | Some(libc::ENOTSUP) => {
                    eprintln!(
                        "warning: {} cannot be locked here ({err}); nothing stops a second command writing it",
                        dir.display()
                    );
                    Ok(FolderLock { _file: file, dir: dir.to_path_buf() })
                }
                _ => Err(io(err)),
            };
        }
        let who = format!("pid {} on {}, {what}", std::process::id(), hostname());
        file.set_len(0).and_then(|_| file.rewind()).and_then(|_| file.write_all(who.as_bytes())).map_err(io)?;
        Ok(FolderLock { _file: file, dir: dir.to_path_buf() })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

const PROBE_RETRIES: usize = 4;

/// flock without waiting on a descriptor this process owns.
fn try_flock(file: &File, how: libc::c_int) -> std::io::Result<()> {
    // SAFETY: flock takes a file descriptor and flags, and touches no memory of this process.
    let rc = unsafe { libc::flock(file.as_raw_fd(), how | libc::LOCK_NB) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The record of the command writing `dir` now (`pid … on …, host run …`), or `None` when no
/// command holds it: a folder that was never locked, or whose command ended, however it ended.
/// Nothing is created; the probe holds a shared lock for an instant.
pub fn holder(dir: &Path) -> Option<String> {
    let mut file = File::open(dir.join(LOCK_FILE)).ok()?;
    match try_flock(&file, libc::LOCK_SH) {
        Ok(()) => None, // released when `file` closes
        Err(e) if e.raw_os_error() == Some(libc::EWOULDBLOCK) => Some(record(&mut file)),
        Err(_) => None,
    }
}

/// The holder's record in an open lock file.
fn record(file: &mut File) -> String {
    let mut text = String::new();
    let _ = file.read_to_string(&mut text);
    match text.trim() {
        "" => "its pid is not recorded".into(),
        t => t.to_string(),
    }
}

/// The process part of a holder's record, `pid N on HOST`, without its command line.
pub fn process_of(record: &str) -> &str {
    record.split_once(", ").map_or(record, |(process, _)| process)
}

/// This process's command line, as a lock records it: `host train --resume out/run`.
fn this_command() -> String {
    let mut args = std::env::args();
    let exe = args.next().map(|a| Path::new(&a).file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or(a));
    let line: Vec<String> = exe.into_iter().chain(args).collect();
    let line = line.join(" ");
    // A lock file is read back into one error line; a sweep's long argument lists are cut.
    match line.char_indices().nth(300) {
        Some((i, _)) => format!("{}…", &line[..i]),
        None => line,
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "this host".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_on_a_held_folder_is_refused_naming_the_holder_and_freed_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let first = FolderLock::acquire_as(&run, "host train --out run").unwrap();
        assert!(run.join(LOCK_FILE).exists());
        // flock locks belong to the open file, so a second open in this process conflicts too.
        match FolderLock::acquire_as(&run, "host eval --out run") {
            Err(e @ LockError::Busy { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains(&format!("pid {}", std::process::id())), "{msg}");
                assert!(msg.contains("host train --out run"), "{msg}");
                assert!(msg.contains("run is in use"), "{msg}");
            }
            other => panic!("expected Busy, got {other:?}"),
        }
        drop(first);
        let again = FolderLock::acquire_as(&run, "host eval --out run").unwrap();
        // The record is the new holder's, not a leftover of the first.
        let text = std::fs::read_to_string(run.join(LOCK_FILE)).unwrap();
        assert!(text.ends_with("host eval --out run"), "{text}");
        assert_eq!(again.dir(), run);
    }

    #[test]
    fn the_holder_is_known_while_it_holds_and_a_probe_does_not_block_a_new_holder() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        assert_eq!(holder(&run), None, "a folder that does not exist");
        assert!(!run.exists(), "probing creates nothing");
        let lock = FolderLock::acquire_as(&run, "host run --out run").unwrap();
        let who = holder(&run).unwrap();
        assert!(who.starts_with(&format!("pid {} on ", std::process::id())) && who.ends_with("host run --out run"));
        assert_eq!(process_of(&who), format!("pid {} on {}", std::process::id(), hostname()));
        drop(lock);
        assert_eq!(holder(&run), None, "the record stays, the lock does not");
        // A command starting while a probe holds its shared lock waits it out.
        let probe = File::open(run.join(LOCK_FILE)).unwrap();
        try_flock(&probe, libc::LOCK_SH).unwrap();
        let release = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(60));
            drop(probe);
        });
        assert!(FolderLock::acquire_as(&run, "host run").is_ok());
        release.join().unwrap();
    }

    #[test]
    fn folders_are_locked_independently() {
        let dir = tempfile::tempdir().unwrap();
        let _outer = FolderLock::acquire_as(dir.path(), "host run").unwrap();
        let _inner = FolderLock::acquire_as(&dir.path().join("phase1"), "phase I").unwrap();
        assert!(FolderLock::acquire_as(&dir.path().join("phase2"), "phase II").is_ok());
    }

    #[test]
    fn a_folder_that_cannot_be_created_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("plain-file");
        std::fs::write(&file, "x").unwrap();
        let e = FolderLock::acquire_as(&file.join("run"), "host run").unwrap_err();
        assert!(matches!(e, LockError::Io { .. }), "{e:?}");
        assert!(e.to_string().contains("plain-file"), "{e}");
        let chain = format!("{:#}", anyhow::Error::from(e));
        assert_eq!(chain.matches("Not a directory").count(), 1, "the cause once: {chain}");
        let e = FolderLock::acquire_as(&file, "host run").unwrap_err();
        assert!(matches!(e, LockError::NotAFolder(_)), "{e:?}");
        assert!(e.to_string().contains("plain-file is a file, not a folder"), "{e}");
    }
}
