#!/usr/bin/env python3
"""MAVProxy check of `agsc sitl` (docs/mavlink.md): runs `mavproxy.py` as a GCS user does, on the
GCS port the vehicles send first to (14550 by default), types commands into it and checks its
answers: the vehicles are detected as PX4, the parameters download, a writable parameter changes
and a read-only one does not, arming and mode changes are acknowledged (and OFFBOARD without
setpoints is denied, as on PX4), the mission is empty.

MAVProxy 1.8.75's own `mode NAME` command cannot set a PX4 mode (it passes pymavlink's PX4 mode
tuple where a float belongs: "required argument is not a float", against a real PX4 as well), so
modes are changed with MAVProxy's `long DO_SET_MODE` (PX4's base/main/sub numbers), which is what
its `mode` command means to send.

Exit status 0 on success, 1 on a failed check or a timeout.
"""

import argparse
import os
import queue
import re
import subprocess
import sys
import threading
import time


class Fail(Exception):
    """A failed check."""


class MavProxy:
    """A `mavproxy.py` process with its stdin and output."""

    def __init__(self, exe, master, pid_file):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [exe, f"--master={master}", "--target-system=1", "--no-state"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        with open(pid_file, "w") as f:
            f.write(f"{self.proc.pid}\n")
        self.lines = queue.Queue()
        self.log = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def send(self, cmd):
        print(f"mavproxy_check: > {cmd}")
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def expect(self, patterns, timeout, what):
        """Waits until every pattern in `patterns` (one string or several, in any order) has
        matched a line of the output, within `timeout` seconds; returns the matches."""
        if isinstance(patterns, str):
            patterns = [patterns]
        deadline = time.monotonic() + timeout
        pending = {p: re.compile(p) for p in patterns}
        found = {}
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                missing = ", ".join(f"/{p}/" for p in pending)
                raise Fail(f"{what}: no {missing} within {timeout} s")
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                raise Fail(f"{what}: MAVProxy exited")
            self.log.append(line)
            for p, rx in list(pending.items()):
                m = rx.search(line)
                if m:
                    print(f"mavproxy_check: {what}: {line.strip()}")
                    found[p] = m
                    del pending[p]
        return found[patterns[0]]

    def stop(self):
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=5)
            except (subprocess.TimeoutExpired, BrokenPipeError):
                self.proc.kill()
                self.proc.wait()


def run(mp):
    mp.expect(r"Detected vehicle 1:1", 15, "vehicle 1 detected")
    m = mp.expect(r"Received (\d+) parameters", 30, "parameter download")
    if int(m.group(1)) < 11:
        raise Fail(f"only {m.group(1)} parameters")
    mp.send("param show AGSC_CAMPUS")
    mp.expect(r"(^|\s)AGSC_CAMPUS\s+1(\.0)?\s*$", 5, "AGSC_CAMPUS (purdue)")
    mp.send("param show MPC_XY_VEL_MAX")
    mp.expect(r"(^|\s)MPC_XY_VEL_MAX\s+20(\.0)?\s*$", 5, "MPC_XY_VEL_MAX")
    # Writable: the offboard-loss timeout.
    mp.send("param set COM_OF_LOSS_T 2.5")
    time.sleep(1.0)
    mp.send("param show COM_OF_LOSS_T")
    mp.expect(r"(^|\s)COM_OF_LOSS_T\s+2\.5\s*$", 5, "COM_OF_LOSS_T set")
    # Read-only: the campus; refused with PARAM_ERROR, the value stays.
    mp.send("param set AGSC_CAMPUS 2")
    time.sleep(1.0)
    mp.send("param show AGSC_CAMPUS")
    mp.expect(r"(^|\s)AGSC_CAMPUS\s+1(\.0)?\s*$", 5, "AGSC_CAMPUS unchanged")
    # Modes (PX4 numbering: base 1 = custom, main 3 = POSCTL; main 4 sub 3 = AUTO.LOITER).
    mp.send("long DO_SET_MODE 1 3 0")
    mp.expect([r"COMMAND_ACK: DO_SET_MODE: ACCEPTED", r"Mode POSCTL"], 5, "POSCTL")
    mp.send("long DO_SET_MODE 1 6 0")
    mp.expect(r"COMMAND_ACK: DO_SET_MODE: DENIED", 5, "OFFBOARD without setpoints denied")
    mp.send("arm throttle")
    mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 5, "arming acknowledged")
    mp.send("long DO_SET_MODE 1 4 3")
    mp.expect([r"COMMAND_ACK: DO_SET_MODE: ACCEPTED", r"Mode LOITER"], 5, "HOLD (LOITER)")
    # The mission: empty.
    mp.send("wp list")
    mp.expect(r"Requesting 0 waypoints", 10, "mission download")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mavproxy", required=True, help="path of mavproxy.py")
    ap.add_argument("--port", type=int, required=True, help="the GCS port (14550)")
    ap.add_argument("--pid-file", required=True, help="where to write MAVProxy's pid")
    ap.add_argument("--timeout", type=float, default=90.0, help="wall-clock limit, s")
    args = ap.parse_args()
    mp = MavProxy(args.mavproxy, f"udpin:127.0.0.1:{args.port}", args.pid_file)
    done = threading.Event()
    result = {}

    def body():
        try:
            run(mp)
            result["ok"] = True
        except Fail as e:
            result["error"] = str(e)
        finally:
            done.set()

    threading.Thread(target=body, daemon=True).start()
    finished = done.wait(args.timeout)
    mp.stop()
    if not finished:
        result["error"] = f"timed out after {args.timeout} s"
    if "error" in result:
        print(f"mavproxy_check: FAIL: {result['error']}", file=sys.stderr)
        print("mavproxy_check: MAVProxy output:\n  " + "\n  ".join(mp.log), file=sys.stderr)
        return 1
    print("mavproxy_check: passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
