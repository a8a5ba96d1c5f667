// Track outlines and a passive recorder of other robots' cars.
//
// writeOutline: the main track's left and right edges every ~2 m, the start line and
// the segments (name, type, start, length), as one JSON file per track, written once
// (atomically: a temporary file renamed into place) into a folder the launcher names.
//
// Recorder: a torcslab car that drives nothing. It wraps the drive function of every
// other robot in the race (the race engine calls robots through the function pointers
// of their tRobotItf) and, after each of their drive calls, appends that car's state
// and the commands it just gave to a file; then it takes its own car out of the race
// (eliminated: the simulation lifts it off the track and out of collision detection
// before the green light). Any robot module can be recorded this way.
#ifndef TORCSLAB_TELEMETRY_H
#define TORCSLAB_TELEMETRY_H

#include <car.h>
#include <raceman.h>
#include <track.h>

namespace tlab {

// Write <dir>/<track internal name>.json unless it exists; false on an I/O error.
bool writeOutline(const tTrack* track, const char* dir);

// The recorder's own car: on its first drive call, wrap the others and leave the race.
// `path` is the recording file (created/truncated on first use).
void recorderDrive(tCarElt* self, tSituation* s, const char* path, const char* module);

// Flush and close the recording (race end, module unload).
void recorderClose();

}  // namespace tlab

#endif
