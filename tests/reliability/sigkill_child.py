"""Child process of the SIGKILL cells (tests/reliability/matrix.py): ``rig run`` on the built-in simulated rig,
killed with SIGKILL at a moment of the campaign.

    python sigkill_child.py CAMPAIGN.yaml OUT_DIR MOMENT OFFSET_JSON KILL_JSON

The kill is sent from a step hook of the simulation, so it lands at an exact virtual time (a kill from the
parent would land at a random point of a run that goes faster than real time). Before the kill the child writes
KILL_JSON: the virtual time, and what each simulated drive was doing (motor on, crank speed, last JV) — what
real drives, which keep running when the host dies, would go on doing.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from pathlib import Path


def main() -> None:
    camp_file, out_dir, moment, offset_json, kill_file = sys.argv[1:6]
    offset = json.loads(offset_json)

    import rig.runner.runner as runner_mod
    import rig.runner.session as session_mod

    import rig.recorder as recorder_mod

    state = {"shutdown": False, "t_on": None, "t_first": None, "t_rec": None}

    class TimedRecorder(recorder_mod.RunRecorder):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            state["t_rec"] = int(self._clock.now_ns())

    recorder_mod.RunRecorder = TimedRecorder
    orig_shutdown = runner_mod.Runner._shutdown

    def shutdown(self, *a, **kw):
        state["shutdown"] = True
        return orig_shutdown(self, *a, **kw)

    runner_mod.Runner._shutdown = shutdown

    def kill(rt, session) -> None:
        drives = []
        for i, d in enumerate(rt.drives):
            jv = [c for _, c, _ in d.log if c.upper().startswith("JV=")]
            drives.append({"name": d.config.name, "motor_on": bool(d.motor_on),
                           "rev_s": rt.plant.crank_velocity_rad_s(i) / (2 * math.pi),
                           "last_jv": jv[-1].rstrip(";") if jv else None})
        moved = any(any(c.upper().startswith("MO=1") for _, c, _ in d.log) for d in rt.drives)
        Path(kill_file).write_text(json.dumps({"t_ns": int(rt.t_ns), "moment": moment, "drives": drives,
                                               "moved": moved, "t_rec_ns": state["t_rec"]}))
        os.kill(os.getpid(), signal.SIGKILL)

    orig_open = session_mod.open_session

    def open_session(cfg, **kw):
        session = orig_open(cfg, **kw)
        rt = session.sim.runtime
        d0 = rt.drives[0]

        def hook(r):
            if moment == "startup":
                if state["t_first"] is None and any(d.log for d in r.drives):
                    state["t_first"] = r.t_ns
                if state["t_first"] is not None and r.t_ns >= state["t_first"] + 1_000_000:
                    kill(r, session)
            elif moment == "shutdown":
                if state["shutdown"] and d0.log and d0.log[-1][1].upper().strip().rstrip(";") == "ST":
                    kill(r, session)
            else:
                if state["t_on"] is None:
                    if any(d.motor_on for d in r.drives):
                        state["t_on"] = r.t_ns
                    return
                if r.t_ns >= state["t_on"] + int(offset * 1e9):
                    kill(r, session)

        rt.add_step_hook(hook)
        return session

    session_mod.open_session = open_session
    from rig.cli import app

    app(["run", camp_file, "--yes", "--json", "--out", out_dir], standalone_mode=False)
    sys.exit(3)  # not killed: the run ended before the moment


if __name__ == "__main__":
    main()
