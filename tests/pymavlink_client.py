#!/usr/bin/env python3
"""pymavlink interoperability check for `agsc sitl` (see docs/mavlink.md).

Connects to one vehicle's UDP port as its onboard agent (MAVLink 2), waits for the vehicle's
HEARTBEAT and LOCAL_POSITION_NED, then for a few slots answers each slot's SYSTEM_TIME with a
velocity setpoint (type_mask 3527) and checks that the vehicle moved in the commanded direction
by a whole number of slots' worth of distance, with a matching ATTITUDE yaw and reported velocity.

Exit status 0 on success, 1 on a failed check or a timeout.
"""

import argparse
import math
import os
import sys
import time

# pymavlink speaks MAVLink 1 unless this is set before it is imported; POI_DATA needs MAVLink 2.
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

TASK_SERVER = 250
TYPE_MASK_VELOCITY = 3527


def fail(msg):
    print(f"pymavlink_client: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True, help="the vehicle's UDP port")
    ap.add_argument("--sysid", type=int, default=1, help="the vehicle's sysid (1 = uav1)")
    ap.add_argument("--slots", type=int, default=3, help="slots to command")
    ap.add_argument("--north", type=float, default=12.0, help="commanded v_north, m/s")
    ap.add_argument("--east", type=float, default=9.0, help="commanded v_east, m/s")
    ap.add_argument("--tau", type=float, default=10.0, help="slot length, simulated s")
    ap.add_argument("--timeout", type=float, default=30.0, help="wall-clock limit, s")
    args = ap.parse_args()
    deadline = time.monotonic() + args.timeout

    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{args.port}",
        source_system=args.sysid,
        source_component=mavutil.mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
        dialect="common",
    )
    if conn.WIRE_PROTOCOL_VERSION != "2.0":
        fail(f"pymavlink speaks MAVLink {conn.WIRE_PROTOCOL_VERSION}, need 2.0 (MAVLINK20=1)")

    last_hb = 0.0

    def heartbeat():
        nonlocal last_hb
        conn.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavutil.mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavutil.mavlink.MAV_STATE_ACTIVE,
        )
        last_hb = time.monotonic()

    def recv():
        """Next message from the vehicle or the task server; heartbeats at 1 Hz meanwhile."""
        while True:
            now = time.monotonic()
            if now > deadline:
                fail("timed out")
            if now - last_hb >= 1.0:
                heartbeat()
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if m.get_srcSystem() in (args.sysid, TASK_SERVER):
                return m

    # The server learns our address from our first datagram.
    heartbeat()
    got_hb = False
    pos0 = None
    while not (got_hb and pos0 is not None):
        m = recv()
        t = m.get_type()
        if t == "HEARTBEAT" and m.get_srcSystem() == args.sysid:
            if m.type != mavutil.mavlink.MAV_TYPE_QUADROTOR:
                fail(f"sysid {args.sysid} is not a quadrotor: type {m.type}")
            got_hb = True
        elif t == "LOCAL_POSITION_NED" and m.get_srcSystem() == args.sysid:
            pos0 = (m.time_boot_ms, m.x, m.y, m.z)
    print(f"pymavlink_client: vehicle {args.sysid} at NED {pos0[1:]} (t = {pos0[0]} ms)")

    # Command the same velocity for `slots` slots, once per slot on its SYSTEM_TIME.
    sent = []
    acks = {}
    poi_chunks = set()
    mission = None
    latest = {}
    while True:
        m = recv()
        t = m.get_type()
        src = m.get_srcSystem()
        if src == args.sysid and t in ("LOCAL_POSITION_NED", "ATTITUDE"):
            latest[t] = m
        elif src == args.sysid and t == "COMMAND_ACK":
            acks[m.command] = m.result
        elif src == TASK_SERVER and t == "DEBUG_FLOAT_ARRAY" and m.name == "MISSION":
            # docs/mavlink.md: format 1, campus (1 purdue, 2 ncsu), profile, U, G, I, T, max_x, max_y.
            if len(m.data) != 58 or m.data[0] != 1.0 or m.data[1] not in (1.0, 2.0):
                fail(f"unexpected MISSION announcement {list(m.data[:9])}")
            mission = list(m.data[:9])
        elif src == TASK_SERVER and t == "DEBUG_FLOAT_ARRAY":
            if m.name != "POI_DATA" or len(m.data) != 58:
                fail(f"unexpected DEBUG_FLOAT_ARRAY {m.name!r} with {len(m.data)} values")
            poi_chunks.add(m.array_id)
        elif src == TASK_SERVER and t == "SYSTEM_TIME":
            ms = m.time_boot_ms
            if sent and ms <= sent[-1]:
                continue
            if len(sent) == args.slots:
                break
            conn.mav.set_position_target_local_ned_send(
                ms,
                args.sysid,
                1,
                mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_VELOCITY,
                0, 0, 0,
                args.north, args.east, 0,
                0, 0, 0,
                0, 0,
            )
            sent.append(ms)
            if len(sent) == 1:
                # As on PX4: with setpoints streaming, arm and switch to OFFBOARD (main mode 6);
                # only then do the setpoints fly the vehicle (clock mode).
                for cmd, p1, p2 in (
                    (mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0),
                    (mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 6),
                ):
                    conn.mav.command_long_send(args.sysid, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0)

    for cmd in (mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavutil.mavlink.MAV_CMD_DO_SET_MODE):
        if acks.get(cmd) != mavutil.mavlink.MAV_RESULT_ACCEPTED:
            fail(f"command {cmd}: COMMAND_ACK {acks.get(cmd)} (want ACCEPTED); acks {acks}")
    # The burst that ended with this SYSTEM_TIME shows where the setpoints took the vehicle.
    p = latest.get("LOCAL_POSITION_NED")
    att = latest.get("ATTITUDE")
    if p is None or att is None or p.time_boot_ms != ms:
        fail("no LOCAL_POSITION_NED / ATTITUDE in the last burst")
    dn, de = p.x - pos0[1], p.y - pos0[2]
    dist = math.hypot(dn, de)
    speed = math.hypot(args.north, args.east)
    step = speed * args.tau
    slots_flown = dist / step
    want_dir = math.atan2(args.east, args.north)
    got_dir = math.atan2(de, dn)
    print(
        f"pymavlink_client: sent {len(sent)} setpoints (t = {sent} ms); moved ({dn:.3f}, {de:.3f}) m"
        f" = {slots_flown:.4f} slots of {step:.1f} m; direction {math.degrees(got_dir):.4f} deg"
        f" (commanded {math.degrees(want_dir):.4f}); yaw {math.degrees(att.yaw):.4f} deg;"
        f" velocity ({p.vx:.3f}, {p.vy:.3f}) m/s; POI_DATA chunks {sorted(poi_chunks)}"
    )
    if dist < step - 1e-3:
        fail("the vehicle did not move a whole slot")
    if abs(slots_flown - round(slots_flown)) > 1e-4 or round(slots_flown) > args.slots:
        fail(f"moved {slots_flown} slots' distance, expected a whole number <= {args.slots}")
    if abs(got_dir - want_dir) > 1e-4:
        fail("moved in another direction than commanded")
    if abs(math.remainder(att.yaw - want_dir, 2 * math.pi)) > 1e-4:
        fail(f"ATTITUDE.yaw {att.yaw} is not the direction of travel {want_dir}")
    if abs(p.vx - args.north) > 1e-3 or abs(p.vy - args.east) > 1e-3:
        fail(f"LOCAL_POSITION_NED velocity ({p.vx}, {p.vy}) is not the commanded one")
    if abs(p.z - pos0[3]) > 1e-6 or p.z >= 0:
        fail(f"altitude changed or is not above ground: z {pos0[3]} -> {p.z}")
    if not poi_chunks:
        fail("no POI_DATA chunks received")
    if mission is None:
        fail("no MISSION announcement received")
    print("pymavlink_client: OK")


if __name__ == "__main__":
    main()
