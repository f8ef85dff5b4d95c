"""The guard: a small separate process that stops both drives when the runner dies without saying so.

A runner killed with SIGKILL (or by the OOM killer, a segfault, a host-side bug that skips every handler) leaves
real Whistles jogging at the last ``JV`` indefinitely. The runner therefore starts this process once the
hardware drives are open (serial ports or the ptys of ``rig sim serve``; not for the in-process simulator,
whose drives die with the process). The guard holds one pipe to the runner (its stdin) and nothing else: it
does NOT open the serial ports while the runner lives (interleaved bytes would garble both).

Pipe protocol (one line each, ASCII): ``log PATH`` (also write the guard's line to this file) and ``done``
(the runner stopped the drives itself: exit without touching them). End of file without ``done`` — the runner
died for whatever reason — makes the guard, for each drive: open the port (URL + baud from the rig config),
write a bare ``;`` (ends any half command) then ``ST;MO=0;`` (valid with the drive's echo on or off), switch
the echo back on (``EO=1``, whatever state the drive was left in), read ``MO`` back (``MO=0`` once more if it
reads 1), then write one line saying what it did to stderr and to the log file, and exit.

The guard runs in its own session (``start_new_session``: a Ctrl-C in the terminal goes to the runner's
foreground process group, not to it) and also ignores SIGINT, SIGTERM and SIGHUP: it ends on ``done`` or end
of file only. It imports only the standard library, pyserial and ``drivers.elmo`` (fast start).

Parent side: ``start_guard(ports)`` -> ``Guard``; ``Guard.set_log(path)``; ``Guard.disarm()`` at the end of a
normal shutdown. ``python -m rig.runner.guard SPEC_JSON`` is the child.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

DONE = "done"
LOG = "log"
GUARD_READY = b"guard ready\n"
START_TIMEOUT_S = 5.0
"""How long ``start_guard`` waits for the child to say it is ready."""
DISARM_TIMEOUT_S = 2.0
"""How long ``Guard.disarm`` waits for the child to exit after ``done`` before killing it."""
SETTLE_S = 0.05
"""After ``;ST;MO=0;``: time for the drive to answer before its replies are discarded (≈ 12 bytes ≈ 2 ms at
57600 baud; generous for USB adapters)."""


class GuardError(RuntimeError):
    """The guard process could not be started or did not end as told; the message says what to do."""


@dataclass(frozen=True)
class GuardPort:
    """One drive the guard stops: its name (for the log line), port URL and baud rate."""

    name: str
    url: str
    baud: int
    timeout_s: float = 0.3


# ---------------------------------------------------------------------------------------------- parent side
class Guard:
    """The runner's handle on a running guard process (see the module doc)."""

    def __init__(self, proc: subprocess.Popen, ports: list[GuardPort]) -> None:
        self.proc = proc
        self.ports = ports
        self.disarmed = False

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((line + "\n").encode("utf-8"))
        self.proc.stdin.flush()

    def set_log(self, path: Path | str) -> str | None:
        """Tell the guard where to write its line if it has to act. Returns a problem, or None."""
        if self.disarmed:
            return None
        try:
            self._send(f"{LOG} {path}")
        except (OSError, ValueError) as exc:
            return f"guard (pid {self.pid}): cannot send the log path ({exc}); is the guard alive?"
        return None

    def disarm(self, timeout_s: float = DISARM_TIMEOUT_S) -> str | None:
        """Say ``done`` (the runner stopped the drives itself), close the pipe and reap the child (idempotent).

        Returns a problem (the guard had died, or did not exit and was killed), or None."""
        if self.disarmed:
            return None
        self.disarmed = True
        problem = None
        try:
            self._send(DONE)
        except (OSError, ValueError) as exc:
            problem = f"guard (pid {self.pid}) had ended before the run did ({exc}); see guard.log in the run folder"
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return f"guard (pid {self.pid}) did not exit within {timeout_s} s of 'done'; it was killed"
        if rc != 0 and problem is None:
            problem = f"guard (pid {self.pid}) exited with code {rc}"
        return problem

    def abandon(self) -> None:
        """Close the pipe without ``done`` (what a runner's death does): the guard stops the drives. Tests."""
        self.disarmed = True
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        except OSError:
            pass


def start_guard(ports: list[GuardPort], *, log_path: Path | str | None = None,
                python: str | None = None) -> Guard:
    """Start the guard child for ``ports`` and wait until it is ready (its signal handlers are set).

    Call it once the runner has opened the drives; raises GuardError when the child does not come up."""
    if not ports:
        raise ValueError("start_guard needs at least one drive port")
    spec = {"ports": [asdict(p) for p in ports], "log": str(log_path) if log_path else None,
            "runner_pid": os.getpid()}
    try:
        proc = subprocess.Popen(
            [python or sys.executable, "-m", "rig.runner.guard", json.dumps(spec)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None, start_new_session=True, close_fds=True,
        )
    except OSError as exc:
        raise GuardError(f"cannot start the guard process ({exc}); a SIGKILLed run would leave the motors on")
    assert proc.stdout is not None
    ready = _read_ready(proc, START_TIMEOUT_S)
    proc.stdout.close()
    if not ready:
        proc.kill()
        proc.wait()
        raise GuardError(f"the guard process did not start within {START_TIMEOUT_S} s "
                         f"(exit code {proc.returncode}); a SIGKILLed run would leave the motors on")
    return Guard(proc, list(ports))


def _read_ready(proc: subprocess.Popen, timeout_s: float) -> bool:
    import select

    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    got = b""
    deadline = time.monotonic() + timeout_s
    while len(got) < len(GUARD_READY):
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        r, _, _ = select.select([fd], [], [], left)
        if not r:
            return False
        chunk = os.read(fd, 64)
        if not chunk:
            return False
        got += chunk
    return got.startswith(GUARD_READY)


# ---------------------------------------------------------------------------------------------- child side
def stop_drives(ports: list[GuardPort]) -> tuple[list[str], int | None]:
    """For every drive: open its port and write ``;`` then ``ST;MO=0;`` (all drives first, then the checks),
    then echo back on and MO read back. Returns one text per drive saying what happened, and the monotonic
    time (ns) at which the last ``ST;MO=0;`` was written (None: none was); never raises."""
    import serial

    from drivers.elmo import ElmoException, open_port

    opened: list[tuple[GuardPort, object | None, str]] = []
    t_sent_ns: int | None = None
    for port in ports:
        try:
            sp = open_port(port.url, port.baud)
        except ElmoException as exc:
            opened.append((port, None, f"cannot open {port.url}: {exc}"))
            continue
        try:
            sp.write(b";")  # ends any half command the dead runner left in the drive
            sp.write(b"ST;MO=0;")  # executed whatever the drive's echo state; the replies are not needed
            sp.flush()
            opened.append((port, sp, "ST;MO=0 sent"))
            t_sent_ns = time.monotonic_ns()
        except (serial.SerialException, OSError) as exc:
            opened.append((port, sp, f"writing ST;MO=0 to {port.url} failed ({exc})"))
    time.sleep(SETTLE_S)
    return [f"{port.name}: " + ", ".join([sent] + (_check(sp, port) if sp is not None else []))
            for port, sp, sent in opened], t_sent_ns


def _check(sp, port: GuardPort) -> list[str]:
    """Echo on (from either state), MO read back (MO=0 once more if it reads 1), VX; then close the port."""
    import serial

    from drivers.elmo import ElmoDrive, ElmoException

    parts: list[str] = []
    try:
        try:
            sp.reset_input_buffer()  # the answers to ';ST;MO=0;'
        except (serial.SerialException, OSError):
            pass
        drive = ElmoDrive(port=sp, name=port.name, timeout_s=port.timeout_s, echo=True)
        try:
            drive.set_echo(True)  # works from either echo state; leaves the drive as it powers up
            parts.append("echo on")
        except ElmoException as exc:
            parts.append(f"echo not restored ({exc})")
        try:
            mo = drive.query_int("MO")
            if mo != 0:
                drive.motor_off()
                mo = drive.query_int("MO")
            parts.append("MO=0 confirmed" if mo == 0 else f"MO still {mo}: SWITCH THE DRIVE OFF")
            try:
                parts.append(f"VX={drive.query_int('VX')}")
            except ElmoException:
                pass
        except ElmoException as exc:
            parts.append(f"MO not read back ({exc}): check the drive")
    finally:
        try:
            sp.close()
        except Exception:  # noqa: BLE001
            pass
    return parts


def _say(line: str, log: str | None) -> None:
    try:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass  # the terminal may be gone with the runner
    if log:
        try:
            with open(log, "a", encoding="utf-8") as f:
                f.write(line + "\n")
        except OSError:
            pass


def main(argv: list[str]) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    if len(argv) != 1:
        sys.stderr.write("usage: python -m rig.runner.guard SPEC_JSON (started by the runner)\n")
        return 2
    import serial  # noqa: F401  (imported now, not after the runner's death: ~50 ms sooner to MO=0)

    import drivers.elmo  # noqa: F401

    spec = json.loads(argv[0])
    ports = [GuardPort(**p) for p in spec["ports"]]
    log: str | None = spec.get("log")
    runner_pid = spec.get("runner_pid")
    out = sys.stdout.buffer
    out.write(GUARD_READY)
    out.flush()
    inp = sys.stdin.buffer
    while True:
        raw = inp.readline()
        if not raw:
            break  # end of file without "done": the runner died
        line = raw.decode("utf-8", "replace").strip()
        if line == DONE:
            return 0
        if line.startswith(LOG + " "):
            log = line[len(LOG) + 1:]
    t_eof_ns = time.monotonic_ns()
    results, t_sent_ns = stop_drives(ports)
    took_ms = (time.monotonic_ns() - t_eof_ns) * 1e-6
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
    _say(f"{stamp} guard: the runner (pid {runner_pid}) ended without stopping the drives; "
         + "; ".join(results) + f" ({took_ms:.0f} ms; pipe EOF at monotonic_ns={t_eof_ns}, "
         f"last ST;MO=0 written at monotonic_ns={t_sent_ns})", log)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
