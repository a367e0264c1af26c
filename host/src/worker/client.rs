//! The leader's handle on one worker process: spawn it, say hello, send requests, receive
//! responses with a deadline, and keep the last lines it printed for error messages.
//!
//! Every worker's responses arrive through one channel shared by a [`Fleet`] (each tagged with
//! the worker's slot), so the leader can wait on whichever worker answers first.
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::os::fd::{AsRawFd, OwnedFd};
use std::os::unix::net::UnixStream;
use std::process::{Child, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::protocol::{read_frame, write_frame, FrameError, Request, Response};
use super::PROTOCOL_VERSION;

/// Lines of a worker's output kept for messages.
const TAIL_LINES: usize = 12;

#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error("could not start a worker ({exe}): {cause}")]
    Spawn { exe: String, cause: std::io::Error },
    #[error("worker {slot} (pid {pid}) died{}", tail_note(.tail))]
    Died { slot: usize, pid: u32, tail: String },
    #[error("worker {slot} (pid {pid}) did not answer within {seconds} s; it was stopped{}", tail_note(.tail))]
    Timeout { slot: usize, pid: u32, seconds: u64, tail: String },
    #[error("worker {slot} (pid {pid}): {message}")]
    Protocol { slot: usize, pid: u32, message: String },
    /// A request failed inside the worker in a way a rerun would repeat.
    #[error("{message}")]
    Failed { message: String },
}

fn tail_note(tail: &str) -> String {
    if tail.trim().is_empty() {
        " (it printed nothing)".into()
    } else {
        format!("; its last output:\n{tail}")
    }
}

/// (slot, generation of the worker in it, what it sent).
type Message = (usize, u64, Result<Response, FrameError>);

/// The leader's end of a worker's socket. Writes use `send(MSG_NOSIGNAL)`: a worker that died
/// is an `EPIPE` error to handle, not a SIGPIPE that would end the leader.
pub struct Channel(UnixStream);

impl Write for Channel {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        // SAFETY: sends from a valid buffer on a socket this struct owns.
        let n = unsafe { libc::send(self.0.as_raw_fd(), buf.as_ptr().cast(), buf.len(), libc::MSG_NOSIGNAL) };
        if n < 0 {
            Err(std::io::Error::last_os_error())
        } else {
            Ok(n as usize)
        }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// One running worker.
pub struct Worker {
    pub slot: usize,
    pub pid: u32,
    child: Child,
    stdin: BufWriter<Channel>,
    tail: Arc<Mutex<VecDeque<String>>>,
    /// Which start of this slot it is: answers of an earlier, dead worker are ignored.
    generation: u64,
    /// When the request in flight was sent.
    busy_since: Option<Instant>,
}

impl Worker {
    /// What the worker printed last.
    pub fn tail(&self) -> String {
        self.tail.lock().map(|t| t.iter().cloned().collect::<Vec<_>>().join("\n")).unwrap_or_default()
    }

    fn send(&mut self, req: &Request) -> Result<(), WorkerError> {
        write_frame(&mut self.stdin, req).map_err(|_| WorkerError::Died {
            slot: self.slot,
            pid: self.pid,
            tail: self.tail(),
        })
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = write_frame(&mut self.stdin, &Request::Shutdown);
        // A worker that does not leave when asked is stopped.
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.kill();
    }
}

/// Workers whose answers share one channel.
pub struct Fleet {
    tx: Sender<Message>,
    rx: Receiver<Message>,
    pub workers: Vec<Option<Worker>>,
    /// Answers that arrived while the leader waited for another worker.
    pending: VecDeque<Message>,
    generations: u64,
    /// How long a worker may take to answer one request.
    pub timeout: Duration,
}

impl Fleet {
    pub fn new(slots: usize, timeout: Duration) -> Fleet {
        let (tx, rx) = channel();
        Fleet { tx, rx, workers: (0..slots).map(|_| None).collect(), pending: VecDeque::new(), generations: 0, timeout }
    }

    /// Starts a worker in `slot` (replacing a dead one) and checks its protocol version.
    pub fn spawn(&mut self, slot: usize) -> Result<(), WorkerError> {
        if let Some(mut old) = self.workers[slot].take() {
            old.kill();
        }
        let (mut cmd, exe) = super::own_binary();
        let spawn_err = |cause| WorkerError::Spawn { exe: exe.display().to_string(), cause };
        // One socket is the worker's stdin and stdout; the leader keeps the other end.
        let (ours, theirs) = UnixStream::pair().map_err(spawn_err)?;
        let theirs_out = theirs.try_clone().map_err(spawn_err)?;
        cmd.arg("worker")
            .stdin(Stdio::from(OwnedFd::from(theirs)))
            .stdout(Stdio::from(OwnedFd::from(theirs_out)))
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(spawn_err)?;
        let pid = child.id();
        let reader = ours.try_clone().map_err(spawn_err)?;
        let Some(stderr) = child.stderr.take() else {
            return Err(WorkerError::Protocol { slot, pid, message: "its stderr could not be opened".into() });
        };
        let stdin = Channel(ours);
        let stdout = reader;
        let tail = Arc::new(Mutex::new(VecDeque::new()));
        let t = Arc::clone(&tail);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Ok(mut t) = t.lock() {
                    if t.len() == TAIL_LINES {
                        t.pop_front();
                    }
                    t.push_back(line);
                }
            }
        });
        let tx = self.tx.clone();
        self.generations += 1;
        let generation = self.generations;
        std::thread::spawn(move || {
            let mut r = BufReader::new(stdout);
            loop {
                let msg = read_frame::<Response>(&mut r);
                let end = msg.is_err();
                if tx.send((slot, generation, msg)).is_err() || end {
                    return;
                }
            }
        });
        let w = Worker { slot, pid, child, stdin: BufWriter::new(stdin), tail, generation, busy_since: None };
        self.workers[slot] = Some(w);
        self.send(slot, &Request::Hello { version: PROTOCOL_VERSION })?;
        match self.wait(slot) {
            Ok(Response::Ready { version, .. }) if version == PROTOCOL_VERSION => Ok(()),
            Ok(Response::Ready { version, .. }) => {
                Err(self.protocol(slot, format!("it speaks protocol {version}, the leader {PROTOCOL_VERSION}")))
            }
            Ok(other) => Err(self.protocol(slot, format!("answered {other:?} to Hello"))),
            Err(WorkerError::Failed { message }) => {
                Err(self.protocol(slot, format!("{message} (is it another build of the host?)")))
            }
            Err(e) => Err(e),
        }
    }

    fn protocol(&self, slot: usize, message: String) -> WorkerError {
        let pid = self.workers[slot].as_ref().map_or(0, |w| w.pid);
        WorkerError::Protocol { slot, pid, message }
    }

    fn worker(&mut self, slot: usize) -> &mut Worker {
        self.workers[slot].as_mut().unwrap_or_else(|| unreachable!("slot {slot} holds a worker"))
    }

    /// Sends a request to the worker in `slot` without waiting.
    pub fn send(&mut self, slot: usize, req: &Request) -> Result<(), WorkerError> {
        let w = self.worker(slot);
        w.busy_since = Some(Instant::now());
        w.send(req)
    }

    /// Sends and waits for the answer of one worker (answers of others are not expected).
    pub fn call(&mut self, slot: usize, req: &Request) -> Result<Response, WorkerError> {
        self.send(slot, req)?;
        self.wait(slot)
    }

    /// Waits for the answer of the worker in `slot`; answers of others are kept for [`Fleet::next_answer`].
    pub fn wait(&mut self, slot: usize) -> Result<Response, WorkerError> {
        loop {
            let since = self.workers[slot].as_ref().and_then(|w| w.busy_since);
            let Some(since) = since else {
                return Err(WorkerError::Failed { message: format!("worker {slot} has no request in flight") });
            };
            if let Some(i) = self.pending.iter().position(|m| m.0 == slot) {
                let (_, generation, msg) = self.pending.remove(i).unwrap_or_else(|| unreachable!("found"));
                if let Some(r) = self.accept(slot, generation, msg) {
                    return r;
                }
                continue;
            }
            let left = (since + self.timeout).saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok((s, generation, msg)) if s == slot => {
                    if let Some(r) = self.accept(slot, generation, msg) {
                        return r;
                    }
                }
                Ok(other) => self.pending.push_back(other),
                Err(RecvTimeoutError::Timeout) => return Err(self.time_out(slot)),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(WorkerError::Failed { message: "every worker channel closed".into() })
                }
            }
        }
    }

    /// The next answer of any busy worker: (slot, its response or why there is none). A worker
    /// that died or timed out is stopped and its slot emptied; the caller may `spawn` it again.
    pub fn next_answer(&mut self) -> Result<(usize, Result<Response, WorkerError>), WorkerError> {
        loop {
            if let Some((slot, generation, msg)) = self.pending.pop_front() {
                if let Some(r) = self.accept(slot, generation, msg) {
                    return Ok((slot, r));
                }
                continue;
            }
            // The busy worker whose deadline comes first.
            let Some((first, since)) =
                self.workers.iter().flatten().filter_map(|w| w.busy_since.map(|t| (w.slot, t))).min_by_key(|(_, t)| *t)
            else {
                return Err(WorkerError::Failed { message: "no worker has a request in flight".into() });
            };
            let left = (since + self.timeout).saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok((slot, generation, msg)) => {
                    if let Some(r) = self.accept(slot, generation, msg) {
                        return Ok((slot, r));
                    }
                }
                Err(RecvTimeoutError::Timeout) => return Ok((first, Err(self.time_out(first)))),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(WorkerError::Failed { message: "every worker channel closed".into() })
                }
            }
        }
    }

    /// An answer of the current worker in `slot`, or `None` for a stale one (an earlier worker).
    fn accept(
        &mut self,
        slot: usize,
        generation: u64,
        msg: Result<Response, FrameError>,
    ) -> Option<Result<Response, WorkerError>> {
        let w = self.workers[slot].as_mut().filter(|w| w.generation == generation)?;
        w.busy_since = None;
        Some(self.outcome(slot, msg))
    }

    fn time_out(&mut self, slot: usize) -> WorkerError {
        let mut w = self.workers[slot].take().unwrap_or_else(|| unreachable!("a busy slot holds a worker"));
        w.kill();
        WorkerError::Timeout { slot, pid: w.pid, seconds: self.timeout.as_secs(), tail: w.tail() }
    }

    fn outcome(&mut self, slot: usize, msg: Result<Response, FrameError>) -> Result<Response, WorkerError> {
        match msg {
            Ok(Response::Failed { message }) => Err(WorkerError::Failed { message }),
            Ok(r) => Ok(r),
            Err(FrameError::Closed | FrameError::Io(_)) => {
                let mut w = self.workers[slot].take().unwrap_or_else(|| unreachable!("slot {slot} holds a worker"));
                // The stderr thread may still be draining; give it a moment for the last lines.
                std::thread::sleep(Duration::from_millis(50));
                let tail = w.tail();
                w.kill();
                Err(WorkerError::Died { slot, pid: w.pid, tail })
            }
            Err(e) => Err(self.protocol(slot, e.to_string())),
        }
    }
}
