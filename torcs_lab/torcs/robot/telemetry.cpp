#include "telemetry.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include <robot.h>

namespace tlab {

namespace {

const double kStep = 2.0;  // outline resolution along the track (m)
const int kMaxCars = 128;

void putJsonString(FILE* f, const char* s) {
    fputc('"', f);
    for (const char* p = s ? s : ""; *p; ++p) {
        const unsigned char c = static_cast<unsigned char>(*p);
        if (c == '"' || c == '\\') {
            fputc('\\', f);
            fputc(c, f);
        } else if (c < 0x20) {
            fprintf(f, "\\u%04x", c);
        } else {
            fputc(c, f);
        }
    }
    fputc('"', f);
}

void putArray(FILE* f, const char* name, const std::vector<double>& v, bool last = false) {
    fprintf(f, "\"%s\": [", name);
    for (size_t i = 0; i < v.size(); ++i) fprintf(f, i ? ",%.3f" : "%.3f", v[i]);
    fprintf(f, "]%s\n", last ? "" : ",");
}

const char* segType(int type) {
    return type == TR_LFT ? "left" : (type == TR_RGT ? "right" : "straight");
}

struct Edges {
    std::vector<double> dist, lx, ly, rx, ry, z;
};

// Points along one segment at fraction f in [0, 1) of its length.
void addPoint(Edges& e, const tTrackSeg* s, double f) {
    const t3Dd& sl = s->vertex[TR_SL];
    const t3Dd& sr = s->vertex[TR_SR];
    const t3Dd& el = s->vertex[TR_EL];
    const t3Dd& er = s->vertex[TR_ER];
    double lx, ly, rx, ry;
    if (s->type == TR_STR) {
        lx = sl.x + f * (el.x - sl.x);
        ly = sl.y + f * (el.y - sl.y);
        rx = sr.x + f * (er.x - sr.x);
        ry = sr.y + f * (er.y - sr.y);
    } else {
        // Borders are arcs around the segment's centre; the width may change along it.
        const double cx = s->center.x, cy = s->center.y;
        const int dir = s->type == TR_LFT ? 1 : -1;
        const double rl = (1 - f) * std::hypot(sl.x - cx, sl.y - cy) + f * std::hypot(el.x - cx, el.y - cy);
        const double rr = (1 - f) * std::hypot(sr.x - cx, sr.y - cy) + f * std::hypot(er.x - cx, er.y - cy);
        const double al = std::atan2(sl.y - cy, sl.x - cx) + dir * f * s->arc;
        const double ar = std::atan2(sr.y - cy, sr.x - cx) + dir * f * s->arc;
        lx = cx + rl * std::cos(al);
        ly = cy + rl * std::sin(al);
        rx = cx + rr * std::cos(ar);
        ry = cy + rr * std::sin(ar);
    }
    e.dist.push_back(s->lgfromstart + f * s->length);
    e.lx.push_back(lx);
    e.ly.push_back(ly);
    e.rx.push_back(rx);
    e.ry.push_back(ry);
    const double zs = 0.5 * (sl.z + sr.z), ze = 0.5 * (el.z + er.z);
    e.z.push_back(zs + f * (ze - zs));
}

// ------------------------------------------------------------------ recorder

const char* kFields[] = {"car", "time", "lap", "curLapTime", "distFromStart", "distRaced",
                         "x", "y", "z", "yaw", "speed", "steer", "accel", "brake", "gear",
                         "trackPos", "damage", "rpm"};
const int kNFields = sizeof(kFields) / sizeof(kFields[0]);

tfRbDrive g_orig[kMaxCars] = {};
bool g_hooked = false;
FILE* g_rec = nullptr;

double trackPosOf(const tCarElt* car) {
    const double w = car->_trkPos.toLeft + car->_trkPos.toRight;
    return w > 0 ? car->_trkPos.toMiddle / (0.5 * w) : 0.0;
}

// Commands as the simulation applies them (it clips them to these ranges; robots may
// ask for more, e.g. accel 1.1).
float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

void record(const tCarElt* car, const tSituation* s) {
    if (g_rec == nullptr) return;
    if ((s->_raceState & RM_RACE_PRESTART) || s->currentTime < 0.0) return;
    const float row[kNFields] = {
        static_cast<float>(car->index), static_cast<float>(s->currentTime),
        static_cast<float>(car->_laps), static_cast<float>(car->_curLapTime),
        static_cast<float>(car->_distFromStartLine), static_cast<float>(car->_distRaced),
        static_cast<float>(car->_pos_X), static_cast<float>(car->_pos_Y),
        static_cast<float>(car->_pos_Z), static_cast<float>(car->_yaw),
        static_cast<float>(car->_speed_x * 3.6), clampf(car->_steerCmd, -1.0f, 1.0f),
        clampf(car->_accelCmd, 0.0f, 1.0f), clampf(car->_brakeCmd, 0.0f, 1.0f),
        static_cast<float>(car->_gear), static_cast<float>(trackPosOf(car)),
        static_cast<float>(car->_dammage), static_cast<float>(car->_enginerpm * 30.0 / M_PI)};
    fwrite(row, sizeof(float), kNFields, g_rec);
}

// Stands in for a recorded robot's drive function: the robot drives, then we look.
void hookedDrive(int index, tCarElt* car, tSituation* s) {
    const int k = car->index;
    if (k >= 0 && k < kMaxCars && g_orig[k] != nullptr) g_orig[k](index, car, s);
    record(car, s);
}

}  // namespace

bool writeOutline(const tTrack* track, const char* dir) {
    if (track == nullptr || dir == nullptr || *dir == '\0' || track->seg == nullptr) return false;
    const char* name = track->internalname ? track->internalname : track->name;
    if (name == nullptr) return false;
    mkdir(dir, 0755);  // one level; the launcher creates the parents
    std::string path = std::string(dir) + "/" + name + ".json";
    struct stat st;
    if (stat(path.c_str(), &st) == 0) return true;  // once per track
    Edges e;
    const tTrackSeg* first = track->seg->next;  // track->seg is the last segment
    const tTrackSeg* s = first;
    for (int k = 0; k < track->nseg; ++k, s = s->next) {
        const int n = s->length > kStep ? static_cast<int>(std::ceil(s->length / kStep)) : 1;
        for (int i = 0; i < n; ++i) addPoint(e, s, static_cast<double>(i) / n);
    }
    addPoint(e, first, 0.0);  // closed: the last point is the first one again
    e.dist.back() = track->length;

    std::string tmp = path + ".tmp." + std::to_string(getpid());
    FILE* f = fopen(tmp.c_str(), "w");
    if (f == nullptr) return false;
    fprintf(f, "{\"format\": \"torcs-lab-outline\", \"version\": 1,\n\"track\": ");
    putJsonString(f, name);
    fprintf(f, ", \"name\": ");
    putJsonString(f, track->name);
    fprintf(f, ", \"category\": ");
    putJsonString(f, track->category);
    fprintf(f, ",\n\"length\": %.3f, \"width\": %.3f, \"step\": %.1f,\n", track->length,
            track->width, kStep);
    fprintf(f, "\"start_line\": {\"left\": [%.3f, %.3f], \"right\": [%.3f, %.3f]},\n",
            first->vertex[TR_SL].x, first->vertex[TR_SL].y, first->vertex[TR_SR].x,
            first->vertex[TR_SR].y);
    fprintf(f, "\"segments\": [\n");
    s = first;
    for (int k = 0; k < track->nseg; ++k, s = s->next) {
        fprintf(f, "  {\"name\": ");
        putJsonString(f, s->name);
        fprintf(f, ", \"type\": \"%s\", \"start\": %.3f, \"length\": %.3f, \"radius\": %.3f}%s\n",
                segType(s->type), s->lgfromstart, s->length,
                s->type == TR_STR ? 0.0 : s->radius, k + 1 < track->nseg ? "," : "");
    }
    fprintf(f, "],\n\"edges\": {\n");
    putArray(f, "dist", e.dist);
    putArray(f, "left_x", e.lx);
    putArray(f, "left_y", e.ly);
    putArray(f, "right_x", e.rx);
    putArray(f, "right_y", e.ry);
    putArray(f, "z", e.z, true);
    fprintf(f, "}}\n");
    const bool ok = fclose(f) == 0;
    if (!ok || rename(tmp.c_str(), path.c_str()) != 0) {
        unlink(tmp.c_str());
        return false;
    }
    return true;
}

void recorderDrive(tCarElt* self, tSituation* s, const char* path, const char* module) {
    if (!g_hooked) {
        g_hooked = true;
        g_rec = fopen(path, "wb");
        if (g_rec == nullptr) {
            fprintf(stderr, "torcslab: cannot write the recording %s\n", path);
        } else {
            static char buf[1 << 16];
            setvbuf(g_rec, buf, _IOFBF, sizeof(buf));
            fprintf(g_rec, "{\"format\": \"torcs-lab-recording\", \"version\": 1, \"fields\": [");
            for (int i = 0; i < kNFields; ++i) fprintf(g_rec, i ? ", \"%s\"" : "\"%s\"", kFields[i]);
            fprintf(g_rec, "], \"cars\": [");
        }
        int n = 0;
        for (int i = 0; i < s->_ncars; ++i) {
            tCarElt* c = s->cars[i];
            if (c == self || c->robot == nullptr || c->index < 0 || c->index >= kMaxCars) continue;
            if (strcmp(c->_modName, module) == 0) continue;  // our own cars are not recorded
            if (c->robot->rbDrive == hookedDrive) continue;
            g_orig[c->index] = c->robot->rbDrive;
            c->robot->rbDrive = hookedDrive;
            if (g_rec != nullptr) {
                fprintf(g_rec, "%s{\"index\": %d, \"module\": ", n ? ", " : "", c->index);
                putJsonString(g_rec, c->_modName);
                fprintf(g_rec, ", \"idx\": %d, \"name\": ", c->_driverIndex);
                putJsonString(g_rec, c->_name);
                fprintf(g_rec, ", \"car\": ");
                putJsonString(g_rec, c->_carName);
                fprintf(g_rec, "}");
            }
            ++n;
        }
        if (g_rec != nullptr) {
            fprintf(g_rec, "]}\n");
            fflush(g_rec);
        }
    }
    // Leave the race: eliminated, the simulation takes the car off the track and out of
    // collision detection, and the race engine stops calling its robot.
    self->_state |= RM_CAR_STATE_ELIMINATED;
    self->_accelCmd = 0.0f;
    self->_brakeCmd = 1.0f;
    self->_steerCmd = 0.0f;
    self->_gearCmd = 0;
}

void recorderClose() {
    if (g_rec != nullptr) {
        fclose(g_rec);
        g_rec = nullptr;
    }
}

}  // namespace tlab
