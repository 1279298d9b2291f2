"""`panelnav bridge --takeoff ALT`: arm and climb out (ArduPlane's TAKEOFF
mode, PX4's NAV_TAKEOFF) before the bridge starts commanding (a SITL convenience: on a real
aircraft take-off is the pilot's or the autopilot's AUTO mission's job).

Steps, each acknowledged or it stops with a clear error: TKOFF_ALT set (its
PARAM_VALUE echoed), GLOBAL_POSITION_INT streamed, mode TAKEOFF, arm, then
wait until the aircraft is within 5 m of the altitude. The bridge switches
to GUIDED afterwards, when the ground station commands.

An autopilot just started is not armable yet (GPS lock, EKF alignment: 10–30 s
on ArduPlane SITL). First the take-off waits for a position estimate — the
autopilot's HOME_POSITION, which it sets once it knows where it is (asked for
every ``retry_s``): measured on ArduPlane SITL, with its arming checks off,
arming and TAKEOFF were accepted 4 s after boot and the aircraft never left
the runway. Then a refused mode change or arming is retried every
``retry_s`` until ``armable_timeout_s`` passes, and the error quotes the
autopilot's last "PreArm:" / "Arm:" STATUSTEXT, which says why.
"""

from __future__ import annotations

import time
from typing import Any

from pymavlink import mavutil

from bridge.mavlink_link import Identity, LinkError

mav = mavutil.mavlink


def _result_name(result: int) -> str:
    return mav.enums["MAV_RESULT"][result].name if result in mav.enums["MAV_RESULT"] else str(result)


def _wait_ack(link: mavutil.mavfile, command: int, timeout_s: float, what: str, said: list[str]) -> int:
    """The COMMAND_ACK's result for ``command``; STATUSTEXT seen meanwhile goes to ``said``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = link.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            said.append(str(msg.text))
        elif msg.command == command:
            return int(msg.result)
    raise LinkError(f"take-off: no answer to {what} within {timeout_s:g} s")


def _ack(link: mavutil.mavfile, command: int, timeout_s: float, what: str) -> None:
    result = _wait_ack(link, command, timeout_s, what, [])
    if result != mav.MAV_RESULT_ACCEPTED:
        raise LinkError(f"take-off: {what} refused ({_result_name(result)})")


def _until_accepted(link: mavutil.mavfile, who: Identity, command: int, params: tuple[float, ...], what: str,
                    deadline: float, retry_s: float) -> None:
    """Send ``command`` until it is ACCEPTED; refusals are retried until ``deadline``."""
    said: list[str] = []
    while True:
        _long(link, who, command, *params)
        try:
            result = _wait_ack(link, command, 5.0, what, said)
        except LinkError:
            if time.monotonic() + retry_s > deadline:
                raise
            continue  # unanswered (a busy autopilot, a lost frame): ask again
        if result == mav.MAV_RESULT_ACCEPTED:
            return
        if time.monotonic() + retry_s > deadline:
            reasons = [t for t in said if t.startswith(("PreArm", "Arm"))] or said
            why = f"; the autopilot said: {reasons[-1]!r}" if reasons else ""
            raise LinkError(f"take-off: {what} refused ({_result_name(result)}) until the autopilot's "
                            f"armable wait ran out{why}")
        time.sleep(retry_s)


def _long(link: mavutil.mavfile, who: Identity, command: int, *params: float) -> None:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    link.mav.command_long_send(who.system, who.component, command, 0, *p)


def _wait_home(link: mavutil.mavfile, who: Identity, deadline: float, retry_s: float) -> None:
    """Until the autopilot reports its home (it has a position estimate), bounded."""
    while time.monotonic() < deadline:
        _long(link, who, mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_HOME_POSITION))
        until = min(deadline, time.monotonic() + retry_s)
        while time.monotonic() < until:
            if link.recv_match(type="HOME_POSITION", blocking=True, timeout=0.2) is not None:
                return
    raise LinkError("take-off: the autopilot reported no home position (no position estimate) within the "
                    "armable wait")


def _px4_takeoff(link: mavutil.mavfile, who: Identity, altitude_m: float, armable_by: float,
                 retry_s: float) -> None:
    """PX4: arm (retried until armable), then MAV_CMD_NAV_TAKEOFF to the altitude (AMSL, from its home)."""
    home = None
    while home is None and time.monotonic() < armable_by:
        _long(link, who, mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_HOME_POSITION))
        home = link.recv_match(type="HOME_POSITION", blocking=True, timeout=retry_s)
    if home is None:
        raise LinkError("take-off: PX4 reported no home position (no position estimate) within the armable wait")
    _until_accepted(link, who, mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arming", armable_by, retry_s)
    nan = float("nan")
    _until_accepted(link, who, mav.MAV_CMD_NAV_TAKEOFF, (-1.0, 0.0, 0.0, nan, nan, nan,
                                                        home.altitude / 1000.0 + altitude_m), "take-off",
                    armable_by, retry_s)


def takeoff(link: mavutil.mavfile, who: Identity, altitude_m: float, timeout_s: float = 180.0,
            progress: Any = None, armable_timeout_s: float = 120.0, retry_s: float = 2.0) -> None:
    """Climb out to ``altitude_m`` above home: ArduPlane's TAKEOFF mode, PX4's NAV_TAKEOFF."""
    if who.autopilot not in ("ardupilot", "px4"):
        raise LinkError(f"--takeoff knows ArduPlane and PX4, not {who.autopilot}: take off by hand first")
    if not 10.0 <= altitude_m <= 2000.0:
        raise LinkError(f"--takeoff altitude must be 10-2000 m above home, got {altitude_m:g}")
    if who.autopilot == "px4":
        _px4_takeoff(link, who, altitude_m, time.monotonic() + armable_timeout_s, retry_s)
        _climb_to(link, altitude_m, timeout_s, progress)
        return
    link.mav.param_set_send(who.system, who.component, b"TKOFF_ALT", float(altitude_m), mav.MAV_PARAM_TYPE_REAL32)
    deadline = time.monotonic() + 5.0
    while True:
        msg = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if msg is not None and msg.param_id == "TKOFF_ALT":
            break
        if time.monotonic() > deadline:
            raise LinkError("take-off: TKOFF_ALT was not confirmed within 5 s")
    _long(link, who, mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), 2e5)
    _ack(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 5.0, "the position stream")
    armable_by = time.monotonic() + armable_timeout_s
    _wait_home(link, who, armable_by, retry_s)
    _until_accepted(link, who, mav.MAV_CMD_DO_SET_MODE,
                    (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mav.PLANE_MODE_TAKEOFF)), "mode TAKEOFF",
                    armable_by, retry_s)
    _until_accepted(link, who, mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arming", armable_by, retry_s)
    _climb_to(link, altitude_m, timeout_s, progress)


def _climb_to(link: mavutil.mavfile, altitude_m: float, timeout_s: float, progress: Any) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = link.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.5)
        if msg is None:
            continue
        if progress is not None:
            progress(msg.relative_alt / 1000.0)
        if msg.relative_alt / 1000.0 >= altitude_m - 5.0:
            return
    raise LinkError(f"take-off: not at {altitude_m:g} m within {timeout_s:g} s")
