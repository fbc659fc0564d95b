#!/usr/bin/env python3
"""MAVSDK-Python check of `agsc sitl` (docs/mavlink.md), written the way a PX4 user writes an
offboard script: connect to the vehicle's offboard port, wait until it is connected and healthy,
read its version and parameters, arm, start offboard, stream setpoints, stop offboard.

* uav1 (`udpin://127.0.0.1:UAV_PORT`, the loopback-only form of `udp://:14540`):
  `set_velocity_ned` for a few slots; the UAV must move by a whole number of slots' worth of
  `v * tau` along the commanded direction, report that velocity, and hover after
  `offboard.stop()` (HOLD).
* ugv1 (`udpin://127.0.0.1:UGV_PORT`): `set_position_ned` to a goal away from it; it must drive
  along the roads towards it (a node nearer the goal), then `set_position_ned` to its start node
  (a road node): it must arrive there (to 1 cm; the wire carries f32 metres).

Needs the classic MAVSDK-Python API (`from mavsdk import System`, which starts the bundled
mavsdk_server): `mavsdk<4` (or `mavsdk-grpc` with `import mavsdk_grpc as mavsdk`).
Exit status 0 on success, 1 on a failed check or a timeout.
"""

import argparse
import asyncio
import math
import sys
import warnings

with warnings.catch_warnings():
    # mavsdk 3.17.4 warns that the name moves to the native binding from v4 on.
    warnings.simplefilter("ignore", FutureWarning)
    try:
        from mavsdk import System
        from mavsdk.offboard import PositionNedYaw, VelocityNedYaw
    except ImportError:  # the same API under its new name
        from mavsdk_grpc import System
        from mavsdk_grpc.offboard import PositionNedYaw, VelocityNedYaw


class Fail(Exception):
    """A failed check."""


def check(cond, msg):
    if not cond:
        raise Fail(msg)


async def first(aiter, pred, what, timeout):
    """The first item of `aiter` for which `pred` holds, within `timeout` seconds."""

    async def scan():
        async for item in aiter:
            if pred(item):
                return item
        raise Fail(f"{what}: stream ended")

    try:
        return await asyncio.wait_for(scan(), timeout)
    except asyncio.TimeoutError:
        raise Fail(f"{what}: nothing within {timeout} s") from None


async def position(drone):
    """The latest (north, east) and (v_north, v_east) of LOCAL_POSITION_NED."""
    pv = await first(drone.telemetry.position_velocity_ned(), lambda _: True, "position", 5)
    return (pv.position.north_m, pv.position.east_m), (pv.velocity.north_m_s, pv.velocity.east_m_s)


async def connect(name, sysid, port, grpc_port):
    """Connects as a PX4 user does and checks what the vehicle says about itself."""
    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
    await first(drone.core.connection_state(), lambda s: s.is_connected, f"{name}: connect", 15)
    health = await first(
        drone.telemetry.health(),
        lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_local_position_ok,
        f"{name}: health (global, home, local position)",
        15,
    )
    print(f"mavsdk_client: {name}: connected, healthy, armable={health.is_armable}")
    version = await drone.info.get_version()
    identification = await drone.info.get_identification()
    print(
        f"mavsdk_client: {name}: flight_sw {version.flight_sw_major}.{version.flight_sw_minor}."
        f"{version.flight_sw_patch}, uid {identification.legacy_uid}"
    )
    check(identification.legacy_uid == sysid, f"{name}: AUTOPILOT_VERSION uid is not {sysid}")
    check(
        (version.flight_sw_major, version.flight_sw_minor, version.flight_sw_patch) != (0, 0, 0),
        f"{name}: AUTOPILOT_VERSION not answered (version 0.0.0)",
    )
    params = await drone.param.get_all_params()
    names = {p.name for p in params.int_params} | {p.name for p in params.float_params}
    print(f"mavsdk_client: {name}: {len(names)} parameters: {', '.join(sorted(names))}")
    for p in ("AGSC_CAMPUS", "AGSC_SLOT_S", "COM_OF_LOSS_T", "MAV_SYS_ID"):
        check(p in names, f"{name}: parameter {p} missing")
    check(await drone.param.get_param_int("AGSC_CAMPUS") == 1, f"{name}: AGSC_CAMPUS is not purdue")
    return drone


async def start_offboard(name, drone, setpoint):
    await drone.action.arm()
    armed = await first(drone.telemetry.armed(), lambda a: a, f"{name}: armed", 5)
    check(armed, f"{name}: not armed")
    # PX4 wants setpoints streaming before OFFBOARD is entered.
    await setpoint()
    await drone.offboard.start()
    mode = await first(
        drone.telemetry.flight_mode(), lambda m: m.name == "OFFBOARD", f"{name}: OFFBOARD", 5
    )
    print(f"mavsdk_client: {name}: armed, flight mode {mode.name}")


async def fly_uav(drone, tau, wall, slots):
    """Flies uav1 by velocity for `slots` slots (`tau` simulated s, `wall` wall-clock s each)."""
    name = "uav1"
    vmax = await drone.param.get_param_float("MPC_XY_VEL_MAX")
    slot_s = await drone.param.get_param_float("AGSC_SLOT_S")
    check(abs(slot_s - tau) < 1e-6, f"{name}: AGSC_SLOT_S {slot_s}, expected {tau}")
    (n0, e0), _ = await position(drone)
    home = await first(drone.telemetry.home(), lambda _: True, f"{name}: home", 5)
    print(
        f"mavsdk_client: {name}: at NED ({n0:.3f}, {e0:.3f}) m, home lat {home.latitude_deg:.6f} "
        f"lon {home.longitude_deg:.6f}, MPC_XY_VEL_MAX {vmax} m/s"
    )
    # Half the maximum speed, towards the campus interior: the local frame's origin is the
    # campus's north-west corner, so the campus lies at north < 0, east > 0 (docs/mavlink.md).
    speed = 0.5 * vmax
    vn, ve = -0.6 * speed, 0.8 * speed
    if n0 < -800.0:
        vn = -vn
    if e0 > 800.0:
        ve = -ve
    command = VelocityNedYaw(vn, ve, 0.0, math.degrees(math.atan2(ve, vn)))

    await start_offboard(name, drone, lambda: drone.offboard.set_velocity_ned(command))
    # MAVSDK re-sends the setpoint itself (20 Hz); watch the slots go by.
    seen = set()
    reported = []

    def moved(pv):
        p = (round(pv.position.north_m, 3), round(pv.position.east_m, 3))
        if p != (round(n0, 3), round(e0, 3)) and p not in seen:
            seen.add(p)
            reported.append((pv.velocity.north_m_s, pv.velocity.east_m_s))
        return len(seen) >= slots

    await first(
        drone.telemetry.position_velocity_ned(),
        moved,
        f"{name}: {slots} slots of flight",
        (slots + 3) * wall + 10,
    )
    await drone.offboard.stop()
    await first(drone.telemetry.flight_mode(), lambda m: m.name == "HOLD", f"{name}: HOLD", 5)
    (n1, e1), _ = await position(drone)
    # HOLD hovers: over the next slot boundaries the position must stay.
    await asyncio.sleep(1.5 * wall)
    (n2, e2), v2 = await position(drone)
    step = speed * tau
    dn, de = n1 - n0, e1 - e0
    dist = math.hypot(dn, de)
    whole = round(dist / step)
    print(
        f"mavsdk_client: {name}: commanded ({vn:.3f}, {ve:.3f}) m/s; moved ({dn:.3f}, {de:.3f}) m "
        f"= {dist / step:.6f} slots of {step:.1f} m; reported velocities {reported}; after HOLD "
        f"({n2 - n1:.4f}, {e2 - e1:.4f}) m, velocity ({v2[0]:.4f}, {v2[1]:.4f}) m/s"
    )
    check(whole >= slots, f"{name}: moved {dist:.3f} m, less than {slots} slots of {step} m")
    check(abs(dist - whole * step) <= 1e-3 * step, f"{name}: {dist} m is no whole slot")
    along = (dn * vn + de * ve) / (dist * speed)
    check(along > 1 - 1e-6, f"{name}: moved off the commanded direction (cos {along})")
    for r in reported:
        check(
            math.hypot(r[0] - vn, r[1] - ve) <= 1e-3 * speed,
            f"{name}: reported velocity {r} differs from the commanded ({vn}, {ve})",
        )
    check(math.hypot(n2 - n1, e2 - e1) < 1e-3, f"{name}: moved in HOLD")
    check(math.hypot(*v2) < 1e-3, f"{name}: velocity {v2} in HOLD")
    return whole


async def drive_ugv(drone, wall, slots):
    """Drives ugv1 by position setpoints: towards a goal, then back to its start node."""
    name = "ugv1"
    (n0, e0), _ = await position(drone)
    print(f"mavsdk_client: {name}: at NED ({n0:.3f}, {e0:.3f}) m (a road node)")
    # A goal 400 m away, towards the campus interior: the rover takes the roads towards it.
    gn = n0 - 300.0 if n0 > -800.0 else n0 + 300.0
    ge = e0 + 260.0 if e0 < 800.0 else e0 - 260.0
    goal = PositionNedYaw(gn, ge, 0.0, 0.0)
    await start_offboard(name, drone, lambda: drone.offboard.set_position_ned(goal))
    p1 = await first(
        drone.telemetry.position_velocity_ned(),
        lambda pv: math.hypot(pv.position.north_m - n0, pv.position.east_m - e0) > 1.0,
        f"{name}: move towards the goal",
        (slots + 2) * wall + 10,
    )
    n1, e1 = p1.position.north_m, p1.position.east_m
    d0, d1 = math.hypot(gn - n0, ge - e0), math.hypot(gn - n1, ge - e1)
    print(
        f"mavsdk_client: {name}: goal ({gn:.1f}, {ge:.1f}); moved to node ({n1:.3f}, {e1:.3f}), "
        f"{d0:.1f} m -> {d1:.1f} m from the goal"
    )
    check(d1 < d0, f"{name}: moved away from the goal ({d0} m -> {d1} m)")
    # Back to the start node, by its exact position: the rover must arrive there.
    back = PositionNedYaw(n0, e0, 0.0, 0.0)
    await drone.offboard.set_position_ned(back)
    p2 = await first(
        drone.telemetry.position_velocity_ned(),
        lambda pv: math.hypot(pv.position.north_m - n0, pv.position.east_m - e0) < 0.01,
        f"{name}: back to its start node",
        (slots + 2) * wall + 10,
    )
    print(
        f"mavsdk_client: {name}: back at the start node ({p2.position.north_m:.3f}, "
        f"{p2.position.east_m:.3f})"
    )
    await drone.offboard.stop()


async def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uav-port", type=int, required=True, help="uav1's offboard port (14540)")
    ap.add_argument("--ugv-port", type=int, required=True, help="ugv1's offboard port (14542)")
    ap.add_argument("--grpc-port", type=int, default=50051, help="first mavsdk_server gRPC port")
    ap.add_argument("--slot-wall", type=float, required=True, help="wall-clock s per slot")
    ap.add_argument("--slots", type=int, default=2, help="slots to fly uav1")
    ap.add_argument("--timeout", type=float, default=120.0, help="wall-clock limit, s")
    args = ap.parse_args()
    tau_sim = 10.0

    async def run():
        uav = await connect("uav1", 1, args.uav_port, args.grpc_port)
        ugv = await connect("ugv1", 3, args.ugv_port, args.grpc_port + 1)
        # Both at once, as two users would: the slots run on the server's clock.
        whole, _ = await asyncio.gather(
            fly_uav(uav, tau_sim, args.slot_wall, args.slots),
            drive_ugv(ugv, args.slot_wall, 3),
        )
        print(f"mavsdk_client: uav1 flew {whole} slots; ugv1 reached a node and came back")

    try:
        await asyncio.wait_for(run(), args.timeout)
    except asyncio.TimeoutError:
        print(f"mavsdk_client: FAIL: timed out after {args.timeout} s", file=sys.stderr)
        return 1
    except Fail as e:
        print(f"mavsdk_client: FAIL: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
