//! Raw declarations of the C++ shim (`cpp/shim.cpp`). Every function returns a status code:
//! 0 = ok, 1 = TraCIException, 2 = other std::exception, 3 = unknown exception, 4 = bad handle.
use std::os::raw::{c_char, c_int};

extern "C" {
    pub fn drm_last_error(ptr: *mut *const c_char, len: *mut usize);
    pub fn drm_strings_len() -> usize;
    pub fn drm_strings_get(i: usize, ptr: *mut *const c_char, len: *mut usize);

    pub fn drm_load(argv: *const *const c_char, argc: usize) -> c_int;
    pub fn drm_is_loaded(out: *mut c_int) -> c_int;
    pub fn drm_close() -> c_int;
    pub fn drm_step(until: f64) -> c_int;
    pub fn drm_time(out: *mut f64) -> c_int;
    pub fn drm_step_counts(out: *mut c_int) -> c_int;
    pub fn drm_departed_ids() -> c_int;
    pub fn drm_arrived_ids() -> c_int;
    pub fn drm_pending_ids() -> c_int;
    pub fn drm_sim_parameter(obj: *const c_char, key: *const c_char) -> c_int;
    pub fn drm_find_route(from: *const c_char, to: *const c_char, vtype: *const c_char) -> c_int;

    pub fn drm_route_add(id: *const c_char, edges: *const *const c_char, n: usize) -> c_int;
    pub fn drm_vtype_define(
        base: *const c_char,
        id: *const c_char,
        length: f64,
        accel: f64,
        decel: f64,
        speed_dev: f64,
    ) -> c_int;
    pub fn drm_vehicle_add(
        id: *const c_char,
        route: *const c_char,
        vtype: *const c_char,
        depart: *const c_char,
        speed_factor: f64,
    ) -> c_int;
    pub fn drm_vehicle_ids() -> c_int;
    pub fn drm_vehicle_scalar(id: *const c_char, what: c_int, out: *mut f64) -> c_int;
    pub fn drm_vehicles_mean_speed(mean: *mut f64, count: *mut c_int, halted: *mut c_int) -> c_int;

    pub fn drm_lane_ids() -> c_int;
    pub fn drm_lane_scalar(id: *const c_char, what: c_int, out: *mut f64) -> c_int;
    pub fn drm_lane_edge(id: *const c_char) -> c_int;
    pub fn drm_lane_vehicles(id: *const c_char) -> c_int;
    pub fn drm_lane_set_register(ids: *const *const c_char, n: usize, handle: *mut usize) -> c_int;
    pub fn drm_lane_set_halting(handle: usize, out: *mut c_int) -> c_int;
    pub fn drm_lane_set_traffic(handle: usize, vehicles: *mut f32, speed: *mut f32) -> c_int;
    pub fn drm_lane_set_co2(handle: usize, out: *mut f64) -> c_int;
    pub fn drm_lane_set_speed_sum(handle: usize, sum: *mut f64, count: *mut c_int, halted: *mut c_int) -> c_int;
    pub fn drm_lane_set_zone(
        handle: usize,
        zone: *const f64,
        halt_speed: f64,
        wait_kind: c_int,
        count: *mut f32,
        halting: *mut f32,
        lead_wait: *mut f32,
    ) -> c_int;

    pub fn drm_tls_ids() -> c_int;
    pub fn drm_tls_links(tls: *const c_char) -> c_int;
    pub fn drm_tls_phases(tls: *const c_char, durations: *mut f64, cap: usize, n: *mut usize) -> c_int;
    pub fn drm_tls_set_state(tls: *const c_char, state: *const c_char) -> c_int;
    pub fn drm_tls_state(tls: *const c_char) -> c_int;
}
