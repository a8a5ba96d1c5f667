// torcslab: a TORCS 1.3.7 robot module that speaks the SCR championship protocol
// over UDP, in lockstep with its client.
//
// Every control step the robot sends the car's sensors and blocks until the client
// answers with an action, so the simulation never runs ahead of a slow learner. The
// action is held for K robot ticks (0.02 s each): K = 1 is 50 Hz control.
//
// Configuration (environment variables of the torcs-bin process):
//   TORCS_LAB_SCR_PORT         UDP port of robot index 0 (index i listens on PORT + i); 3001
//   TORCS_LAB_SCR_REPEAT       K, robot ticks per control step; 1
//   TORCS_LAB_SCR_TIMEOUT_MS   wait for an action at most this long, 0 = forever; 10000
//   TORCS_LAB_SCR_CONNECT_MS   wait for the SCR(init ...) handshake, 0 = forever; 0
//   TORCS_LAB_SCR_FUEL         initial fuel in litres; full tank
//   TORCS_LAB_PARENT_PID       die with this parent process (PR_SET_PDEATHSIG)
//   TORCS_LAB_SCR_CLIENT_PORT  only accept datagrams from 127.0.0.1:this port; any
//   TORCS_LAB_SCR_FOCUS_ALWAYS 1: focus sensors every step (default: once per second)
//   TORCS_LAB_SCR_SPIN_US      busy-poll this long for an action before blocking; 0
//   TORCS_LAB_SCR_VERBOSE      1: log the protocol to stderr
//   TORCS_LAB_SCR_PROFILE      1: print time per step spent on sensors / waiting at the end
//   TORCS_LAB_SCR_EXHAUSTIVE   1: range finders test every segment (reference for tests)
//   TORCS_LAB_SCR_POSE         0: leave out the (pose x y z yaw) extension group; 1
//   TORCS_LAB_OUTLINE_DIR      write the track's outline (<dir>/<track>.json) once per track
//   TORCS_LAB_RECORD           recorder mode: drive nothing, record the other robots' cars
//                              into this file and leave the race (see telemetry.h)
//
// The state message is the SCR championship's, with one group appended: (pose x y z
// yaw), the car's world position (m) and heading (rad). SCR clients pick the groups
// they know by name and ignore it; TORCS_LAB_SCR_POSE=0 leaves it out.
//
// When the action wait times out the robot sends "***timeout***" and ends the
// process: repeating a stale action would silently desynchronise the client. At
// race end it sends "***shutdown***"; after the string's NUL terminator the
// datagram carries "(reason R)" (race_end, eliminated, out_of_fuel, broken,
// damage, client_restart) for clients that want to know why.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <robottools.h>
#include <tgf.h>
#include <track.h>

#include "geometry.h"
#include "telemetry.h"

namespace tlab {
extern long g_visited;
}

namespace {

const int kMaxBots = 10;
const int kTrack = 19;
const int kFocus = 5;
const int kOpponents = 36;
const double kRange = 200.0;
const char* kModule = "torcslab";

struct Action {
    double accel = 0.0, brake = 0.0, steer = 0.0, clutch = 0.0;
    int gear = 0;
    int focus = 0;
    int meta = 0;
};

struct Bot {
    int sock = -1;
    sockaddr_in client{};
    socklen_t client_len = 0;
    bool connected = false;
    bool shutdown_sent = false;
    double angles[kTrack];
    double acos_[kTrack], asin_[kTrack];  // of the angles: rays are the heading rotated
    long ticks = 0;
    double next_focus = 0.0;  // simulated time from which focus may be read again
    Action act;
    tCarElt* car = nullptr;
    tSituation* situation = nullptr;
};

Bot g_bots[kMaxBots];
tTrack* g_track = nullptr;
tlab::TrackGeometry g_geom;
int g_repeat = 1;
int g_timeout_ms = 10000;
int g_connect_ms = 0;
int g_base_port = 3001;
bool g_verbose = false;
bool g_profile = false;
int g_spin_us = 0;
bool g_focus_always = false;
int g_client_port = 0;  // accept datagrams only from this local port (0: any)
bool g_pose = true;     // append the (pose x y z yaw) group
const char* g_outline_dir = nullptr;
const char* g_record = nullptr;  // recorder mode: the recording file
double g_fmt_s = 0.0, g_wait_s = 0.0, g_cast_s = 0.0;
long g_fmt_n = 0;

double nowS() {
    timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}
double g_fuel = -1.0;

int envInt(const char* name, int deflt) {
    const char* v = getenv(name);
    if (v == nullptr || *v == '\0') return deflt;
    char* end = nullptr;
    long x = strtol(v, &end, 10);
    if (end == v) {
        fprintf(stderr, "torcslab: %s=%s is not an integer, using %d\n", name, v, deflt);
        return deflt;
    }
    return static_cast<int>(x);
}

void readConfig() {
    g_base_port = envInt("TORCS_LAB_SCR_PORT", 3001);
    g_repeat = envInt("TORCS_LAB_SCR_REPEAT", 1);
    if (g_repeat < 1) g_repeat = 1;
    g_timeout_ms = envInt("TORCS_LAB_SCR_TIMEOUT_MS", 10000);
    g_connect_ms = envInt("TORCS_LAB_SCR_CONNECT_MS", 0);
    g_verbose = envInt("TORCS_LAB_SCR_VERBOSE", 0) != 0;
    g_profile = envInt("TORCS_LAB_SCR_PROFILE", 0) != 0;
    g_spin_us = envInt("TORCS_LAB_SCR_SPIN_US", 0);
    g_client_port = envInt("TORCS_LAB_SCR_CLIENT_PORT", 0);
    g_focus_always = envInt("TORCS_LAB_SCR_FOCUS_ALWAYS", 0) != 0;
    g_pose = envInt("TORCS_LAB_SCR_POSE", 1) != 0;
    g_outline_dir = getenv("TORCS_LAB_OUTLINE_DIR");
    g_record = getenv("TORCS_LAB_RECORD");
    if (g_record != nullptr && *g_record == '\0') g_record = nullptr;
    const char* fuel = getenv("TORCS_LAB_SCR_FUEL");
    g_fuel = (fuel != nullptr && *fuel != '\0') ? atof(fuel) : -1.0;
    const int parent = envInt("TORCS_LAB_PARENT_PID", 0);
    if (parent > 0) {
        // Never outlive the Python process that launched us, however it ends.
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        if (getppid() != parent) _exit(0);
    }
}

// ------------------------------------------------------------------ formatting

// Fixed-point with up to 6 decimals: several times faster than printf and exact
// enough for float32 on the client side.
char* putNum(char* p, double v) {
    if (!std::isfinite(v)) v = 0.0;
    if (std::fabs(v) >= 1e12) return p + sprintf(p, "%g", v);
    if (v < 0) {
        *p++ = '-';
        v = -v;
    }
    unsigned long long q = static_cast<unsigned long long>(v * 1e6 + 0.5);
    unsigned long long ip = q / 1000000ULL;
    unsigned long frac = static_cast<unsigned long>(q % 1000000ULL);
    char tmp[24];
    int n = 0;
    do {
        tmp[n++] = static_cast<char>('0' + ip % 10);
        ip /= 10;
    } while (ip != 0);
    while (n > 0) *p++ = tmp[--n];
    if (frac != 0) {
        *p++ = '.';
        char d[6];
        for (int i = 5; i >= 0; --i) {
            d[i] = static_cast<char>('0' + frac % 10);
            frac /= 10;
        }
        int last = 5;
        while (d[last] == '0') --last;
        for (int i = 0; i <= last; ++i) *p++ = d[i];
    }
    return p;
}

char* putName(char* p, const char* name) {
    *p++ = '(';
    while (*name) *p++ = *name++;
    return p;
}

char* putGroup(char* p, const char* name, const double* v, int n) {
    p = putName(p, name);
    for (int i = 0; i < n; ++i) {
        *p++ = ' ';
        p = putNum(p, v[i]);
    }
    *p++ = ')';
    return p;
}

char* putScalar(char* p, const char* name, double v) { return putGroup(p, name, &v, 1); }

// ------------------------------------------------------------------ networking

void sendRaw(Bot& b, const char* data, size_t len) {
    if (b.sock < 0 || !b.connected) return;
    sendto(b.sock, data, len, 0, reinterpret_cast<sockaddr*>(&b.client), b.client_len);
}

void sendText(Bot& b, const char* text) { sendRaw(b, text, strlen(text) + 1); }

// Receive one datagram into buf (NUL-terminated); returns length, 0 on timeout.
// A launcher that knows its client's port keeps strangers (another instance's client
// that picked the same port) from driving this car.
bool acceptSender(const sockaddr_in& from) {
    return g_client_port <= 0 ||
           (from.sin_port == htons(static_cast<uint16_t>(g_client_port)) &&
            from.sin_addr.s_addr == htonl(INADDR_LOOPBACK));
}

int recvWait(Bot& b, char* buf, int cap, int timeout_ms, bool remember_sender) {
    if (g_spin_us > 0) {
        // Busy-poll briefly: a blocked process takes tens of microseconds to wake up,
        // longer than a fast client needs to answer.
        const double until = nowS() + 1e-6 * g_spin_us;
        do {
            sockaddr_in from{};
            socklen_t flen = sizeof(from);
            ssize_t n = recvfrom(b.sock, buf, cap - 1, MSG_DONTWAIT,
                                 reinterpret_cast<sockaddr*>(&from), &flen);
            if (n >= 0 && !acceptSender(from)) continue;
            if (n >= 0) {
                buf[n] = '\0';
                if (remember_sender) {
                    b.client = from;
                    b.client_len = flen;
                }
                return static_cast<int>(n);
            }
        } while (nowS() < until);
    }
    pollfd pfd{b.sock, POLLIN, 0};
    for (;;) {
        int r = poll(&pfd, 1, timeout_ms > 0 ? timeout_ms : -1);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return 0;
        sockaddr_in from{};
        socklen_t flen = sizeof(from);
        ssize_t n = recvfrom(b.sock, buf, cap - 1, 0, reinterpret_cast<sockaddr*>(&from), &flen);
        if (n < 0) {
            if (errno == EINTR || errno == EAGAIN) continue;
            return 0;
        }
        if (!acceptSender(from)) continue;
        buf[n] = '\0';
        if (remember_sender) {
            b.client = from;
            b.client_len = flen;
        }
        return static_cast<int>(n);
    }
}

void parseInitAngles(Bot& b, const char* msg) {
    for (int i = 0; i < kTrack; ++i) b.angles[i] = -90.0 + 10.0 * i;
    const char* p = strstr(msg, "(init");
    if (p != nullptr) {
        p += 5;
        for (int i = 0; i < kTrack; ++i) {
            char* end = nullptr;
            double a = strtod(p, &end);
            if (end == p) break;
            b.angles[i] = a;
            p = end;
        }
    }
    for (int i = 0; i < kTrack; ++i) {
        b.acos_[i] = std::cos(b.angles[i] * M_PI / 180.0);
        b.asin_[i] = std::sin(b.angles[i] * M_PI / 180.0);
    }
}

bool handshake(Bot& b, int index) {
    char buf[2048];
    for (;;) {
        int n = recvWait(b, buf, sizeof(buf), g_connect_ms, true);
        if (n == 0) {
            fprintf(stderr, "torcslab: no SCR client identified on port %d within %d ms\n",
                    g_base_port + index, g_connect_ms);
            return false;
        }
        if (strstr(buf, "(init") != nullptr) {
            parseInitAngles(b, buf);
            b.connected = true;
            sendText(b, "***identified***");
            if (g_verbose) fprintf(stderr, "torcslab[%d]: identified: %s\n", index, buf);
            return true;
        }
    }
}

// Parse "(accel a)(brake b)(gear g)(steer s)(clutch c)(focus f)(meta m)"; missing
// fields take the protocol's defaults.
void parseAction(const char* msg, Action& a) {
    a = Action();
    a.gear = 1;
    const char* p = msg;
    while ((p = strchr(p, '(')) != nullptr) {
        ++p;
        const char* name = p;
        while (*p && *p != ' ' && *p != ')') ++p;
        const size_t len = static_cast<size_t>(p - name);
        char* end = nullptr;
        double v = strtod(p, &end);
        if (end == p) continue;
        p = end;
        if (!std::isfinite(v)) v = 0.0;
        if (len == 5 && strncmp(name, "accel", 5) == 0) a.accel = v;
        else if (len == 5 && strncmp(name, "brake", 5) == 0) a.brake = v;
        else if (len == 4 && strncmp(name, "gear", 4) == 0) a.gear = static_cast<int>(lrint(v));
        else if (len == 5 && strncmp(name, "steer", 5) == 0) a.steer = v;
        else if (len == 6 && strncmp(name, "clutch", 6) == 0) a.clutch = v;
        else if (len == 5 && strncmp(name, "focus", 5) == 0) a.focus = static_cast<int>(lrint(v));
        else if (len == 4 && strncmp(name, "meta", 4) == 0) a.meta = static_cast<int>(lrint(v));
    }
}

double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

// ------------------------------------------------------------------ sensors

double normAngle(double a) {
    while (a > M_PI) a -= 2.0 * M_PI;
    while (a < -M_PI) a += 2.0 * M_PI;
    return a;
}

double trackPos(const tCarElt* car) {
    const double w = car->_trkPos.toLeft + car->_trkPos.toRight;
    return w > 0 ? car->_trkPos.toMiddle / (0.5 * w) : 0.0;
}

// Sensor angles are in degrees, positive clockwise (to the right), as in SCR.
double castFrom(const tCarElt* car, double deg) {
    const double a = car->_yaw - deg * M_PI / 180.0;
    const tTrackSeg* seg = car->_trkPos.seg;
    return g_geom.cast(car->_pos_X, car->_pos_Y, std::cos(a), std::sin(a), seg ? seg->id : 0,
                       kRange);
}

const char* terminationReason(const tCarElt* car, const tSituation* s) {
    if (car == nullptr) return "race_end";
    const int st = car->_state;
    if (st & RM_CAR_STATE_ELIMINATED) return "eliminated";
    if (st & RM_CAR_STATE_OUTOFGAS) return "out_of_fuel";
    if (st & RM_CAR_STATE_BROKEN) return "broken";
    if (s != nullptr && s->_maxDammage > 0 && car->_dammage > s->_maxDammage) return "damage";
    return "race_end";
}

void sendShutdown(Bot& b, const char* reason) {
    if (b.shutdown_sent) return;
    b.shutdown_sent = true;
    char msg[96];
    const int head = snprintf(msg, sizeof(msg), "***shutdown***");
    const int tail = snprintf(msg + head + 1, sizeof(msg) - head - 1, "(reason %s)", reason);
    sendRaw(b, msg, static_cast<size_t>(head + 1 + tail + 1));
    if (g_verbose) fprintf(stderr, "torcslab: shutdown (%s)\n", reason);
}

int formatState(Bot& b, tCarElt* car, tSituation* s, char* out) {
    char* p = out;
    const double angle = normAngle(RtTrackSideTgAngleL(&car->_trkPos) - car->_yaw);
    const double tp = trackPos(car);
    p = putScalar(p, "angle", angle);
    p = putScalar(p, "curLapTime", car->_curLapTime);
    p = putScalar(p, "damage", car->_dammage);
    p = putScalar(p, "distFromStart", car->_distFromStartLine);
    p = putScalar(p, "distRaced", car->_distRaced);
    p = putScalar(p, "fuel", car->_fuel);
    p = putScalar(p, "gear", car->_gear);
    p = putScalar(p, "lastLapTime", car->_lastLapTime);

    double opp[kOpponents];
    for (int i = 0; i < kOpponents; ++i) opp[i] = kRange;
    for (int i = 0; i < s->_ncars; ++i) {
        const tCarElt* o = s->cars[i];
        if (o == car || (o->_state & RM_CAR_STATE_NO_SIMU)) continue;
        const double dx = o->_pos_X - car->_pos_X, dy = o->_pos_Y - car->_pos_Y;
        const double d = std::sqrt(dx * dx + dy * dy);
        if (d >= kRange) continue;
        // Sector 0 starts straight behind the car; sectors run clockwise, 10 degrees each.
        const double rel = normAngle(car->_yaw - std::atan2(dy, dx));
        int k = static_cast<int>((rel + M_PI) / (M_PI / 18.0));
        if (k < 0) k = 0;
        if (k >= kOpponents) k = kOpponents - 1;
        if (d < opp[k]) opp[k] = d;
    }
    p = putGroup(p, "opponents", opp, kOpponents);
    p = putScalar(p, "racePos", car->_pos);
    p = putScalar(p, "rpm", car->_enginerpm * 30.0 / M_PI);  // rad/s -> rpm
    p = putScalar(p, "speedX", car->_speed_x * 3.6);
    p = putScalar(p, "speedY", car->_speed_y * 3.6);
    p = putScalar(p, "speedZ", car->_speed_z * 3.6);

    const bool off = std::fabs(tp) > 1.0;
    double tr[kTrack];
    const double ts = g_profile ? nowS() : 0.0;
    if (off) {
        for (int i = 0; i < kTrack; ++i) tr[i] = -1.0;
    } else {
        // ray = heading rotated clockwise by the sensor angle
        const double cy = std::cos(car->_yaw), sy = std::sin(car->_yaw);
        const tTrackSeg* seg = car->_trkPos.seg;
        const int sid = seg ? seg->id : 0;
        for (int i = 0; i < kTrack; ++i) {
            const double dx = cy * b.acos_[i] + sy * b.asin_[i];
            const double dy = sy * b.acos_[i] - cy * b.asin_[i];
            tr[i] = g_geom.cast(car->_pos_X, car->_pos_Y, dx, dy, sid, kRange);
        }
    }
    if (g_profile) g_cast_s += nowS() - ts;
    p = putGroup(p, "track", tr, kTrack);
    p = putScalar(p, "trackPos", tp);
    double wsv[4];
    for (int i = 0; i < 4; ++i) wsv[i] = car->_wheelSpinVel(i);
    p = putGroup(p, "wheelSpinVel", wsv, 4);
    p = putScalar(p, "z", car->_pos_Z - RtTrackHeightL(&car->_trkPos));

    // As in the championship server: focus readings at most once per second of
    // simulated time (-1 otherwise), unless TORCS_LAB_SCR_FOCUS_ALWAYS=1.
    double foc[kFocus];
    const int f = b.act.focus;
    const bool fresh = g_focus_always || s->currentTime >= b.next_focus;
    const bool usable = fresh && !off && f >= -90 && f <= 90;
    if (usable) b.next_focus = s->currentTime + 1.0;
    for (int i = 0; i < kFocus; ++i) foc[i] = usable ? castFrom(car, f - 2 + i) : -1.0;
    p = putGroup(p, "focus", foc, kFocus);
    if (g_pose) {
        // The extension: world position and heading, for track maps and telemetry.
        const double pose[4] = {car->_pos_X, car->_pos_Y, car->_pos_Z, car->_yaw};
        p = putGroup(p, "pose", pose, 4);
    }
    *p++ = '\0';
    return static_cast<int>(p - out);
}

void applyAction(tCarElt* car, const Action& a) {
    car->_steerCmd = static_cast<tdble>(clamp(a.steer, -1.0, 1.0));
    car->_accelCmd = static_cast<tdble>(clamp(a.accel, 0.0, 1.0));
    car->_brakeCmd = static_cast<tdble>(clamp(a.brake, 0.0, 1.0));
    car->_clutchCmd = static_cast<tdble>(clamp(a.clutch, 0.0, 1.0));
    int g = a.gear;
    if (g < -1) g = -1;
    if (g > 6) g = 6;
    car->_gearCmd = g;
}

// ------------------------------------------------------------------ robot interface

void newTrack(int index, tTrack* track, void* carHandle, void** carParmHandle, tSituation*) {
    g_track = track;
    if (!g_geom.built()) g_geom.build(track);
    g_geom.exhaustive = envInt("TORCS_LAB_SCR_EXHAUSTIVE", 0) != 0;
    if (g_outline_dir != nullptr && *g_outline_dir != '\0' && !tlab::writeOutline(track, g_outline_dir))
        fprintf(stderr, "torcslab: could not write the outline of %s into %s\n",
                track->internalname ? track->internalname : "?", g_outline_dir);
    if (g_profile) fprintf(stderr, "torcslab: track %s, %d segments, %.1f m\n", track->name, track->nseg, track->length);
    *carParmHandle = nullptr;
    // Fuel through the car setup: a full tank keeps fuel from ending an episode.
    char path[1024];
    snprintf(path, sizeof(path), "%sdrivers/%s/setup-%d.xml", GetLocalDir(), kModule, index);
    void* h = GfParmReadFile(path, GFPARM_RMODE_STD | GFPARM_RMODE_CREAT);
    if (h != nullptr) {
        const tdble tank = GfParmGetNum(carHandle, SECT_CAR, PRM_TANK, nullptr, 100.0f);
        const tdble fuel = g_fuel > 0 ? static_cast<tdble>(g_fuel) : tank;
        GfParmSetNum(h, SECT_CAR, PRM_FUEL, nullptr, fuel < tank ? fuel : tank);
        *carParmHandle = h;
    }
}

void newRace(int index, tCarElt* car, tSituation* s) {
    Bot& b = g_bots[index];
    b.car = car;
    b.situation = s;
    b.ticks = 0;
    b.next_focus = 0.0;
    b.act = Action();
    if (g_record != nullptr) return;  // recorder: no client, no socket
    b.sock = socket(AF_INET, SOCK_DGRAM, 0);
    if (b.sock < 0) {
        perror("torcslab: socket");
        _exit(3);
    }
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<uint16_t>(g_base_port + index));
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (bind(b.sock, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) < 0) {
        fprintf(stderr, "torcslab: cannot bind 127.0.0.1:%d: %s\n", g_base_port + index,
                strerror(errno));
        _exit(3);
    }
    fprintf(stderr, "torcslab: listening on 127.0.0.1:%d (K=%d, timeout %d ms)\n",
            g_base_port + index, g_repeat, g_timeout_ms);
    if (!handshake(b, index)) _exit(4);
}

void drive(int index, tCarElt* car, tSituation* s) {
    Bot& b = g_bots[index];
    b.car = car;
    b.situation = s;
    if (g_record != nullptr) {
        tlab::recorderDrive(car, s, g_record, kModule);
        return;
    }
    // Countdown calls: the car is held by the race engine; the client never sees them.
    if ((s->_raceState & RM_RACE_PRESTART) || s->currentTime < 0.0) {
        Action idle;
        applyAction(car, idle);
        return;
    }
    if (b.ticks % g_repeat == 0) {
        static char out[8192];
        static char in[2048];
        const double t0 = g_profile ? nowS() : 0.0;
        const int len = formatState(b, car, s, out);
        const double t1 = g_profile ? nowS() : 0.0;
        sendRaw(b, out, static_cast<size_t>(len));
        for (;;) {
            const int n = recvWait(b, in, sizeof(in), g_timeout_ms, true);
            if (n == 0) {
                sendText(b, "***timeout***");
                fprintf(stderr, "torcslab: no action within %d ms; ending the race\n",
                        g_timeout_ms);
                _exit(5);
            }
            if (strstr(in, "(init") != nullptr) continue;  // a late handshake retry
            parseAction(in, b.act);
            break;
        }
        if (g_profile) {
            g_fmt_s += t1 - t0;
            g_wait_s += nowS() - t1;
            ++g_fmt_n;
        }
        if (b.act.meta == 1) {
            sendShutdown(b, "client_restart");
            _exit(0);
        }
    }
    ++b.ticks;
    applyAction(car, b.act);
}

int pitCmd(int, tCarElt*, tSituation*) { return ROB_PIT_IM; }

void endRace(int, tCarElt*, tSituation*) {}

void shutdown(int index) {
    Bot& b = g_bots[index];
    if (g_profile && g_fmt_n > 0)
        fprintf(stderr, "torcslab: %ld steps, state %.2f us, send+wait %.2f us per step, "
                "%.1f segments per ray, 19 range finders %.2f us\n", g_fmt_n,
                1e6 * g_fmt_s / g_fmt_n, 1e6 * g_wait_s / g_fmt_n,
                tlab::g_visited / (24.0 * g_fmt_n), 1e6 * g_cast_s / g_fmt_n);
    if (g_record != nullptr) tlab::recorderClose();
    sendShutdown(b, terminationReason(b.car, b.situation));
    if (b.sock >= 0) close(b.sock);
    b.sock = -1;
}

int initFuncPt(int index, void* pt) {
    tRobotItf* itf = static_cast<tRobotItf*>(pt);
    itf->rbNewTrack = newTrack;
    itf->rbNewRace = newRace;
    itf->rbDrive = drive;
    itf->rbPitCmd = pitCmd;
    itf->rbEndRace = endRace;
    itf->rbShutdown = shutdown;
    itf->index = index;
    return 0;
}

// If the race engine exits without calling shutdown, still tell the client.
__attribute__((destructor)) void atUnload() {
    tlab::recorderClose();
    for (Bot& b : g_bots) {
        if (b.connected && !b.shutdown_sent && b.sock >= 0)
            sendShutdown(b, terminationReason(b.car, b.situation));
    }
}

}  // namespace

extern "C" int torcslab(tModInfo* modInfo) {
    readConfig();
    memset(modInfo, 0, kMaxBots * sizeof(tModInfo));
    for (int i = 0; i < kMaxBots; ++i) {
        char name[32];
        snprintf(name, sizeof(name), "torcslab %d", i);
        modInfo[i].name = strdup(name);
        modInfo[i].desc = strdup("lockstep SCR protocol robot (torcs-lab)");
        modInfo[i].fctInit = initFuncPt;
        modInfo[i].gfId = ROB_IDENT;
        modInfo[i].index = i;
    }
    return 0;
}
