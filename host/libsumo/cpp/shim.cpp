// C ABI over libsumo's C++ API.
//
// Every entry point catches every exception (TraCIException, ProcessError, std::exception, ...) and
// turns it into a status code plus a thread-local message, so no C++ exception unwinds into Rust.
// Functions that return strings fill a thread-local string list that Rust reads right after the call.
#include <libsumo/libsumo.h>

#include <cstring>
#include <exception>
#include <string>
#include <vector>

namespace {

thread_local std::string g_error;
thread_local std::vector<std::string> g_strings;

// Lane sets registered once and read in one call per step (the hot path).
std::vector<std::vector<std::string>> g_lane_sets;

enum Status { OK = 0, TRACI_ERROR = 1, STD_ERROR = 2, UNKNOWN_ERROR = 3, BAD_HANDLE = 4 };

template <typename F>
int guarded(F&& f) {
    try {
        f();
        return OK;
    } catch (const libsumo::TraCIException& e) {
        g_error = e.what();
        return TRACI_ERROR;
    } catch (const std::exception& e) {
        g_error = e.what();
        return STD_ERROR;
    } catch (...) {
        g_error = "unknown C++ exception";
        return UNKNOWN_ERROR;
    }
}

void set_strings(std::vector<std::string> v) { g_strings = std::move(v); }

}  // namespace

extern "C" {

// ---- error and string-list access -------------------------------------------------------------

void drm_last_error(const char** ptr, size_t* len) {
    *ptr = g_error.data();
    *len = g_error.size();
}

size_t drm_strings_len() { return g_strings.size(); }

void drm_strings_get(size_t i, const char** ptr, size_t* len) {
    const std::string& s = g_strings[i];
    *ptr = s.data();
    *len = s.size();
}

// ---- simulation -------------------------------------------------------------------------------

int drm_load(const char* const* argv, size_t argc) {
    return guarded([&] {
        std::vector<std::string> args(argv, argv + argc);
        libsumo::Simulation::load(args);
    });
}

int drm_is_loaded(int* out) {
    return guarded([&] { *out = libsumo::Simulation::isLoaded() ? 1 : 0; });
}

int drm_close() {
    return guarded([&] {
        g_lane_sets.clear();
        libsumo::Simulation::close();
    });
}

int drm_step(double until) {
    return guarded([&] { libsumo::Simulation::step(until); });
}

int drm_time(double* out) {
    return guarded([&] { *out = libsumo::Simulation::getTime(); });
}

// Counters of the last step: departed, arrived, starting teleports, loaded, min expected,
// pending (waiting for insertion).
int drm_step_counts(int* out) {
    return guarded([&] {
        out[0] = libsumo::Simulation::getDepartedNumber();
        out[1] = libsumo::Simulation::getArrivedNumber();
        out[2] = libsumo::Simulation::getStartingTeleportNumber();
        out[3] = libsumo::Simulation::getLoadedNumber();
        out[4] = libsumo::Simulation::getMinExpectedNumber();
        out[5] = static_cast<int>(libsumo::Simulation::getPendingVehicles().size());
        out[6] = libsumo::Simulation::getEndingTeleportNumber();
    });
}

int drm_departed_ids() {
    return guarded([&] { set_strings(libsumo::Simulation::getDepartedIDList()); });
}

int drm_arrived_ids() {
    return guarded([&] { set_strings(libsumo::Simulation::getArrivedIDList()); });
}

int drm_pending_ids() {
    return guarded([&] { set_strings(libsumo::Simulation::getPendingVehicles()); });
}

int drm_sim_parameter(const char* obj, const char* key) {
    return guarded([&] { set_strings({libsumo::Simulation::getParameter(obj, key)}); });
}

int drm_find_route(const char* from, const char* to, const char* vtype) {
    return guarded([&] {
        libsumo::TraCIStage stage = libsumo::Simulation::findRoute(from, to, vtype);
        set_strings(stage.edges);
    });
}

// ---- routes, vehicle types, vehicles ----------------------------------------------------------

int drm_route_add(const char* id, const char* const* edges, size_t n) {
    return guarded([&] {
        std::vector<std::string> e(edges, edges + n);
        libsumo::Route::add(id, e);
    });
}

int drm_vtype_define(const char* base, const char* id, double length, double accel, double decel,
                     double speed_dev) {
    return guarded([&] {
        libsumo::VehicleType::copy(base, id);
        libsumo::VehicleType::setLength(id, length);
        libsumo::VehicleType::setAccel(id, accel);
        libsumo::VehicleType::setDecel(id, decel);
        if (speed_dev >= 0) libsumo::VehicleType::setSpeedDeviation(id, speed_dev);
    });
}

int drm_vehicle_add(const char* id, const char* route, const char* vtype, const char* depart,
                    double speed_factor) {
    return guarded([&] {
        libsumo::Vehicle::add(id, route, vtype, depart);
        if (speed_factor > 0) libsumo::Vehicle::setSpeedFactor(id, speed_factor);
    });
}

int drm_vehicle_ids() {
    return guarded([&] { set_strings(libsumo::Vehicle::getIDList()); });
}

int drm_vehicle_scalar(const char* id, int what, double* out) {
    return guarded([&] {
        switch (what) {
            case 0: *out = libsumo::Vehicle::getSpeed(id); break;
            case 1: *out = libsumo::Vehicle::getWaitingTime(id); break;
            case 2: *out = libsumo::Vehicle::getAccumulatedWaitingTime(id); break;
            case 3: *out = libsumo::Vehicle::getLanePosition(id); break;
            case 4: *out = libsumo::Vehicle::getSpeedFactor(id); break;
            case 5: *out = libsumo::Vehicle::getDeparture(id); break;
            default: throw std::invalid_argument("unknown vehicle variable");
        }
    });
}

// Mean speed over all vehicles in the network and their count.
// Mean speed over the vehicles in the network, their number, and how many are halted
// (speed < 0.1 m/s, SUMO's halting threshold).
int drm_vehicles_mean_speed(double* mean, int* count, int* halted) {
    return guarded([&] {
        const std::vector<std::string> ids = libsumo::Vehicle::getIDList();
        double sum = 0;
        int h = 0;
        for (const std::string& v : ids) {
            const double speed = libsumo::Vehicle::getSpeed(v);
            sum += speed;
            if (speed < 0.1) ++h;
        }
        *count = static_cast<int>(ids.size());
        *halted = h;
        *mean = ids.empty() ? 0.0 : sum / static_cast<double>(ids.size());
    });
}

// ---- lanes ------------------------------------------------------------------------------------

int drm_lane_ids() {
    return guarded([&] { set_strings(libsumo::Lane::getIDList()); });
}

int drm_lane_scalar(const char* id, int what, double* out) {
    return guarded([&] {
        switch (what) {
            case 0: *out = libsumo::Lane::getLength(id); break;
            case 1: *out = libsumo::Lane::getMaxSpeed(id); break;
            case 2: *out = libsumo::Lane::getLastStepVehicleNumber(id); break;
            case 3: *out = libsumo::Lane::getLastStepHaltingNumber(id); break;
            case 4: *out = libsumo::Lane::getWaitingTime(id); break;
            case 5: *out = libsumo::Lane::getLastStepMeanSpeed(id); break;
            default: throw std::invalid_argument("unknown lane variable");
        }
    });
}

int drm_lane_edge(const char* id) {
    return guarded([&] { set_strings({libsumo::Lane::getEdgeID(id)}); });
}

int drm_lane_vehicles(const char* id) {
    return guarded([&] { set_strings(libsumo::Lane::getLastStepVehicleIDs(id)); });
}

int drm_lane_set_register(const char* const* ids, size_t n, size_t* handle) {
    return guarded([&] {
        std::vector<std::string> lanes(ids, ids + n);
        for (const std::string& l : lanes) libsumo::Lane::getLength(l);  // validates every id now
        g_lane_sets.push_back(std::move(lanes));
        *handle = g_lane_sets.size() - 1;
    });
}

static const std::vector<std::string>* lane_set(size_t handle) {
    if (handle >= g_lane_sets.size()) throw std::out_of_range("unknown lane set handle");
    return &g_lane_sets[handle];
}

// The CO2 the vehicles on the lanes of a set emitted in the last step (mg), by SUMO's emission
// model for each vehicle's emission class (HBEFA by default). Empty lanes are skipped.
int drm_lane_set_co2(size_t handle, double* out) {
    return guarded([&] {
        double sum = 0;
        for (const std::string& lane : *lane_set(handle))
            if (libsumo::Lane::getLastStepVehicleNumber(lane) > 0) sum += libsumo::Lane::getCO2Emission(lane);
        *out = sum;
    });
}

// Halting vehicles (speed < 0.1 m/s) on each lane of a set, whole lane.
int drm_lane_set_halting(size_t handle, int* out) {
    return guarded([&] {
        const auto* lanes = lane_set(handle);
        for (size_t i = 0; i < lanes->size(); ++i)
            out[i] = libsumo::Lane::getLastStepHaltingNumber((*lanes)[i]);
    });
}

// Per lane of a set, whole lane: vehicle count and mean speed (SUMO gives the lane's speed
// limit when it is empty).
int drm_lane_set_traffic(size_t handle, float* vehicles, float* speed) {
    return guarded([&] {
        const auto* lanes = lane_set(handle);
        for (size_t i = 0; i < lanes->size(); ++i) {
            vehicles[i] = static_cast<float>(libsumo::Lane::getLastStepVehicleNumber((*lanes)[i]));
            speed[i] = static_cast<float>(libsumo::Lane::getLastStepMeanSpeed((*lanes)[i]));
        }
    });
}

// Over the lanes of a set (every lane of the network, internal ones included): the sum of the
// vehicles' speeds as Σ (lane mean speed × lane vehicle count), their number and how many halt
// (speed < 0.1 m/s, SUMO's halting threshold). Equal to the per-vehicle sums as long as every
// vehicle in the network is on exactly one lane; tests/tests/env_grid.rs checks it.
int drm_lane_set_speed_sum(size_t handle, double* sum, int* count, int* halted) {
    return guarded([&] {
        const auto* lanes = lane_set(handle);
        double s = 0;
        int n = 0, h = 0;
        for (const std::string& lane : *lanes) {
            const int k = libsumo::Lane::getLastStepVehicleNumber(lane);
            if (k == 0) continue;
            s += libsumo::Lane::getLastStepMeanSpeed(lane) * k;
            n += k;
            h += libsumo::Lane::getLastStepHaltingNumber(lane);
        }
        *sum = s;
        *count = n;
        *halted = h;
    });
}

// Per lane of a set, over the vehicles whose lane position lies in the last `zone[i]` metres
// before the stop line: count, halting count (speed < halt_speed) and the waiting time of the
// lead vehicle (largest lane position). wait_kind 0 = time halted since the vehicle last moved,
// 1 = accumulated waiting time.
int drm_lane_set_zone(size_t handle, const double* zone, double halt_speed, int wait_kind,
                      float* count, float* halting, float* lead_wait) {
    return guarded([&] {
        const auto* lanes = lane_set(handle);
        for (size_t i = 0; i < lanes->size(); ++i) {
            const std::string& lane = (*lanes)[i];
            const double start = libsumo::Lane::getLength(lane) - zone[i];
            int n = 0, h = 0;
            double lead_pos = -1e300, wait = 0;
            for (const std::string& v : libsumo::Lane::getLastStepVehicleIDs(lane)) {
                const double pos = libsumo::Vehicle::getLanePosition(v);
                if (pos < start) continue;
                ++n;
                if (libsumo::Vehicle::getSpeed(v) < halt_speed) ++h;
                if (pos > lead_pos) {
                    lead_pos = pos;
                    wait = wait_kind == 1 ? libsumo::Vehicle::getAccumulatedWaitingTime(v)
                                          : libsumo::Vehicle::getWaitingTime(v);
                }
            }
            count[i] = static_cast<float>(n);
            halting[i] = static_cast<float>(h);
            lead_wait[i] = static_cast<float>(wait);
        }
    });
}

// ---- traffic lights ---------------------------------------------------------------------------

int drm_tls_ids() {
    return guarded([&] { set_strings(libsumo::TrafficLight::getIDList()); });
}

// Controlled links in link-index order, three strings each: from lane, via lane, to lane.
// A link index without a link gives three empty strings.
int drm_tls_links(const char* tls) {
    return guarded([&] {
        std::vector<std::string> out;
        for (const auto& links : libsumo::TrafficLight::getControlledLinks(tls)) {
            if (links.empty()) {
                out.insert(out.end(), {"", "", ""});
            } else {
                out.push_back(links[0].fromLane);
                out.push_back(links[0].viaLane);
                out.push_back(links[0].toLane);
            }
        }
        set_strings(std::move(out));
    });
}

// Phases of the program currently running: state strings; durations written to `durations`
// (at most `cap` of them), the number of phases to `n`.
int drm_tls_phases(const char* tls, double* durations, size_t cap, size_t* n) {
    return guarded([&] {
        const std::string current = libsumo::TrafficLight::getProgram(tls);
        std::vector<std::string> states;
        for (const auto& logic : libsumo::TrafficLight::getAllProgramLogics(tls)) {
            if (logic.programID != current) continue;
            for (const auto& phase : logic.phases) {
                if (states.size() < cap) durations[states.size()] = phase->duration;
                states.push_back(phase->state);
            }
        }
        *n = states.size();
        set_strings(std::move(states));
    });
}

int drm_tls_set_state(const char* tls, const char* state) {
    return guarded([&] { libsumo::TrafficLight::setRedYellowGreenState(tls, state); });
}

int drm_tls_state(const char* tls) {
    return guarded([&] { set_strings({libsumo::TrafficLight::getRedYellowGreenState(tls)}); });
}

}  // extern "C"
