"""Opening a MAVLink link from a URL, and what the first HEARTBEAT says.

URL forms (pymavlink's, plus a ``serial:`` spelling and MAVSDK-style ``//``):
``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT`` (send to), ``tcp:HOST:PORT``
(connect), ``tcpin:HOST:PORT`` (accept), ``serial:DEVICE[:BAUD]`` or a bare
device path (``/dev/ttyUSB0``; baud 57600 unless given). Everything is checked
before pymavlink sees it, so a typo is one clear sentence, not a traceback.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega, development

DEFAULT_BAUD = 57600
NETWORK_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


def _decode_current_mode() -> None:
    """Teach the ArduPilot dialect the links use to decode CURRENT_MODE (436).

    PX4 sends its mode in a HEARTBEAT fixed at 1 Hz, so a pilot's mode change
    could take a second to reach the bridge; its CURRENT_MODE stream (sent on
    every change, at the rate asked with SET_MESSAGE_INTERVAL) tells it at
    once. This pymavlink has the message only in its development dialect; the
    message's id and CRC extra are the standard's, so the one class is enough."""
    ardupilotmega.mavlink_map.setdefault(development.MAVLINK_MSG_ID_CURRENT_MODE,
                                         development.MAVLink_current_mode_message)


_decode_current_mode()
MSG_ID_CURRENT_MODE = development.MAVLINK_MSG_ID_CURRENT_MODE


class LinkError(ValueError):
    """A link that cannot be opened or identified (bad URL, no device, no heartbeat)."""


@dataclass(frozen=True)
class LinkSpec:
    """A validated link: the pymavlink device string and, for serial, the baud rate."""

    device: str
    baud: int = DEFAULT_BAUD
    serial: bool = False

    @classmethod
    def parse(cls, url: str) -> LinkSpec:
        text = url.strip().replace("://", ":")
        scheme, sep, rest = text.partition(":")
        if scheme == "serial" or (not sep and text.startswith("/")) or text.startswith("/dev/"):
            if scheme == "serial":
                path, _, baud_text = rest.partition(":")
            else:
                path, _, baud_text = text.partition(":")
            if not path:
                raise LinkError(f"{url!r}: a serial link needs a device, e.g. serial:/dev/ttyUSB0:57600")
            try:
                baud = int(baud_text) if baud_text else DEFAULT_BAUD
            except ValueError:
                raise LinkError(f"{url!r}: baud rate {baud_text!r} is not a whole number") from None
            if baud <= 0:
                raise LinkError(f"{url!r}: baud rate must be positive")
            if not os.path.exists(path):
                raise LinkError(f"{url!r}: serial device {path} does not exist")
            return cls(path, baud, serial=True)
        if scheme not in NETWORK_SCHEMES:
            raise LinkError(f"{url!r}: unknown link; use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                            "tcpin:HOST:PORT or serial:DEVICE[:BAUD]")
        host, sep, port_text = rest.rpartition(":")
        if not sep or not host:
            raise LinkError(f"{url!r}: expected {scheme}:HOST:PORT")
        try:
            port = int(port_text)
        except ValueError:
            raise LinkError(f"{url!r}: port {port_text!r} is not a number") from None
        if not 0 < port < 65536:
            raise LinkError(f"{url!r}: port {port} is outside 1-65535")
        return cls(f"{scheme}:{host}:{port}")


def open_link(spec: LinkSpec, source_system: int, source_component: int,
              signing_key: bytes | None = None) -> mavutil.mavfile:
    """Open the link (MAVLink 2); a failure to open is a `LinkError`. With a
    ``signing_key`` every frame sent is signed and every frame received must
    carry a valid signature: unsigned or wrongly signed ones are dropped and
    counted (`signature_rejects`)."""
    os.environ.setdefault("MAVLINK20", "1")
    try:
        if spec.serial:
            link = mavutil.mavlink_connection(spec.device, baud=spec.baud, source_system=source_system,
                                              source_component=source_component, dialect="ardupilotmega")
        else:
            link = mavutil.mavlink_connection(spec.device, source_system=source_system,
                                              source_component=source_component, dialect="ardupilotmega",
                                              autoreconnect=spec.device.startswith("tcp:"))
    except (OSError, ValueError) as exc:
        raise LinkError(f"cannot open {spec.device}: {exc}") from None
    except Exception as exc:  # pymavlink and pyserial raise their own kinds (SerialException, ...)
        raise LinkError(f"cannot open {spec.device}: {exc}") from None
    if signing_key is not None:
        link.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=_refuse_unsigned)
    return link


def _refuse_unsigned(_mav: object, _msg_id: int) -> bool:
    return False  # (a callback, so that pymavlink counts each refusal in reject_count)


def signature_rejects(link: mavutil.mavfile) -> int:
    """Frames dropped for a missing or wrong signature (0 without signing)."""
    signing = link.mav.signing
    return int(signing.reject_count) if signing.secret_key is not None else 0


def load_signing_key(path: str) -> bytes:
    """MAVLink 2 signing key from a file: 64 hex digits (the 32-byte key), or
    a passphrase whose SHA-256 is the key (as MAVProxy's ``signing setup``)."""
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise LinkError(f"cannot read the signing key {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise LinkError(f"the signing key {path} is not text (64 hex digits or a passphrase)") from None
    if not text:
        raise LinkError(f"the signing key {path} is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


@dataclass(frozen=True)
class Identity:
    """Who is at the other end, from its HEARTBEAT."""

    system: int
    component: int
    autopilot: str  # "ardupilot", "px4" or "other"
    fixed_wing: bool
    mav_type: int


FIXED_WING_TYPES = frozenset({mavutil.mavlink.MAV_TYPE_FIXED_WING})
IGNORED_TYPES = frozenset({mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                           mavutil.mavlink.MAV_TYPE_GIMBAL, mavutil.mavlink.MAV_TYPE_ADSB,
                           mavutil.mavlink.MAV_TYPE_CAMERA})


def identify(heartbeat: object, system: int, component: int) -> Identity | None:
    """The autopilot a HEARTBEAT comes from, or None for a GCS/companion/peripheral."""
    mav_type = int(heartbeat.type)
    if mav_type in IGNORED_TYPES or int(heartbeat.autopilot) == mavutil.mavlink.MAV_AUTOPILOT_INVALID:
        return None
    ap = int(heartbeat.autopilot)
    name = {mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", mavutil.mavlink.MAV_AUTOPILOT_PX4: "px4"}
    return Identity(system, component, name.get(ap, "other"), mav_type in FIXED_WING_TYPES, mav_type)


def wait_heartbeat(link: mavutil.mavfile, timeout_s: float, send_own: callable | None = None) -> Identity:
    """Block (at most ``timeout_s``) until an autopilot's HEARTBEAT arrives;
    ``send_own`` is called about once a second meanwhile (a udpin peer only
    learns where to answer from what it receives)."""
    deadline = time.monotonic() + timeout_s
    next_own = 0.0
    while time.monotonic() < deadline:
        if send_own is not None and time.monotonic() >= next_own:
            send_own()
            next_own = time.monotonic() + 1.0
        msg = link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if msg is None:
            continue
        who = identify(msg, msg.get_srcSystem(), msg.get_srcComponent())
        if who is not None:
            return who
    raise LinkError(f"no autopilot HEARTBEAT on {link.address if hasattr(link, 'address') else 'the link'} "
                    f"within {timeout_s:g} s")
