"""Drive an agent file with its brake shifted by the mean of its training noise.

    .venv/bin/python tools/drive_brake_offset.py results/beyond/brake-noise-follow-s1.agent.pt \
        g-track-1,forza --offset -0.1

Why: an exploration noise of mean mu kept all run (the brake recipe's brake: OU mu -0.1,
floor 1.0) shifts every training action by mu, and 5-step returns value each stored action
with the next four noisy ones, so the actor asks for the brake that, shifted by mu, does
best; driven without noise it brakes |mu| more than it trained with. This drives the
deterministic policy with ``offset`` added to its brake (clipped at 0), one JSON line per
track (agent, track, brake_offset, and laps, lap_times_s, distance_m, end as ``torcs-lab
drive --json`` names them), for the lap times beside the plain drive's (docs/agent.md,
"The noise's mean is part of what the agent learns"). An analysis tool, not a way to
drive (a zero-mean brake noise in training stopped two of three seeds learning to drive,
runs 245-247).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torcs_lab.common.control import ACTION_NAMES
from torcs_lab.training.agent_file import drive_agent, load_driver

BRAKE = ACTION_NAMES.index("brake")  # in the paper's action layout (separate pedals)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("agent", type=Path, help="an agent file (.agent.pt)")
    parser.add_argument("tracks", help="comma-separated track names")
    parser.add_argument("--offset", type=float, default=-0.1,
                        help="added to the brake before clipping at 0 (default -0.1)")
    args = parser.parse_args()
    driver = load_driver(args.agent)
    if driver.meta.pedals != "separate":
        parser.error(f"{args.agent}: a one-pedal agent has no brake output of its own")
    plain = driver.act

    def shifted(x: object) -> object:
        a = plain(x).copy()
        a[BRAKE] = max(0.0, float(a[BRAKE]) + args.offset)
        return a

    driver.act = shifted  # type: ignore[method-assign]
    for track in args.tracks.split(","):
        r = drive_agent(driver, track, 1)
        print(json.dumps({"agent": str(args.agent), "track": track, "brake_offset": args.offset,
                          "laps": r.laps, "lap_times_s": r.lap_times_s,
                          "distance_m": r.distance_m, "end": r.end}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
