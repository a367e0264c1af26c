//! Safe binding of SUMO's libsumo: the simulation runs inside this process.
//!
//! libsumo holds one simulation per process and silently replaces a running one when loaded
//! again. [`Simulation`] makes that a rule the type system and a process-wide flag enforce:
//! [`Simulation::load`] fails with [`SumoError::AlreadyLoaded`] while another handle is alive,
//! and `load → close → load` works. Every call returns `Result`; C++ exceptions are caught in the
//! shim and arrive here as [`SumoError::Sumo`] with SUMO's own message.
use std::ffi::CString;
use std::marker::PhantomData;
use std::os::raw::{c_char, c_int};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

mod ffi;

/// Errors of the binding.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SumoError {
    /// SUMO raised an exception (TraCIException, ProcessError, ...); the text is SUMO's.
    #[error("SUMO: {0}")]
    Sumo(String),
    /// A second simulation was requested while one is live in this process.
    #[error("a SUMO simulation is already running in this process (libsumo runs one per process; close it first)")]
    AlreadyLoaded,
    /// A lane set registered in an earlier simulation was used in a later one.
    #[error("lane set belongs to a simulation that was closed")]
    StaleLaneSet,
    /// A Rust string could not be passed to C++.
    #[error("string {0:?} contains a NUL byte")]
    Nul(String),
    /// An output buffer has the wrong length.
    #[error("buffer of length {got} given where {expected} values are needed")]
    Length { expected: usize, got: usize },
}

pub type Result<T> = std::result::Result<T, SumoError>;

static LIVE: AtomicBool = AtomicBool::new(false);
static GENERATION: AtomicU64 = AtomicU64::new(0);

/// What [`Simulation::vehicle_speeds`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleSpeeds {
    pub mean: f64,
    pub count: usize,
    pub halted: usize,
}

/// The SUMO installation the binding was built against (`SUMO_HOME` at build time), unless the
/// `SUMO_HOME` variable says otherwise at run time. Holds `bin/` with `sumo` and `netconvert`.
pub fn sumo_home() -> PathBuf {
    std::env::var_os("SUMO_HOME").map(PathBuf::from).unwrap_or_else(|| PathBuf::from(env!("DRMARL_BUILD_SUMO_HOME")))
}

/// Path of a SUMO tool (`sumo`, `netconvert`, `netgenerate`, ...).
pub fn sumo_binary(name: &str) -> PathBuf {
    sumo_home().join("bin").join(name)
}

/// Sets what SUMO reads from the environment, once, before `main` and so before any thread
/// exists (`setenv` while another thread reads the environment is undefined behaviour):
/// SUMO_HOME, through which SUMO finds its XML schemas (without it, it warns and skips
/// validation), and PROJ_LIB for networks with a geo-projection (Monaco), whose PROJ looks
/// for the proj.db that SUMO ships. Values the user set are kept.
extern "C" fn prepare_environment() {
    if std::env::var_os("SUMO_HOME").is_none() {
        // SAFETY: runs from .init_array, before main: this process has one thread.
        unsafe { std::env::set_var("SUMO_HOME", sumo_home()) };
    }
    let proj = sumo_home().join("data/proj");
    if std::env::var_os("PROJ_LIB").is_none()
        && std::env::var_os("PROJ_DATA").is_none()
        && proj.join("proj.db").exists()
    {
        // SAFETY: as above.
        unsafe { std::env::set_var("PROJ_LIB", &proj) };
    }
}

#[used]
#[link_section = ".init_array"]
static PREPARE_ENVIRONMENT: extern "C" fn() = prepare_environment;

fn last_error() -> String {
    let mut ptr: *const c_char = std::ptr::null();
    let mut len = 0usize;
    // SAFETY: the shim writes a pointer into its thread-local error string and its length.
    unsafe {
        ffi::drm_last_error(&mut ptr, &mut len);
        let bytes = std::slice::from_raw_parts(ptr as *const u8, len);
        String::from_utf8_lossy(bytes).trim().to_string()
    }
}

fn check(status: c_int) -> Result<()> {
    match status {
        0 => Ok(()),
        _ => Err(SumoError::Sumo(last_error())),
    }
}

fn take_strings() -> Vec<String> {
    // SAFETY: reads the thread-local string list the previous shim call on this thread filled.
    unsafe {
        (0..ffi::drm_strings_len())
            .map(|i| {
                let mut ptr: *const c_char = std::ptr::null();
                let mut len = 0usize;
                ffi::drm_strings_get(i, &mut ptr, &mut len);
                String::from_utf8_lossy(std::slice::from_raw_parts(ptr as *const u8, len)).into_owned()
            })
            .collect()
    }
}

fn cstr(s: &str) -> Result<CString> {
    CString::new(s).map_err(|_| SumoError::Nul(s.to_string()))
}

fn cstrs<S: AsRef<str>>(items: &[S]) -> Result<Vec<CString>> {
    items.iter().map(|s| cstr(s.as_ref())).collect()
}

fn ptrs(items: &[CString]) -> Vec<*const c_char> {
    items.iter().map(|c| c.as_ptr()).collect()
}

/// Counters of the last simulation step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepCounts {
    pub departed: u32,
    pub arrived: u32,
    pub teleports_started: u32,
    /// Vehicles loaded (added) in the last step.
    pub loaded: u32,
    /// Vehicles in the network plus those still to be inserted (future departures included).
    pub min_expected: u32,
    /// Vehicles whose departure time has passed but that SUMO could not insert yet.
    pub pending: u32,
    /// Teleports that ended in the last step (the vehicle is back on a lane).
    pub teleports_ended: u32,
}

/// One controlled link of a traffic light: incoming lane, internal lane, outgoing lane.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Link {
    pub from: String,
    pub via: String,
    pub to: String,
}

/// One phase of a traffic-light program.
#[derive(Debug, Clone, PartialEq)]
pub struct Phase {
    pub state: String,
    pub duration: f64,
}

/// A vehicle type derived from SUMO's default passenger type.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleType {
    pub id: String,
    pub length: f64,
    pub accel: f64,
    pub decel: f64,
    /// Speed deviation of the type; `None` keeps SUMO's default.
    pub speed_dev: Option<f64>,
}

/// Which waiting time a zone read reports for the lead vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitKind {
    /// Seconds halted since the vehicle last moved (`getWaitingTime`).
    SinceLastMove,
    /// Seconds halted within SUMO's `--waiting-time-memory` (`getAccumulatedWaitingTime`).
    Accumulated,
}

/// Lanes registered once for batched reads; valid only in the simulation that made it.
#[derive(Debug, Clone)]
pub struct LaneSet {
    handle: usize,
    len: usize,
    generation: u64,
}

impl LaneSet {
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Per-lane values of a zone read (see [`Simulation::read_zone`]).
#[derive(Debug, Clone, Default)]
pub struct ZoneReading {
    pub count: Vec<f32>,
    pub halting: Vec<f32>,
    pub lead_wait: Vec<f32>,
}

impl ZoneReading {
    pub fn with_len(n: usize) -> Self {
        ZoneReading { count: vec![0.0; n], halting: vec![0.0; n], lead_wait: vec![0.0; n] }
    }
}

/// The live simulation of this process. Not `Send`: libsumo is not thread-safe.
#[derive(Debug)]
pub struct Simulation {
    generation: u64,
    closed: bool,
    _not_send: PhantomData<*const ()>,
}

/// File descriptor 2 pointed at a temporary file for a while.
struct StderrCapture {
    saved: c_int,
    path: std::path::PathBuf,
}

impl StderrCapture {
    fn start(generation: u64) -> Option<StderrCapture> {
        use std::os::fd::AsRawFd;
        let path = std::env::temp_dir().join(format!("drmarl-sumo-{}-{generation}.stderr", std::process::id()));
        let file = std::fs::File::create(&path).ok()?;
        // SAFETY: duplicating and replacing this process's own descriptor 2; `file` stays open
        // until dup2 has made fd 2 a second handle on it.
        unsafe {
            let saved = libc::dup(2);
            if saved < 0 {
                return None;
            }
            if libc::dup2(file.as_raw_fd(), 2) < 0 {
                libc::close(saved);
                return None;
            }
            Some(StderrCapture { saved, path })
        }
    }

    /// Restores stderr; what was written meanwhile.
    fn finish(self) -> String {
        // SAFETY: puts back the descriptor saved by `start` and closes the copy.
        unsafe {
            libc::dup2(self.saved, 2);
            libc::close(self.saved);
        }
        let text = std::fs::read_to_string(&self.path).unwrap_or_default();
        let _ = std::fs::remove_file(&self.path);
        text
    }
}

impl Simulation {
    /// Loads a simulation with SUMO command-line arguments, without the binary name
    /// (for example `["-n", "net.xml", "--seed", "42"]`).
    pub fn load<S: AsRef<str>>(args: &[S]) -> Result<Simulation> {
        if LIVE.compare_exchange(false, true, Ordering::SeqCst, Ordering::SeqCst).is_err() {
            return Err(SumoError::AlreadyLoaded);
        }
        // The variables SUMO reads were set before main (see `PREPARE_ENVIRONMENT`); naming
        // the static here keeps it linked into every binary that loads a simulation.
        std::hint::black_box(&PREPARE_ENVIRONMENT);
        // SUMO prints the cause of a failed load (a bad tlLogic, say) on stderr and libsumo's
        // exception only says "Process Error": what it prints while loading is caught, and
        // carried by the error (or passed on when the load succeeds).
        let generation = GENERATION.fetch_add(1, Ordering::SeqCst) + 1;
        let capture = StderrCapture::start(generation);
        let loaded = cstrs(args).and_then(|c| {
            let p = ptrs(&c);
            // SAFETY: `p` points into `c`, alive for the call.
            check(unsafe { ffi::drm_load(p.as_ptr(), p.len()) })
        });
        let said = capture.map(StderrCapture::finish).unwrap_or_default();
        match loaded {
            Ok(()) => {
                if !said.is_empty() {
                    eprint!("{said}");
                }
                Ok(Simulation { generation, closed: false, _not_send: PhantomData })
            }
            Err(e) => {
                LIVE.store(false, Ordering::SeqCst);
                let lines: Vec<&str> = said.lines().map(str::trim).filter(|l| !l.is_empty()).take(5).collect();
                Err(match e {
                    SumoError::Sumo(m) if !lines.is_empty() => SumoError::Sumo(format!("{m}: {}", lines.join(" / "))),
                    other => other,
                })
            }
        }
    }

    /// Whether libsumo reports a loaded network (false after a failed load).
    pub fn is_loaded(&self) -> Result<bool> {
        let mut out = 0;
        // SAFETY: writes one int.
        check(unsafe { ffi::drm_is_loaded(&mut out) })?;
        Ok(out != 0)
    }

    /// Ends the simulation; a new one may be loaded afterwards.
    pub fn close(mut self) -> Result<()> {
        self.close_inner()
    }

    fn close_inner(&mut self) -> Result<()> {
        if self.closed {
            return Ok(());
        }
        self.closed = true;
        // SAFETY: no arguments.
        let r = check(unsafe { ffi::drm_close() });
        LIVE.store(false, Ordering::SeqCst);
        r
    }

    /// Advances one simulation step.
    pub fn step(&mut self) -> Result<()> {
        // SAFETY: plain value argument.
        check(unsafe { ffi::drm_step(0.0) })
    }

    /// Advances until simulation time `t` (seconds).
    pub fn step_until(&mut self, t: f64) -> Result<()> {
        // SAFETY: plain value argument.
        check(unsafe { ffi::drm_step(t) })
    }

    /// Current simulation time in seconds.
    pub fn time(&self) -> Result<f64> {
        let mut t = 0.0;
        // SAFETY: writes one double.
        check(unsafe { ffi::drm_time(&mut t) })?;
        Ok(t)
    }

    pub fn step_counts(&self) -> Result<StepCounts> {
        let mut v = [0 as c_int; 7];
        // SAFETY: the shim writes exactly seven ints.
        check(unsafe { ffi::drm_step_counts(v.as_mut_ptr()) })?;
        let u = |x: c_int| x.max(0) as u32;
        Ok(StepCounts {
            departed: u(v[0]),
            arrived: u(v[1]),
            teleports_started: u(v[2]),
            loaded: u(v[3]),
            min_expected: u(v[4]),
            pending: u(v[5]),
            teleports_ended: u(v[6]),
        })
    }

    /// Vehicles that departed in the last step.
    pub fn departed_ids(&self) -> Result<Vec<String>> {
        // SAFETY: fills the string list.
        check(unsafe { ffi::drm_departed_ids() })?;
        Ok(take_strings())
    }

    /// Vehicles that arrived in the last step.
    pub fn arrived_ids(&self) -> Result<Vec<String>> {
        // SAFETY: fills the string list.
        check(unsafe { ffi::drm_arrived_ids() })?;
        Ok(take_strings())
    }

    /// Vehicles whose departure time has passed but that are not yet in the network.
    pub fn pending_ids(&self) -> Result<Vec<String>> {
        // SAFETY: fills the string list.
        check(unsafe { ffi::drm_pending_ids() })?;
        Ok(take_strings())
    }

    /// `simulation.getParameter(object, key)`, for example trip statistics.
    pub fn parameter(&self, object: &str, key: &str) -> Result<String> {
        let (o, k) = (cstr(object)?, cstr(key)?);
        // SAFETY: both strings alive for the call.
        check(unsafe { ffi::drm_sim_parameter(o.as_ptr(), k.as_ptr()) })?;
        Ok(take_strings().pop().unwrap_or_default())
    }

    /// Fastest route between two edges for a vehicle type; empty when there is none.
    pub fn find_route(&self, from: &str, to: &str, vtype: &str) -> Result<Vec<String>> {
        let (f, t, v) = (cstr(from)?, cstr(to)?, cstr(vtype)?);
        // SAFETY: strings alive for the call.
        check(unsafe { ffi::drm_find_route(f.as_ptr(), t.as_ptr(), v.as_ptr()) })?;
        Ok(take_strings())
    }

    pub fn add_route<S: AsRef<str>>(&mut self, id: &str, edges: &[S]) -> Result<()> {
        let id = cstr(id)?;
        let e = cstrs(edges)?;
        let p = ptrs(&e);
        // SAFETY: pointers into `e`, alive for the call.
        check(unsafe { ffi::drm_route_add(id.as_ptr(), p.as_ptr(), p.len()) })
    }

    pub fn define_vehicle_type(&mut self, t: &VehicleType) -> Result<()> {
        let base = cstr("DEFAULT_VEHTYPE")?;
        let id = cstr(&t.id)?;
        // SAFETY: strings alive for the call.
        check(unsafe {
            ffi::drm_vtype_define(base.as_ptr(), id.as_ptr(), t.length, t.accel, t.decel, t.speed_dev.unwrap_or(-1.0))
        })
    }

    /// Adds a vehicle on a known route departing at `depart` seconds (may be in the future).
    pub fn add_vehicle(
        &mut self,
        id: &str,
        route: &str,
        vtype: &str,
        depart: f64,
        speed_factor: Option<f64>,
    ) -> Result<()> {
        let (i, r, v) = (cstr(id)?, cstr(route)?, cstr(vtype)?);
        let d = cstr(&format!("{depart:.2}"))?;
        // SAFETY: strings alive for the call.
        check(unsafe {
            ffi::drm_vehicle_add(i.as_ptr(), r.as_ptr(), v.as_ptr(), d.as_ptr(), speed_factor.unwrap_or(-1.0))
        })
    }

    /// Vehicles currently in the network.
    pub fn vehicle_ids(&self) -> Result<Vec<String>> {
        // SAFETY: fills the string list.
        check(unsafe { ffi::drm_vehicle_ids() })?;
        Ok(take_strings())
    }

    fn vehicle_scalar(&self, id: &str, what: c_int) -> Result<f64> {
        let id = cstr(id)?;
        let mut out = 0.0;
        // SAFETY: string alive, writes one double.
        check(unsafe { ffi::drm_vehicle_scalar(id.as_ptr(), what, &mut out) })?;
        Ok(out)
    }

    pub fn vehicle_speed(&self, id: &str) -> Result<f64> {
        self.vehicle_scalar(id, 0)
    }
    pub fn vehicle_waiting_time(&self, id: &str) -> Result<f64> {
        self.vehicle_scalar(id, 1)
    }
    pub fn vehicle_accumulated_waiting_time(&self, id: &str) -> Result<f64> {
        self.vehicle_scalar(id, 2)
    }
    pub fn vehicle_lane_position(&self, id: &str) -> Result<f64> {
        self.vehicle_scalar(id, 3)
    }
    pub fn vehicle_speed_factor(&self, id: &str) -> Result<f64> {
        self.vehicle_scalar(id, 4)
    }
    pub fn vehicle_departure(&self, id: &str) -> Result<f64> {
        self.vehicle_scalar(id, 5)
    }

    /// Mean speed of the vehicles in the network (0 when empty) and their number.
    pub fn mean_vehicle_speed(&self) -> Result<(f64, usize)> {
        self.vehicle_speeds().map(|v| (v.mean, v.count))
    }

    /// Mean speed, number and halted count (speed < 0.1 m/s) of the vehicles in the network.
    pub fn vehicle_speeds(&self) -> Result<VehicleSpeeds> {
        let (mut mean, mut n, mut halted) = (0.0, 0 as c_int, 0 as c_int);
        // SAFETY: writes one double and two ints.
        check(unsafe { ffi::drm_vehicles_mean_speed(&mut mean, &mut n, &mut halted) })?;
        Ok(VehicleSpeeds { mean, count: n.max(0) as usize, halted: halted.max(0) as usize })
    }

    /// Every lane of the network, internal lanes included.
    pub fn lane_ids(&self) -> Result<Vec<String>> {
        // SAFETY: fills the string list.
        check(unsafe { ffi::drm_lane_ids() })?;
        Ok(take_strings())
    }

    fn lane_scalar(&self, id: &str, what: c_int) -> Result<f64> {
        let id = cstr(id)?;
        let mut out = 0.0;
        // SAFETY: string alive, writes one double.
        check(unsafe { ffi::drm_lane_scalar(id.as_ptr(), what, &mut out) })?;
        Ok(out)
    }

    pub fn lane_length(&self, id: &str) -> Result<f64> {
        self.lane_scalar(id, 0)
    }
    pub fn lane_max_speed(&self, id: &str) -> Result<f64> {
        self.lane_scalar(id, 1)
    }
    pub fn lane_vehicle_count(&self, id: &str) -> Result<u32> {
        Ok(self.lane_scalar(id, 2)? as u32)
    }
    pub fn lane_halting_count(&self, id: &str) -> Result<u32> {
        Ok(self.lane_scalar(id, 3)? as u32)
    }
    pub fn lane_waiting_time(&self, id: &str) -> Result<f64> {
        self.lane_scalar(id, 4)
    }
    pub fn lane_mean_speed(&self, id: &str) -> Result<f64> {
        self.lane_scalar(id, 5)
    }

    pub fn lane_edge(&self, id: &str) -> Result<String> {
        let id = cstr(id)?;
        // SAFETY: string alive for the call.
        check(unsafe { ffi::drm_lane_edge(id.as_ptr()) })?;
        Ok(take_strings().pop().unwrap_or_default())
    }

    pub fn lane_vehicle_ids(&self, id: &str) -> Result<Vec<String>> {
        let id = cstr(id)?;
        // SAFETY: string alive for the call.
        check(unsafe { ffi::drm_lane_vehicles(id.as_ptr()) })?;
        Ok(take_strings())
    }

    /// Registers lanes for batched reads. Every id is checked now.
    pub fn register_lanes<S: AsRef<str>>(&mut self, ids: &[S]) -> Result<LaneSet> {
        let c = cstrs(ids)?;
        let p = ptrs(&c);
        let mut handle = 0usize;
        // SAFETY: pointers alive for the call; writes one size_t.
        check(unsafe { ffi::drm_lane_set_register(p.as_ptr(), p.len(), &mut handle) })?;
        Ok(LaneSet { handle, len: ids.len(), generation: self.generation })
    }

    fn own(&self, set: &LaneSet) -> Result<()> {
        if set.generation != self.generation {
            return Err(SumoError::StaleLaneSet);
        }
        Ok(())
    }

    /// Halting vehicles (speed < 0.1 m/s) on each lane of the set, whole lane.
    pub fn read_halting(&self, set: &LaneSet, out: &mut [i32]) -> Result<()> {
        self.own(set)?;
        if out.len() != set.len {
            return Err(SumoError::Length { expected: set.len, got: out.len() });
        }
        // SAFETY: `out` has exactly `set.len` ints.
        check(unsafe { ffi::drm_lane_set_halting(set.handle, out.as_mut_ptr()) })
    }

    /// Per lane of the set, whole lane: vehicle count and mean speed (the speed limit when empty).
    pub fn read_traffic(&self, set: &LaneSet, vehicles: &mut [f32], speed: &mut [f32]) -> Result<()> {
        self.own(set)?;
        for len in [vehicles.len(), speed.len()] {
            if len != set.len {
                return Err(SumoError::Length { expected: set.len, got: len });
            }
        }
        // SAFETY: both buffers have exactly `set.len` floats.
        check(unsafe { ffi::drm_lane_set_traffic(set.handle, vehicles.as_mut_ptr(), speed.as_mut_ptr()) })
    }

    /// Mean speed, number and halted count of the vehicles on the lanes of `set`, from the lanes'
    /// mean speeds and vehicle counts (one call per lane instead of one per vehicle). Over every
    /// lane of the network it equals [`Simulation::vehicle_speeds`] while every vehicle is on
    /// exactly one lane.
    pub fn lane_speeds(&self, set: &LaneSet) -> Result<VehicleSpeeds> {
        self.own(set)?;
        let (mut sum, mut n, mut halted) = (0.0, 0 as c_int, 0 as c_int);
        // SAFETY: writes one double and two ints.
        check(unsafe { ffi::drm_lane_set_speed_sum(set.handle, &mut sum, &mut n, &mut halted) })?;
        let count = n.max(0) as usize;
        Ok(VehicleSpeeds {
            mean: if count == 0 { 0.0 } else { sum / count as f64 },
            count,
            halted: halted.max(0) as usize,
        })
    }

    /// CO₂ emitted in the last step by the vehicles on the set's lanes, in mg (SUMO's emission
    /// model for each vehicle's class; HBEFA by default).
    pub fn lane_co2_mg(&self, set: &LaneSet) -> Result<f64> {
        self.own(set)?;
        let mut out = 0.0;
        // SAFETY: writes one double.
        check(unsafe { ffi::drm_lane_set_co2(set.handle, &mut out) })?;
        Ok(out)
    }

    /// Per lane of the set, over vehicles within `zone[i]` metres of the stop line: their number,
    /// those slower than `halt_speed`, and the waiting time of the lead vehicle.
    pub fn read_zone(
        &self,
        set: &LaneSet,
        zone: &[f64],
        halt_speed: f64,
        wait: WaitKind,
        out: &mut ZoneReading,
    ) -> Result<()> {
        self.own(set)?;
        for len in [zone.len(), out.count.len(), out.halting.len(), out.lead_wait.len()] {
            if len != set.len {
                return Err(SumoError::Length { expected: set.len, got: len });
            }
        }
        let kind = match wait {
            WaitKind::SinceLastMove => 0,
            WaitKind::Accumulated => 1,
        };
        // SAFETY: every buffer has exactly `set.len` elements (checked above).
        check(unsafe {
            ffi::drm_lane_set_zone(
                set.handle,
                zone.as_ptr(),
                halt_speed,
                kind,
                out.count.as_mut_ptr(),
                out.halting.as_mut_ptr(),
                out.lead_wait.as_mut_ptr(),
            )
        })
    }

    /// Traffic-light ids.
    pub fn tls_ids(&self) -> Result<Vec<String>> {
        // SAFETY: fills the string list.
        check(unsafe { ffi::drm_tls_ids() })?;
        Ok(take_strings())
    }

    /// Controlled links in link-index order (an index without a link has empty lane ids).
    pub fn tls_links(&self, tls: &str) -> Result<Vec<Link>> {
        let id = cstr(tls)?;
        // SAFETY: string alive for the call.
        check(unsafe { ffi::drm_tls_links(id.as_ptr()) })?;
        let s = take_strings();
        Ok(s.chunks_exact(3).map(|c| Link { from: c[0].clone(), via: c[1].clone(), to: c[2].clone() }).collect())
    }

    /// Phases of the program the light is running now.
    pub fn tls_phases(&self, tls: &str) -> Result<Vec<Phase>> {
        let id = cstr(tls)?;
        let mut n = 0usize;
        let mut durations = vec![0.0f64; 256];
        // SAFETY: `durations` holds `cap` doubles; the shim writes at most that many.
        check(unsafe { ffi::drm_tls_phases(id.as_ptr(), durations.as_mut_ptr(), durations.len(), &mut n) })?;
        let states = take_strings();
        Ok(states
            .into_iter()
            .enumerate()
            .map(|(i, state)| Phase { state, duration: durations.get(i).copied().unwrap_or(f64::NAN) })
            .collect())
    }

    pub fn set_tls_state(&mut self, tls: &str, state: &str) -> Result<()> {
        let (t, s) = (cstr(tls)?, cstr(state)?);
        // SAFETY: strings alive for the call.
        check(unsafe { ffi::drm_tls_set_state(t.as_ptr(), s.as_ptr()) })
    }

    pub fn tls_state(&self, tls: &str) -> Result<String> {
        let t = cstr(tls)?;
        // SAFETY: string alive for the call.
        check(unsafe { ffi::drm_tls_state(t.as_ptr()) })?;
        Ok(take_strings().pop().unwrap_or_default())
    }
}

impl Drop for Simulation {
    fn drop(&mut self) {
        let _ = self.close_inner();
    }
}
